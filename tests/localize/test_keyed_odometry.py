"""Frame steps measured from a keyframe: one comparison's error after many frames, not the sum of every step's."""

from __future__ import annotations

import math

import numpy as np

from app.localize.config import DEFAULT
from app.localize.frame import north_up
from app.localize.odometry import KeyedOdometry, relative_shift, shift_from_key
from app.sim.render import render_view

from .imagery import Raster

RATIO = 0.4  # map px per frame px: a 256 px frame covers about 100 map px, as NAIP frames at 400-500 m do
START = (420.0, 330.0)
THRESHOLD = DEFAULT.odometry.min_response


def _normalised(raster: Raster, centre: tuple[float, float], heading: float, told_heading: float,
                told_ratio: float) -> np.ndarray:
    """A frame rendered at `heading` and normalised north-up with the heading and scale a station told."""
    frame = render_view(raster.rgb, centre, heading, RATIO, 256)
    return north_up(frame, told_heading, told_ratio)


def _flight(raster: Raster, frames: int, step: tuple[float, float], seed: int) -> list[np.ndarray]:
    """Frames of a camera moving `step` map px per frame, normalised with noisy told heading (1.5 deg) and
    altitude (2 %), as the eval's telemetry sends them."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(frames):
        centre = (START[0] + step[0] * k, START[1] + step[1] * k)
        heading = 30.0 + 0.5 * k
        out.append(_normalised(raster, centre, heading, heading + rng.normal(0.0, 1.5),
                               RATIO * (1.0 + rng.normal(0.0, 0.02))))
    return out


def test_shift_from_key_finds_what_the_prediction_missed(map_2020: Raster) -> None:
    key = _normalised(map_2020, START, 0.0, 0.0, RATIO)
    moved = _normalised(map_2020, (START[0] + 14.0, START[1] - 9.0), 0.0, 0.0, RATIO)
    result = shift_from_key(key, moved, np.array([12.5, -7.0]))  # 2.5 px off the truth
    assert result is not None
    motion, response = result
    print(f"keyed motion {motion.round(2)} against (14, -9), response {response:.2f}")
    assert math.hypot(motion[0] - 14.0, motion[1] + 9.0) < 0.3
    assert response > THRESHOLD


def test_shift_from_key_refuses_a_prediction_beyond_the_overlap(map_2020: Raster) -> None:
    key = _normalised(map_2020, START, 0.0, 0.0, RATIO)
    far = _normalised(map_2020, (START[0] + 60.0, START[1]), 0.0, 0.0, RATIO)
    assert shift_from_key(key, far, np.array([60.0, 0.0])) is None  # too little of the key left to compare


def test_keyed_steps_drift_less_than_chained_frame_steps(map_2020: Raster) -> None:
    """30 frames moving 1.3 px each (NAIP at 1 frame/s moves 2-3), six seeds: the keyed steps' sum ends within a
    pixel of the truth on average (0.5-1.3 px, mean 0.9), the frame-to-frame sum 0.3-2.7 px off (mean 1.5)."""
    step = (1.1, -0.7)
    keyed_err, chained_err = [], []
    for seed in (1, 2, 3, 4, 5, 6):
        frames = _flight(map_2020, 30, step, seed)
        odometry = KeyedOdometry()
        keyed, chained = np.zeros(2), np.zeros(2)
        for a, b in zip(frames, frames[1:], strict=False):
            k = odometry.shift(a, b, THRESHOLD)
            c = relative_shift(a, b)
            assert k is not None and c is not None
            keyed += k[:2]
            chained += c[:2]
        truth = np.array(step) * (len(frames) - 1)
        keyed_err.append(float(np.hypot(*(keyed - truth))))
        chained_err.append(float(np.hypot(*(chained - truth))))
    print(f"after 29 steps: keyed {np.round(keyed_err, 2)} px, frame to frame {np.round(chained_err, 2)} px")
    assert np.mean(keyed_err) < 1.0 and max(keyed_err) < 1.5
    assert np.mean(keyed_err) < 0.65 * np.mean(chained_err)


def test_a_new_key_starts_when_the_motion_passes_its_share_of_the_frame(map_2020: Raster) -> None:
    frames = _flight(map_2020, 12, (4.0, 0.0), seed=4)  # 4 px a frame: the 30 % share is passed within 9 frames
    odometry = KeyedOdometry()
    keys = []
    for a, b in zip(frames, frames[1:], strict=False):
        odometry.shift(a, b, THRESHOLD)
        keys.append(id(odometry.key))
        assert math.hypot(*odometry.since_key) <= DEFAULT.odometry.key_max_share * min(b.shape[:2])
    assert len(set(keys)) >= 2


def test_a_cleared_chain_starts_at_the_current_frame(map_2020: Raster) -> None:
    """After `clear` (the frames' normalisation changed) the frame before is no key: the next one is."""
    frames = _flight(map_2020, 4, (1.0, 0.0), seed=6)
    odometry = KeyedOdometry()
    odometry.shift(frames[0], frames[1], THRESHOLD)
    odometry.shift(frames[1], frames[2], THRESHOLD)
    odometry.clear()
    step = odometry.shift(frames[2], frames[3], THRESHOLD)
    assert step is not None and step == relative_shift(frames[2], frames[3])  # the frame step, as measured
    assert odometry.key is frames[3] and not odometry.since_key.any()


def test_an_untrusted_frame_step_starts_afresh_from_the_current_frame(map_2020: Raster) -> None:
    frames = _flight(map_2020, 4, (1.0, 0.0), seed=5)
    noise = np.random.default_rng(0).integers(0, 255, frames[0].shape, dtype=np.uint8)
    odometry = KeyedOdometry()
    odometry.shift(frames[0], frames[1], THRESHOLD)
    odometry.shift(frames[1], frames[2], THRESHOLD)
    result = odometry.shift(frames[2], noise, THRESHOLD)  # nothing in common: the step is not trusted
    assert result is not None and result[2] <= THRESHOLD
    assert odometry.key is noise and not odometry.since_key.any()
