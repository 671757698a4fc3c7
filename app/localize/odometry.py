"""Frame-to-frame visual odometry on normalised frames (phase correlation)."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np

from app.localize.config import DEFAULT, OdometryConfig


def _centre_square(img: np.ndarray, side: int) -> np.ndarray:
    h, w = img.shape[:2]
    y0, x0 = (h - side) // 2, (w - side) // 2
    return img[y0 : y0 + side, x0 : x0 + side]


def _prepare(img: np.ndarray, side: int, size: int) -> np.ndarray:
    gray: np.ndarray = cv2.cvtColor(_centre_square(img, side), cv2.COLOR_RGB2GRAY).astype(np.float32)
    if side != size:
        gray = cv2.resize(gray, (size, size), interpolation=cv2.INTER_AREA)
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1)
    return np.sqrt(gx * gx + gy * gy)


def _common_side(previous: np.ndarray, current: np.ndarray) -> int:
    """The side of the centred square both frames hold, px."""
    return min(previous.shape[0], previous.shape[1], current.shape[0], current.shape[1])


def step_sigma_px(previous: np.ndarray, current: np.ndarray, cfg: OdometryConfig = DEFAULT.odometry) -> float:
    """1-sigma error per axis of `relative_shift` between these frames, working px. It grows with the compared
    square: the step errors of real flights (tilt and heading noise between the two normalisations, parallax)
    are a near-constant share of the frame's side, not a fixed number of pixels."""
    return max(cfg.sigma_px, cfg.sigma_share * _common_side(previous, current))


def relative_shift(
    previous: np.ndarray, current: np.ndarray, cfg: OdometryConfig = DEFAULT.odometry
) -> tuple[float, float, float] | None:
    """Ground motion (dx, dy) in working pixels from `previous` to `current`, with its response.

    Both are north-up frames at the working GSD; their sizes may differ (heading and altitude change
    the normalised square): the common centred square is compared, resampled to a size with an even, unpadded
    DFT (`cfg.dft_sides`: an odd DFT size biases the shift by 0.5 px). The frame content shifts opposite to
    the camera: a camera moving east sees the ground move west.
    """
    side = _common_side(previous, current)
    if side < cfg.min_side_px:
        return None
    size = next(n for n in cfg.dft_sides if n <= side)
    if side < cfg.dft_sides[0]:  # small frames: crop to the DFT size rather than resample (no interpolation error)
        side = size
    scale = side / size
    a, b = _prepare(previous, side, size), _prepare(current, side, size)
    window = cv2.createHanningWindow((size, size), cv2.CV_32F)
    (sx, sy), response = cv2.phaseCorrelate(a, b, window)
    return -sx * scale, -sy * scale, float(response)


@dataclass
class RecentMotion:
    """The last three measured odometry velocities of a stream (grid m/s, with their times): a new step is vetted
    against their median, and a step that is an outlier or could not be measured is dead-reckoned on the latest
    velocity that passed."""

    cfg: OdometryConfig = DEFAULT.odometry
    velocities: deque[tuple[float, np.ndarray]] = field(default_factory=lambda: deque(maxlen=3))
    trusted: tuple[float, np.ndarray] | None = None  # the latest step that passed: its time and velocity

    def step(self, measured: np.ndarray | None, sigma_m: float, t: float, dt: float) -> tuple[np.ndarray | None, bool]:
        """The nadir's motion to integrate over the `dt` seconds before time `t`, and whether it is the measured
        step (True) or dead-reckoned (False); None when there is neither. `measured` (grid metres, None when the
        correlation gave no trusted step) has a 1-sigma error of `sigma_m` per axis."""
        if dt <= 0.0:
            return None, False
        if measured is not None:
            self.velocities.append((t, measured / dt))  # outliers too: a real change of motion soon makes the median
            recent = [v for when, v in self.velocities if t - when <= self.cfg.dead_reckon_s]
            allowed = self.cfg.max_accel_mps2 * dt + 3.0 * math.sqrt(2.0) * sigma_m / dt
            median = np.median(np.array(recent), axis=0)
            if len(recent) < 3 or float(np.hypot(*(measured / dt - median))) <= allowed:
                self.trusted = (t, measured / dt)
                return measured, True
        if self.trusted is None or t - self.trusted[0] > self.cfg.dead_reckon_s:
            return None, False
        return self.trusted[1] * dt, False

    def clear(self) -> None:
        """Forget the recent motion (e.g. after a handover into another CRS)."""
        self.velocities.clear()
        self.trusted = None
