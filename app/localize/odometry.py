"""Frame-to-frame visual odometry on normalised frames (phase correlation)."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np

from app.localize.config import DEFAULT, OdometryConfig


def _centre_square(img: np.ndarray, side: int) -> np.ndarray:
    """The `side` square cut about the image's centre by whole pixels."""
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


def shift_from_key(key: np.ndarray, current: np.ndarray, predicted: np.ndarray,
                   cfg: OdometryConfig = DEFAULT.odometry) -> tuple[np.ndarray, float] | None:
    """Ground motion from `key` to `current` (working px, image axes, as `relative_shift`) and its response,
    measured where `predicted` says the current frame's centre lies in the key: the key's square around that
    point is compared with the current frame's centred square, so the correlation only has to find what the
    prediction missed. None when the two squares overlap too little."""
    kh, kw = key.shape[:2]
    ch, cw = current.shape[:2]
    reach = math.ceil(max(abs(float(predicted[0])), abs(float(predicted[1]))))
    side = min(min(kh, kw) - 2 * reach, ch, cw)
    side -= side % 2
    if side < max(cfg.min_side_px, cfg.dft_sides[-1]):
        return None
    at = ((kw - 1) / 2.0 + float(predicted[0]), (kh - 1) / 2.0 + float(predicted[1]))
    key_square = cv2.getRectSubPix(key, (side, side), at)
    current_square = cv2.getRectSubPix(current, (side, side), ((cw - 1) / 2.0, (ch - 1) / 2.0))
    residual = relative_shift(key_square, current_square, cfg)
    if residual is None:
        return None
    return predicted + np.array(residual[:2]), residual[2]


@dataclass
class KeyedOdometry:
    """Frame steps measured from a keyframe while the frames overlap it.

    Chained frame to frame, the steps' errors add up: on the cross-year NAIP flight R1 (5 m/px, steps of
    2-3 px) the sum of 20 steps was 50 m off (median), each step's 0.6 px a fifth of the step. Measured from
    the frame that started the chain instead, with the chain as the prediction, the error of any later frame is
    that of one comparison: 11 m after 20 frames (`scripts/odometry_drift.py`). A step is then the change of
    the keyed motion. The key is the last frame `anchor`ed (the session anchors every frame whose fix it
    accepted, so a tracked stream's steps stay frame to frame, where each step's own error is what matters,
    and a coasting one's are keyed from its last matched frame); a new key also starts when the motion from it
    passes `key_max_share` of the frame's side (the overlap shrinks), when the keyed measurement is weak or
    disagrees with the chain by more than `key_residual_px` (then the frame step is used, as measured), and
    when the frame step itself is not trusted. The session also re-keys after a step its outlier test refuses
    and `clear`s the chain whenever its frames' normalisation changes."""

    cfg: OdometryConfig = DEFAULT.odometry
    key: np.ndarray | None = None  # the normalised frame the chain starts from
    since_key: np.ndarray = field(default_factory=lambda: np.zeros(2))  # motion from the key to the last frame
    restart: bool = False  # the next step's current frame starts the chain (set by `clear`)

    def shift(self, previous: np.ndarray, current: np.ndarray, min_response: float) -> tuple[float, float, float] | None:
        """Ground motion (dx, dy) in working px from `previous` to `current` with its response, as
        `relative_shift`, measured from the key when it holds (`min_response`: the trust threshold of the step)."""
        step = relative_shift(previous, current, self.cfg)
        # an untrusted step, or `previous` in another normalisation (see `clear`): the chain starts here
        if step is None or step[2] <= min_response or not self.cfg.keyframes or self.restart:
            self.key, self.since_key, self.restart = current, np.zeros(2), False
            return step
        frame_step = np.array(step[:2])
        if self.key is None or self.key is previous:
            self.key, self.since_key = previous, frame_step
        else:
            predicted = self.since_key + frame_step
            keyed = shift_from_key(self.key, current, predicted, self.cfg)
            if keyed is not None and keyed[1] > min_response and float(np.hypot(*(keyed[0] - predicted))) <= \
                    self.cfg.key_residual_px:
                motion, response = keyed
                result = motion - self.since_key
                self.since_key = motion
                step = (float(result[0]), float(result[1]), float(response))
            else:
                self.key, self.since_key = previous, frame_step
        if float(np.hypot(*self.since_key)) > self.cfg.key_max_share * min(current.shape[:2]):
            self.key, self.since_key = current, np.zeros(2)
        return step

    def anchor(self, image: np.ndarray) -> None:
        """Start the next chain at this frame (`image`, its normalised frame, is the next step's previous)."""
        self.key, self.since_key, self.restart = image, np.zeros(2), False

    def clear(self) -> None:
        """Forget the key: the next chain starts at the next step's current frame (a frame normalised with
        another heading and scale than the one before, as when a stream without that telemetry locks or loses
        its track, cannot start one)."""
        self.key, self.since_key, self.restart = None, np.zeros(2), True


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
