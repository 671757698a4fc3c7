"""The localizability predictor: how well a frame over a map cell can be fixed, from the map alone.

Three cues per cell, all measured at ingestion:
- `d_far`: cosine distance from the cell's stored vector to the nearest cell that does not overlap it
  (centre farther than one cell size). Small = a look-alike elsewhere (repeated pattern, uniform fields).
- `grad`: RMS grey-level gradient of the cell's working-raster crop (grey levels per pixel): texture.
- `isotropy`: smallest / largest eigenvalue of the crop's structure tensor (0: every edge runs one way, so
  the fix slides along it; 1: edges in all directions).

`p_unique` (the probability of a unique, correct lock) is a logistic model of those cues. The predicted
95 % error radius mixes a correct lock (`lock_error_px` working pixels at the reference altitude, widened
when the texture is one-directional) with a wrong one (anywhere within `wrong_lock_m`): when p >= 0.95
the radius is the lock's own; below, the 95 % quantile falls in the wrong-lock part,
`wrong_lock_m * (0.95 - p) / (1 - p)`. The constants come from `scripts/calibrate_localizability.py`
on cross-year NAIP frames (trainable data only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

TEXTURE_PX = 128  # crops are reduced to at most this many pixels a side before the texture cues
QUANTILE = 0.95


@dataclass(frozen=True)
class CellCues:
    """The measured cues of one cell (see the module docstring)."""

    d_far: float
    grad: float
    isotropy: float


@dataclass(frozen=True)
class LocalizabilityModel:
    """The calibrated constants: logit(p) = bias + w_far*d_far + w_grad*log1p(grad) + w_iso*isotropy."""

    bias: float
    w_far: float
    w_grad: float
    w_iso: float
    lock_error_px: float  # 95 % error of a correct lock, in working pixels, at the reference altitude
    wrong_lock_m: float  # how far a wrong lock lands (its 95 % quantile, metres)

    def p_unique(self, cues: CellCues) -> float:
        """The probability (0..1) of a unique, correct lock for a frame over the cell."""
        z = (self.bias + self.w_far * cues.d_far + self.w_grad * math.log1p(max(cues.grad, 0.0))
             + self.w_iso * cues.isotropy)
        return 1.0 / (1.0 + math.exp(-max(-50.0, min(50.0, z))))

    def predicted_error_m(self, cues: CellCues, p_unique: float, gsd_m: float) -> float:
        """The predicted 95 % error radius (metres) of a frame over the cell at the reference altitude."""
        lock = self.lock_error_px * gsd_m / math.sqrt(max(cues.isotropy, 0.05))
        if p_unique >= QUANTILE:
            return lock
        return max(lock, self.wrong_lock_m * (QUANTILE - p_unique) / (1.0 - p_unique))


# Fitted by scripts/calibrate_localizability.py (see README, "Localizability map").
MODEL = LocalizabilityModel(bias=-2.0, w_far=20.0, w_grad=0.6, w_iso=1.0, lock_error_px=3.0, wrong_lock_m=1500.0)


def texture_cues(rgb: np.ndarray) -> tuple[float, float]:
    """(RMS gradient in grey levels per working pixel, structure-tensor isotropy 0..1) of a cell crop."""
    grey: np.ndarray = cv2.cvtColor(np.ascontiguousarray(rgb[..., :3]), cv2.COLOR_RGB2GRAY).astype(np.float32)
    side = max(grey.shape[:2])
    scale = 1.0
    if side > TEXTURE_PX:
        scale = side / TEXTURE_PX
        grey = cv2.resize(grey, (max(1, round(grey.shape[1] / scale)), max(1, round(grey.shape[0] / scale))),
                          interpolation=cv2.INTER_AREA)
    grey = cv2.GaussianBlur(grey, (0, 0), 1.0)
    gx = np.asarray(cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3), np.float64) / 8.0
    gy = np.asarray(cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3), np.float64) / 8.0
    jxx, jyy, jxy = float(np.mean(gx * gx)), float(np.mean(gy * gy)), float(np.mean(gx * gy))
    grad = math.sqrt(max(jxx + jyy, 0.0)) / scale  # per working pixel
    half_trace, det = (jxx + jyy) / 2, jxx * jyy - jxy * jxy
    root = math.sqrt(max(half_trace * half_trace - det, 0.0))
    big, small = half_trace + root, half_trace - root
    isotropy = float(small / big) if big > 1e-9 else 0.0
    return grad, max(0.0, min(1.0, isotropy))


def far_distance(
    rows: np.ndarray, cols: np.ndarray, distances: np.ndarray, row: int, col: int, exclusion_strides: float,
) -> float:
    """The smallest of `distances` among the hits whose grid offset from (row, col) exceeds the exclusion
    radius (in strides); the largest distance seen when every hit lies inside it (a lower bound)."""
    if distances.size == 0:
        return 2.0
    far = np.hypot(rows - row, cols - col) > exclusion_strides
    return float(distances[far].min()) if far.any() else float(distances.max())
