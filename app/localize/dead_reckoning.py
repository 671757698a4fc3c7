"""Where odometry has carried a track's last accepted fix: how far from it a relocalization may lie.

A track that is lost has flown on its odometry since its last fix. When the station sends heading and
altitude those steps are measured in the station's own pose, so the aircraft is near where they carried the
fix, give or take a share of the distance flown (the altitude's scale error, the steps' own noise) and
whatever it may have flown while no step could be measured. A relocalization far outside that is a
look-alike, however consistently it matches (a field pattern 420 m off matched six steps running while the
true place matched none), even if the aircraft could have flown there at full speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class DeadReckoning:
    """The last accepted fix (grid metres, its 95 % radius) and the stream's odometry since."""

    origin: np.ndarray
    origin_radius_m: float
    odometry: np.ndarray  # the stream's summed odometry at the fix
    flown_m: float = 0.0  # path length of the odometry steps since the fix
    blind_s: float = 0.0  # time since the fix without a measured (vetted) step

    def advance(self, step: np.ndarray | None, measured: bool, dt: float) -> None:
        """Take one frame's odometry: its step (None: none at all) and whether it was measured, not
        dead-reckoned."""
        if step is not None:
            self.flown_m += float(np.hypot(*step))
        if not measured:
            self.blind_s += max(0.0, dt)

    def position(self, odometry: np.ndarray) -> np.ndarray:
        """Where the odometry summed up to `odometry` has carried the fix."""
        return self.origin + (odometry - self.odometry)

    def reach_m(self, drift_share: float, max_speed_mps: float) -> float:
        """How far from `position` the aircraft may be (before the new fix's own radius): the fix's radius,
        `drift_share` of the distance flown, and full speed over the blind time."""
        return self.origin_radius_m + drift_share * self.flown_m + max_speed_mps * self.blind_s

    def allows(self, position: np.ndarray, radius_m: float, odometry: np.ndarray, drift_share: float,
               max_speed_mps: float, slack_m: float) -> bool:
        """Whether a fix at `position` with a 95 % radius `radius_m` is within reach of the dead-reckoned one."""
        reach = self.reach_m(drift_share, max_speed_mps) + radius_m + slack_m
        return math.hypot(*(position - self.position(odometry))) <= reach
