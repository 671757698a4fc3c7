"""Frame-to-frame visual odometry on normalised frames (phase correlation)."""

from __future__ import annotations

import cv2
import numpy as np

ODOMETRY_PX = 128


def _prepare(img: np.ndarray) -> np.ndarray:
    gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32)
    side = gray.shape[0]
    if side > ODOMETRY_PX:
        gray = cv2.resize(gray, (ODOMETRY_PX, ODOMETRY_PX), interpolation=cv2.INTER_AREA)
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1)
    return np.sqrt(gx * gx + gy * gy)


def relative_shift(previous: np.ndarray, current: np.ndarray) -> tuple[float, float, float] | None:
    """Ground motion (dx, dy) in working pixels from `previous` to `current`, with its response.

    Both are north-up frames at the working GSD (same size). The frame content shifts opposite to
    the camera: a camera moving east sees the ground move west.
    """
    if previous.shape != current.shape:
        return None
    scale = previous.shape[0] / min(previous.shape[0], ODOMETRY_PX)
    a, b = _prepare(previous), _prepare(current)
    window = cv2.createHanningWindow(a.shape[::-1], cv2.CV_32F)
    (sx, sy), response = cv2.phaseCorrelate(a, b, window)
    return -sx * scale, -sy * scale, float(response)
