"""The sliding-window matcher (Algorithm 1 of the method), made motion-aware.

Each of the last W frames is compared with the candidate cells by weighted cosine similarity; pairs
at or above tau form the weight matrix w. The position matrix p holds, for each pair, where that
pair puts the *current* frame: the cell's centre moved by the odometry displacement between that
frame and now. Votes w at positions p are accumulated; the strongest cluster is the coarse fix, and
its weighted centroid the sub-cell ("sliding") interpolation. One bad frame adds one vote among many.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from app.localize.config import WindowConfig
from app.store.models import Neighbour

__all__ = ["Nearest", "SlidingWindow", "Vote", "WindowConfig", "WindowEntry", "weighted_cosine"]

Nearest = Callable[[np.ndarray], Sequence[Neighbour]]  # a frame's vector -> its nearest cells (cosine distance)


@dataclass(frozen=True)
class WindowEntry:
    vector: np.ndarray | None  # unit PCA-space vector; None while the frame waits to be encoded (`fill`)
    norm: float  # magnitude of the encoder output
    odometry: tuple[float, float]  # integrated frame-to-frame motion, working CRS metres
    heading_deg: float
    scale: float
    crop: np.ndarray | None = None  # the frame's retrieval crop, kept while its vector waits

    @property
    def unit(self) -> np.ndarray:
        """The vector; ValueError for an entry not encoded yet."""
        if self.vector is None:
            raise ValueError("the window has frames not encoded yet: fill it before it votes")
        return self.vector


@dataclass(frozen=True)
class Vote:
    x: float
    y: float
    weight: float  # summed similarity in the winning cluster
    share: float  # its share of all votes
    frames: int  # frames contributing to it


def weighted_cosine(
    query: np.ndarray, q_norm: float, cells: np.ndarray, c_norms: np.ndarray, power: float,
    lengths: np.ndarray | None = None,
) -> np.ndarray:
    """Cosine similarity scaled by the magnitude ratio min/max raised to `power`.

    `lengths` are the rows' Euclidean lengths, `np.linalg.norm(cells, axis=1)` (computed when omitted).
    """
    if lengths is None:
        lengths = np.linalg.norm(cells, axis=1)
    cos = cells @ query / np.maximum(lengths * np.linalg.norm(query), 1e-12)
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

    def fill(self, encode: Callable[[np.ndarray], tuple[np.ndarray, float]]) -> int:
        """Encode the frames that vote now (the last `size`) among those pushed with only their crop
        (`encode(crop)` -> unit vector, norm), in place; how many were encoded. Older ones wait until a wider
        window needs them; a track that holds encodes nothing."""
        done = 0
        for i in range(max(0, len(self.entries) - self.size), len(self.entries)):
            entry = self.entries[i]
            if entry.vector is None and entry.crop is not None:
                vector, norm = encode(entry.crop)
                self.entries[i] = replace(entry, vector=vector, norm=norm, crop=None)
                done += 1
        return done

    def vote(
        self, cell_xy: np.ndarray, cell_vectors: np.ndarray, cell_norms: np.ndarray, bin_m: float,
        cell_lengths: np.ndarray | None = None,
    ) -> Vote | None:
        """Accumulate the window's votes over every given cell; None when nothing passes tau.

        `cell_lengths` (the vectors' Euclidean lengths) come precomputed from the region context.
        """
        if not self.entries or len(cell_xy) == 0:
            return None
        cfg = self.config
        if cell_lengths is None:
            cell_lengths = np.linalg.norm(cell_vectors, axis=1)
        power = cfg.magnitude_power if cfg.weighted else 0.0
        lengths = cell_lengths

        def score(entry: WindowEntry) -> tuple[np.ndarray, np.ndarray]:
            s = weighted_cosine(entry.unit, entry.norm, cell_vectors, cell_norms, power, lengths)
            keep = np.nonzero(s >= cfg.tau)[0]
            return cell_xy[keep], s[keep]

        return self._accumulate(score, bin_m)

    def vote_nearest(self, nearest: Nearest, bin_m: float) -> Vote | None:
        """The same vote over each frame's nearest cells only (`nearest(vector)`: cosine k-NN of the store).

        For regions too large to hold their cells: the pairs at or above tau that fall outside a frame's k
        nearest cells do not vote.
        """
        if not self.entries:
            return None
        cfg = self.config
        power = cfg.magnitude_power if cfg.weighted else 0.0

        def score(entry: WindowEntry) -> tuple[np.ndarray, np.ndarray]:
            hits = nearest(entry.unit)
            xy = np.array([[h.cell.x, h.cell.y] for h in hits], np.float64).reshape(-1, 2)
            cos = 1.0 - np.array([h.distance for h in hits], np.float64)
            norms = np.array([h.cell.norm for h in hits], np.float64)
            ratio = np.minimum(norms, entry.norm) / np.maximum(np.maximum(norms, entry.norm), 1e-12)
            s = cos * ratio**power
            keep = np.nonzero(s >= cfg.tau)[0]
            return xy[keep], s[keep]

        return self._accumulate(score, bin_m)

    def _accumulate(
        self, score: Callable[[WindowEntry], tuple[np.ndarray, np.ndarray]], bin_m: float
    ) -> Vote | None:
        """Votes of the recent frames: `score(entry)` gives the (x, y) and similarity of its pairs at or above tau."""
        cfg = self.config
        reach = range(-cfg.smoothing_bins, cfg.smoothing_bins + 1)
        recent = list(self.entries)[-self.size :]
        now = np.asarray(recent[-1].odometry)
        positions, weights, frames = [], [], []
        for j, entry in enumerate(recent):
            xy, s = score(entry)
            if s.size == 0:
                continue
            shift = now - np.asarray(entry.odometry)
            positions.append(xy + shift)
            weights.append(s - cfg.tau + cfg.vote_floor)
            frames.append(np.full(s.size, j))
        if not positions:
            return None
        p = np.concatenate(positions)
        w = np.concatenate(weights)
        f = np.concatenate(frames)
        keys = np.floor(p / bin_m).astype(np.int64)
        acc: dict[tuple[int, int], float] = {}
        for (kx, ky), wt in zip(map(tuple, keys), w, strict=True):
            for dx in reach:  # (2 r + 1)^2 smoothing of the vote map (3 x 3 by default)
                for dy in reach:
                    acc[(kx + dx, ky + dy)] = acc.get((kx + dx, ky + dy), 0.0) + wt
        (bx, by), _ = max(acc.items(), key=lambda kv: kv[1])
        r = cfg.smoothing_bins
        near = (np.abs(keys[:, 0] - bx) <= r) & (np.abs(keys[:, 1] - by) <= r)
        cx, cy = np.average(p[near], axis=0, weights=w[near])
        return Vote(float(cx), float(cy), float(w[near].sum()), float(w[near].sum() / w.sum()),
                    int(np.unique(f[near]).size))
