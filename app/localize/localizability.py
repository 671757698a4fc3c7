"""The localizability predictor: how well a frame over a map cell can be fixed, from the map alone.

Cues per cell, all measured at ingestion:
- `d_far`: cosine distance from the cell's stored vector to its nearest cells that do not overlap it (centre
  farther than one cell size; the mean of the FAR_HITS nearest). Small = look-alikes elsewhere for retrieval.
- `look_alike`: the best normalised correlation of the cell's gradient-orientation field (the field dense
  registration matches) at any placement more than half a cell away within LOOK_ALIKE_CELLS cell sizes:
  repeated patterns.
- `edges`: share of the crop's pixels with a gradient over EDGE_GREY grey levels per pixel (roads, buildings,
  tree rows: the structure that survives from one year to the next, where crop fields do not).
- `isotropy`: smallest / largest eigenvalue of the crop's structure tensor (0: every edge runs one way, so a
  fix slides along it), which widens the error of a correct lock.

`p_unique` (the probability of a unique, correct lock) is a logistic model of `d_far` and `edges` (the two cues
whose fit on one pair of NAIP dates held on another; contrast and the look-alike score as such did not),
times a repeat factor: a look-alike near 1 means the pattern repeats and no lock can be unique, so the factor
falls linearly from 1 at REPEAT_FROM to 0 at REPEAT_TO. Those two are a stated rule, not a fit: NAIP has no
such repeats (its look-alike scores stay under 0.32). The predicted
95 % error radius mixes a correct lock (`lock_error_px` working pixels, divided by sqrt(isotropy)) with a
wrong or missing one (anywhere within `wrong_lock_m`): when p >= 0.95 the radius is the lock's own; below,
the 95 % quantile falls in the other part, `wrong_lock_m * (0.95 - p) / (1 - p)`. The constants come from
`scripts/calibrate_localizability.py` on cross-year NAIP frames (trainable data only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from app.localize.correlate import orientation_field

TEXTURE_PX = 128  # crops are reduced to at most this many pixels a side before the texture cues
QUANTILE = 0.95
FAR_HITS = 5  # non-overlapping nearest cells averaged into d_far
LOOK_ALIKE_CELLS = 2  # the look-alike search reaches this many cell sizes around the cell
LOOK_ALIKE_PX = 32  # the look-alike search shrinks the cell to about this many pixels (at least)
EDGE_GREY = 16.0  # grey levels per working pixel that make an edge pixel
REPEAT_FROM, REPEAT_TO = 0.45, 0.75  # look_alike over which the repeat factor falls from 1 to 0


@dataclass(frozen=True)
class CellCues:
    """The measured cues of one cell (see the module docstring)."""

    d_far: float
    look_alike: float
    edges: float
    isotropy: float


@dataclass(frozen=True)
class LocalizabilityModel:
    """The calibrated constants: logit(p) = bias + w_far * d_far + w_edges * edges."""

    bias: float
    w_far: float
    w_edges: float
    lock_error_px: float  # 95 % error of a correct lock, in working pixels, at the reference altitude
    wrong_lock_m: float  # how far a wrong lock lands (its 95 % quantile, metres)

    def p_unique(self, cues: CellCues) -> float:
        """The probability (0..1) of a unique, correct lock for a frame over the cell."""
        z = self.bias + self.w_far * cues.d_far + self.w_edges * cues.edges
        repeat = min(1.0, max(0.0, (REPEAT_TO - cues.look_alike) / (REPEAT_TO - REPEAT_FROM)))
        return repeat / (1.0 + math.exp(-max(-50.0, min(50.0, z))))

    def predicted_error_m(self, cues: CellCues, p_unique: float, gsd_m: float) -> float:
        """The predicted 95 % error radius (metres) of a frame over the cell at the reference altitude."""
        return self.error_for(p_unique, cues.isotropy, gsd_m)

    def error_for(self, p_unique: float, isotropy: float, gsd_m: float) -> float:
        """The 95 % quantile of the mixture of a correct lock (its error widened by low `isotropy`) with
        probability `p_unique` and a wrong or missing one otherwise (metres)."""
        lock = self.lock_error_px * gsd_m / math.sqrt(max(isotropy, 0.05))
        if p_unique >= QUANTILE:
            return lock
        return max(lock, self.wrong_lock_m * (QUANTILE - p_unique) / (1.0 - p_unique))


# Fitted by `scripts/calibrate_localizability.py` (NAIP map 2014 / frames 2018 and map 2016 / frames 2019,
# 150 cells x 2 frames each, pooled; in-sample AUC 0.677, each pair's fit on the other 0.644 / 0.679).
MODEL = LocalizabilityModel(bias=-2.563, w_far=5.347, w_edges=33.72, lock_error_px=1.69, wrong_lock_m=3272.0)


def texture_cues(rgb: np.ndarray) -> tuple[float, float]:
    """(share of edge pixels, structure-tensor isotropy 0..1) of a cell crop."""
    grey: np.ndarray = cv2.cvtColor(np.ascontiguousarray(rgb[..., :3]), cv2.COLOR_RGB2GRAY).astype(np.float32)
    side = max(grey.shape[:2])
    scale = 1.0
    if side > TEXTURE_PX:
        scale = side / TEXTURE_PX
        grey = cv2.resize(grey, (max(1, round(grey.shape[1] / scale)), max(1, round(grey.shape[0] / scale))),
                          interpolation=cv2.INTER_AREA)
    grey = cv2.GaussianBlur(grey, (0, 0), 1.0)
    gx = np.asarray(cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3), np.float64) / 8.0 / scale  # per working pixel
    gy = np.asarray(cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3), np.float64) / 8.0 / scale
    edges = float(np.mean(np.hypot(gx, gy) > EDGE_GREY))
    jxx, jyy, jxy = float(np.mean(gx * gx)), float(np.mean(gy * gy)), float(np.mean(gx * gy))
    half_trace, det = (jxx + jyy) / 2, jxx * jyy - jxy * jxy
    root = math.sqrt(max(half_trace * half_trace - det, 0.0))
    big, small = half_trace + root, half_trace - root
    isotropy = float(small / big) if big > 1e-9 else 0.0
    return edges, max(0.0, min(1.0, isotropy))


def look_alike_shrink(n: int) -> int:
    """The factor a look-alike search shrinks an n-pixel cell (and its surroundings) by."""
    return max(1, n // LOOK_ALIKE_PX)


def look_alike(window: np.ndarray, x: int, y: int, n: int) -> float:
    """The best normalised correlation (0..1) of the orientation field of the n x n cell at (x, y) of `window`
    (RGB, the cell and its surroundings) at placements more than n / 2 pixels from its own; 0 when none.
    Computed on the window shrunk by n // LOOK_ALIKE_PX."""
    shrink = look_alike_shrink(n)  # a repeat shows at a coarser scale too, for a fraction of the work
    if shrink > 1:
        h, w = window.shape[0] // shrink, window.shape[1] // shrink
        window = cv2.resize(np.ascontiguousarray(window[: h * shrink, : w * shrink, :3]), (w, h),
                            interpolation=cv2.INTER_AREA)
        x, y, n = x // shrink, y // shrink, n // shrink
    field = orientation_field(np.ascontiguousarray(window[..., :3]))
    template = field[y : y + n, x : x + n]
    if template.shape[:2] != (n, n) or field.shape[0] <= n or field.shape[1] <= n:
        return 0.0
    scores = cv2.matchTemplate(field, np.ascontiguousarray(template), cv2.TM_CCORR_NORMED)
    rows, cols = np.ogrid[: scores.shape[0], : scores.shape[1]]
    away = (rows - y) ** 2 + (cols - x) ** 2 > (n / 2) ** 2
    return float(np.clip(scores[away].max(), 0.0, 1.0)) if away.any() else 0.0


def far_distance(
    rows: np.ndarray, cols: np.ndarray, distances: np.ndarray, row: int, col: int, exclusion_strides: float,
) -> float:
    """The mean of the FAR_HITS smallest `distances` among the hits whose grid offset from (row, col) exceeds
    the exclusion radius (in strides), the largest distance seen standing in for missing ones (a lower bound)."""
    if distances.size == 0:
        return 2.0
    far = np.sort(distances[np.hypot(rows - row, cols - col) > exclusion_strides])[:FAR_HITS]
    filled = np.concatenate([far, np.full(FAR_HITS - far.size, distances.max())])
    return float(filled.mean())
