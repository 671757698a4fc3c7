"""Dense registration on gradient orientation: robust to seasonal and cross-sensor change."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from app.localize.config import DEFAULT, CorrelateConfig


def orientation_field(rgb_or_gray: np.ndarray, cfg: CorrelateConfig = DEFAULT.correlate) -> np.ndarray:
    """H x W x 2 float32: doubled-angle gradient orientation (cos 2t, sin 2t), softly normalised.

    Doubling the angle makes the field blind to contrast inversion (a field that turned from dark to
    bright between two dates keeps its edges' orientation), the soft normalisation to contrast.
    """
    gray = rgb_or_gray if rgb_or_gray.ndim == 2 else cv2.cvtColor(rgb_or_gray, cv2.COLOR_RGB2GRAY)
    g = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), cfg.smooth_sigma)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    energy = gx * gx + gy * gy + cfg.soft_eps
    return np.dstack([(gx * gx - gy * gy) / energy, (2.0 * gx * gy) / energy]).astype(np.float32)


@dataclass(frozen=True)
class Peak:
    """The best placement of a template inside a search field."""

    x: float  # sub-pixel position of the template's top-left corner in the search field
    y: float
    score: float  # normalised correlation at the peak, -1..1
    second: float  # best score at least `exclusion` px away from the peak
    width_px: float  # half width of the peak at half its height above the background, in px
    curvature: tuple[float, float, float] = (0.0, 0.0, 0.0)  # -d2r/dx2, -d2r/dy2, -d2r/dxdy at the peak
    psr: float = 0.0  # peak-to-sidelobe ratio: (peak - mean) / std of the response away from the peak

    def covariance_px(self, noise: float) -> np.ndarray:
        """2x2 position covariance (px^2): the inverse curvature of the peak scaled by `noise`.

        A peak on a straight road is sharp across the road and flat along it; so is this covariance.
        """
        hxx, hyy, hxy = self.curvature
        h = np.array([[hxx, hxy], [hxy, hyy]])
        evals, evecs = np.linalg.eigh(h)
        evals = np.clip(evals, 1e-4, None)
        return (evecs / evals) @ evecs.T * noise


def match(
    field: np.ndarray, template: np.ndarray, exclusion: int | None = None, cfg: CorrelateConfig = DEFAULT.correlate
) -> Peak | None:
    """Correlate an orientation template over a (larger) orientation field."""
    th, tw = template.shape[:2]
    fh, fw = field.shape[:2]
    if th > fh or tw > fw:
        return None
    response = cv2.matchTemplate(field, template, cv2.TM_CCOEFF_NORMED)
    np.nan_to_num(response, copy=False, nan=-1.0, posinf=-1.0, neginf=-1.0)
    _, best, _, (px, py) = cv2.minMaxLoc(response)
    dx, dy = _subpixel(response, px, py)
    radius = exclusion if exclusion is not None else max(cfg.exclusion_min_px, min(th, tw) // cfg.exclusion_divisor)
    masked = response.copy()
    masked[max(0, py - radius) : py + radius + 1, max(0, px - radius) : px + radius + 1] = -1.0
    second = float(masked.max()) if masked.size else -1.0
    psr = _psr(response, px, py, best, cfg)
    return Peak(px + dx, py + dy, float(best), second, _peak_width(response, px, py, second, cfg.width_max_px),
                _curvature(response, px, py), float(psr))


def _subpixel(r: np.ndarray, x: int, y: int) -> tuple[float, float]:
    """Parabola fit around an integer maximum."""

    def fit(a: float, b: float, c: float) -> float:
        den = a - 2 * b + c
        return 0.0 if abs(den) < 1e-9 else float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))

    h, w = r.shape
    dx = fit(r[y, x - 1], r[y, x], r[y, x + 1]) if 0 < x < w - 1 else 0.0
    dy = fit(r[y - 1, x], r[y, x], r[y + 1, x]) if 0 < y < h - 1 else 0.0
    return dx, dy


def _psr(r: np.ndarray, x: int, y: int, best: float, cfg: CorrelateConfig) -> float:
    """(peak - mean) / std of the response outside a small box around the peak."""
    keep = np.ones(r.shape, bool)
    e = cfg.psr_exclusion_px
    keep[max(0, y - e) : y + e + 1, max(0, x - e) : x + e + 1] = False
    side = r[keep]
    if side.size < cfg.psr_min_samples:
        return 0.0
    return (best - float(side.mean())) / max(float(side.std()), 1e-6)


def _curvature(r: np.ndarray, x: int, y: int) -> tuple[float, float, float]:
    """Negative second derivatives of the response at (x, y), two-pixel baseline for stability."""
    h, w = r.shape
    if not (2 <= x < w - 2 and 2 <= y < h - 2):
        return (0.0, 0.0, 0.0)
    c = r[y, x]
    hxx = (2 * c - r[y, x - 2] - r[y, x + 2]) / 4.0
    hyy = (2 * c - r[y - 2, x] - r[y + 2, x]) / 4.0
    hxy = -(r[y + 2, x + 2] - r[y + 2, x - 2] - r[y - 2, x + 2] + r[y - 2, x - 2]) / 16.0
    return float(hxx), float(hyy), float(hxy)


def _peak_width(r: np.ndarray, x: int, y: int, floor: float, max_px: int) -> float:
    """Mean distance from the peak to where the response falls halfway to the floor."""
    half = (r[y, x] + max(floor, 0.0)) / 2.0
    dists = []
    for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        cx, cy, d = x, y, 0
        while 0 <= cx < r.shape[1] and 0 <= cy < r.shape[0] and r[cy, cx] > half and d < max_px:
            cx, cy, d = cx + dx, cy + dy, d + 1
        dists.append(d)
    return float(np.mean(dists))
