"""Helpers shared by the baselines: frame -> map scale, north-up resampling, pixel <-> CRS."""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
from affine import Affine

from app.geo.camera import frame_gsd_m


def frame_scale(rgb: np.ndarray, telemetry: dict[str, Any], map_gsd_m: float, conf: dict[str, Any]) -> float:
    """Map pixels per frame pixel from altitude telemetry (the middle of the altitude range without it)."""
    hfov = telemetry.get("hfov_deg") or conf.get("hfov_deg", 60.0)
    alt = telemetry.get("altitude_m")
    if alt is None:
        lo, hi = conf.get("altitude_m", (60.0, 120.0))
        alt = math.sqrt(lo * hi)
    return frame_gsd_m(float(alt), float(hfov), rgb.shape[1]) / map_gsd_m


def north_up_square(rgb: np.ndarray, heading_deg: float, scale: float) -> np.ndarray:
    """Rotate the frame so north is up, scale it to the map GSD, keep the largest centred square."""
    h, w = rgb.shape[:2]
    theta = math.radians(heading_deg)
    half = min(w, h) / 2.0 / (abs(math.cos(theta)) + abs(math.sin(theta)))
    side = max(8, int(2 * half * scale))
    m = cv2.getRotationMatrix2D((w / 2.0, h / 2.0), -heading_deg, scale)
    m[0, 2] += side / 2.0 - w / 2.0
    m[1, 2] += side / 2.0 - h / 2.0
    src = cv2.GaussianBlur(rgb, (0, 0), 0.5 / scale) if scale < 0.8 else rgb
    return cv2.warpAffine(src, m, (side, side), flags=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REFLECT)


def gray(rgb: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


def px_to_xy(transform: Affine, px: float, py: float) -> tuple[float, float]:
    x, y = transform @ (px, py)
    return float(x), float(y)


def xy_to_px(transform: Affine, x: float, y: float) -> tuple[float, float]:
    px, py = ~transform @ (x, y)
    return float(px), float(py)
