"""The sliding-window matcher (Algorithm 1 of the method), made motion-aware.

Each of the last W frames is compared with the candidate cells by weighted cosine similarity; pairs
at or above tau form the weight matrix w. The position matrix p holds, for each pair, where that
pair puts the *current* frame: the cell's centre moved by the odometry displacement between that
frame and now. Votes w at positions p are accumulated; the strongest cluster is the coarse fix, and
its weighted centroid the sub-cell ("sliding") interpolation. One bad frame adds one vote among many.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class WindowConfig:
    w_min: int = 3
    w_max: int = 10
    tau: float = 0.35  # similarity threshold
    magnitude_power: float = 0.25  # weight of the magnitude ratio in the weighted cosine
    turn_deg: float = 25.0  # a heading change this large widens the window
    altitude_change: float = 0.15  # so does a relative scale change this large
    weighted: bool = True  # False: plain cosine (ablation)


@dataclass(frozen=True)
class WindowEntry:
    vector: np.ndarray  # unit PCA-space vector
    norm: float  # magnitude of the encoder output
    odometry: tuple[float, float]  # integrated frame-to-frame motion, working CRS metres
    heading_deg: float
    scale: float


@dataclass(frozen=True)
class Vote:
    x: float
    y: float
    weight: float  # summed similarity in the winning cluster
    share: float  # its share of all votes
    frames: int  # frames contributing to it


def weighted_cosine(
    query: np.ndarray, q_norm: float, cells: np.ndarray, c_norms: np.ndarray, power: float
) -> np.ndarray:
    """Cosine similarity scaled by the magnitude ratio min/max raised to `power`."""
    cos = cells @ query / np.maximum(np.linalg.norm(cells, axis=1) * np.linalg.norm(query), 1e-12)
    ratio = np.minimum(c_norms, q_norm) / np.maximum(np.maximum(c_norms, q_norm), 1e-12)
    return cos * ratio**power


class SlidingWindow:
    """The recent frames of one session and the vote over candidate cells."""

    def __init__(self, config: WindowConfig | None = None) -> None:
        self.config = config or WindowConfig()
        self.entries: deque[WindowEntry] = deque(maxlen=self.config.w_max)
        self._wide_for = 0

    @property
    def size(self) -> int:
        """Current window length: narrow in steady flight, wide after turns or altitude changes."""
        return self.config.w_max if self._wide_for > 0 else self.config.w_min

    def push(self, entry: WindowEntry) -> None:
        """Add the newest frame, widening the window if the motion changed sharply."""
        if self.entries:
            # compare with the oldest frame of the narrow window: a gradual turn counts too
            ref = list(self.entries)[-self.config.w_min] if len(self.entries) >= self.config.w_min else self.entries[0]
            turn = abs((entry.heading_deg - ref.heading_deg + 180.0) % 360.0 - 180.0)
            zoom = abs(np.log(max(entry.scale, 1e-9) / max(ref.scale, 1e-9)))
            if (turn >= self.config.turn_deg or zoom >= self.config.altitude_change) and self._wide_for == 0:
                self._wide_for = self.config.w_max  # counted from the start of the manoeuvre
        self._wide_for = max(0, self._wide_for - 1)
        self.entries.append(entry)

    def clear(self) -> None:
        self.entries.clear()

    def vote(
        self, cell_xy: np.ndarray, cell_vectors: np.ndarray, cell_norms: np.ndarray, bin_m: float
    ) -> Vote | None:
        """Accumulate the window's votes for the current position; None when nothing passes tau."""
        if not self.entries or len(cell_xy) == 0:
            return None
        cfg = self.config
        recent = list(self.entries)[-self.size :]
        now = np.asarray(recent[-1].odometry)
        positions, weights, frames = [], [], []
        for j, entry in enumerate(recent):
            power = cfg.magnitude_power if cfg.weighted else 0.0
            s = weighted_cosine(entry.vector, entry.norm, cell_vectors, cell_norms, power)
            keep = np.nonzero(s >= cfg.tau)[0]
            if keep.size == 0:
                continue
            shift = now - np.asarray(entry.odometry)
            positions.append(cell_xy[keep] + shift)
            weights.append(s[keep] - cfg.tau + 1e-3)
            frames.append(np.full(keep.size, j))
        if not positions:
            return None
        p = np.concatenate(positions)
        w = np.concatenate(weights)
        f = np.concatenate(frames)
        keys = np.floor(p / bin_m).astype(np.int64)
        acc: dict[tuple[int, int], float] = {}
        for (kx, ky), wt in zip(map(tuple, keys), w, strict=True):
            for dx in (-1, 0, 1):  # 3x3 smoothing of the vote map
                for dy in (-1, 0, 1):
                    acc[(kx + dx, ky + dy)] = acc.get((kx + dx, ky + dy), 0.0) + wt
        (bx, by), _ = max(acc.items(), key=lambda kv: kv[1])
        near = (np.abs(keys[:, 0] - bx) <= 1) & (np.abs(keys[:, 1] - by) <= 1)
        cx, cy = np.average(p[near], axis=0, weights=w[near])
        return Vote(float(cx), float(cy), float(w[near].sum()), float(w[near].sum() / w.sum()),
                    int(np.unique(f[near]).size))
