"""The simulated camera's roll and pitch over a flight, and the attitude telemetry a gimbal IMU would send.

Conventions are app/geo/attitude.py's (roll right side down positive, pitch nose up positive, degrees
away from nadir). Per flight, each of roll and pitch is the sum of

- a constant: `offset_deg` plus a draw of N(0, `bias_deg`) (camera mounting, the trim against the wind);
- a smooth random process: an Ornstein-Uhlenbeck process of stationary 1-sigma `sigma_deg` and
  correlation time `tau_s` (gusts, the gimbal's slow wander);
- for roll only, the bank of a coordinated turn, roll = atan(v * turn_rate / g) from the route's speed
  and heading change, times `turn_gain` (0: a gimbal that levels the camera, 1: a camera fixed to the
  airframe);
- per frame, gimbal jitter: N(0, `jitter_deg`), independent between frames;

then clipped so that the tilt (the angle between the optical axis and the vertical) stays within
`max_tilt_deg` (roll and pitch scaled down together, the direction of the tilt kept).

Presets (tilt = angle from the vertical; measured over route R1 at half length, 40 frames at 10 m/s and
1 frame/s, 100 seeds):

- `GIMBAL` (the simulator's default for flights): a stabilised gimbal's residual, bias 0.5, OU 1.4 over
  3 s, jitter 0.2, no turn bank, clipped at 8: roll and pitch 1-sigma 1.47 degrees each, tilt 5th / 50th
  / 95th percentile 0.5 / 1.7 / 3.6, largest 6.0 (the clip is never reached): the level of the
  simulator's former per-frame 1.5 degree noise.
- `TILTED`: a camera fixed to a multirotor in wind: bias 4, OU 4 over 4 s, the full turn bank (R1's
  turns bank up to 14 degrees at 10 m/s), jitter 0.3, clipped at 20: tilt 5th / 25th / 50th / 75th /
  95th percentile 2.4 / 5.6 / 8.9 / 13.1 / 19.1 degrees, 4 % of frames at the 20 degree clip; roll
  1-sigma 8.1, pitch 5.6.
- `LEVEL`: every part zero: a perfect nadir camera.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from app.geo.attitude import Attitude, tilt_deg
from app.sim.route import Pose

G_MPS2 = 9.81


@dataclass(frozen=True)
class AttitudeModel:
    """How the camera's roll and pitch vary over a flight (see the module docstring); degrees, seconds."""

    offset_deg: tuple[float, float] = (0.0, 0.0)  # constant (roll, pitch) of every flight
    bias_deg: float = 0.5  # 1-sigma of the per-flight constant, each axis
    sigma_deg: float = 1.4  # stationary 1-sigma of the smooth process, each axis
    tau_s: float = 3.0  # its correlation time
    turn_gain: float = 0.0  # share of the coordinated-turn bank the camera sees (0: gimbal, 1: body-fixed)
    jitter_deg: float = 0.2  # per-frame gimbal jitter, each axis
    max_tilt_deg: float = 8.0  # tilt clipped to this

    @property
    def is_level(self) -> bool:
        return (self.offset_deg == (0.0, 0.0) and self.bias_deg == 0.0 and self.sigma_deg == 0.0
                and self.turn_gain == 0.0 and self.jitter_deg == 0.0)

    def track(self, poses: Sequence[Pose], rng: np.random.Generator) -> list[Attitude]:
        """The camera attitude at each pose of one flight."""
        n = len(poses)
        if n == 0:
            return []
        if self.is_level:
            return [Attitude() for _ in poses]
        # draws frame by frame (process, then jitter): a shorter flight gets the same attitudes as a prefix
        out = np.zeros((n, 2))
        const = np.asarray(self.offset_deg, float) + rng.normal(0.0, 1.0, 2) * self.bias_deg
        x = rng.normal(0.0, 1.0, 2) * self.sigma_deg
        for i, pose in enumerate(poses):
            if i:
                a = math.exp(-max(pose.t - poses[i - 1].t, 0.0) / max(self.tau_s, 1e-6))
                x = a * x + self.sigma_deg * math.sqrt(1.0 - a * a) * rng.normal(0.0, 1.0, 2)
            out[i] = const + x + rng.normal(0.0, 1.0, 2) * self.jitter_deg
        if self.turn_gain:
            out[:, 0] += self.turn_gain * turn_roll_deg(poses)
        return [clip_tilt(float(r), float(p), self.max_tilt_deg) for r, p in out]

    def sample(self, rng: np.random.Generator) -> Attitude:
        """One frame's attitude on its own: the constant, the stationary process and the jitter (no turn)."""
        if self.is_level:
            return Attitude()
        spread = math.sqrt(self.bias_deg**2 + self.sigma_deg**2 + self.jitter_deg**2)
        r, p = np.asarray(self.offset_deg, float) + rng.normal(0.0, 1.0, 2) * spread
        return clip_tilt(float(r), float(p), self.max_tilt_deg)


GIMBAL = AttitudeModel()
TILTED = AttitudeModel(bias_deg=4.0, sigma_deg=4.0, tau_s=4.0, turn_gain=1.0, jitter_deg=0.3, max_tilt_deg=20.0)
LEVEL = AttitudeModel(bias_deg=0.0, sigma_deg=0.0, turn_gain=0.0, jitter_deg=0.0, max_tilt_deg=0.0)
PRESETS = {"gimbal": GIMBAL, "tilted": TILTED, "level": LEVEL}


def turn_roll_deg(poses: Sequence[Pose]) -> np.ndarray:
    """The bank angle of a coordinated turn at each pose: atan(v * turn_rate / g), right turn positive."""
    n = len(poses)
    if n < 2:
        return np.zeros(n)
    t = np.array([p.t for p in poses], float)
    xy = np.array([[p.x, p.y] for p in poses], float)
    heading = np.unwrap(np.radians([p.heading_deg for p in poses]))
    rate = np.gradient(heading, t)  # rad/s, clockwise (a right turn) positive
    speed = np.hypot(*np.gradient(xy, t, axis=0).T)
    return np.degrees(np.arctan(speed * rate / G_MPS2))


def clip_tilt(roll_deg: float, pitch_deg: float, max_tilt_deg: float) -> Attitude:
    """The attitude with its tilt brought within `max_tilt_deg`, roll and pitch scaled down together."""
    if tilt_deg(roll_deg, pitch_deg) <= max_tilt_deg:
        return Attitude(roll_deg, pitch_deg)
    lo, hi = 0.0, 1.0
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if tilt_deg(mid * roll_deg, mid * pitch_deg) <= max_tilt_deg:
            lo = mid
        else:
            hi = mid
    return Attitude(lo * roll_deg, lo * pitch_deg)


def attitude_telemetry(truth: Sequence[Attitude], sigma_deg: float, rng: np.random.Generator
                       ) -> list[tuple[float, float]]:
    """What a gimbal IMU reports: each true (roll, pitch) plus N(0, sigma_deg) per frame and axis."""
    noise = rng.normal(0.0, 1.0, (len(truth), 2)) * sigma_deg
    return [(a.roll_deg + float(dr), a.pitch_deg + float(dp)) for a, (dr, dp) in zip(truth, noise, strict=True)]
