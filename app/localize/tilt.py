"""A stream's camera tilt over time: roll and pitch per axis as a mean-reverting random process (an
Ornstein-Uhlenbeck process around level flight, with the spread of tilts a camera is assumed to have),
fused with each frame's own estimate (the camera pose from the metric fit) by a Kalman filter.

A frame whose own perspective does not determine its tilt is rectified, and its nadir placed, with the
prediction; one that does is fused with it, so a noisy estimate is tempered by the recent ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.geo.attitude import Attitude


@dataclass(frozen=True)
class TiltEstimate:
    """An attitude with its 1-sigma (degrees, per axis), the camera height it came with, and its source."""

    attitude: Attitude
    sigma_deg: float
    height_m: float | None
    source: str  # "fused" (the station's with the frame's) or "estimated"


class TiltTrack:
    """Roll and pitch of one stream's camera. Between estimates the expectation relaxes towards level with
    time constant `tau_s` and its spread towards `sigma_deg` (what is assumed of a frame with no estimate)."""

    def __init__(self, tau_s: float, sigma_deg: float) -> None:
        self.tau_s = tau_s
        self.sigma_deg = sigma_deg
        self._mean: np.ndarray | None = None  # roll, pitch (deg)
        self._var = np.zeros(2)
        self._t = 0.0

    def _prior(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        assert self._mean is not None
        keep = math.exp(-max(0.0, t - self._t) / self.tau_s)
        return self._mean * keep, self._var * keep**2 + self.sigma_deg**2 * (1.0 - keep**2)

    def predict(self, t: float) -> tuple[Attitude, float] | None:
        """The attitude expected at time t and its 1-sigma (the larger axis); None before any estimate."""
        if self._mean is None:
            return None
        mean, var = self._prior(t)
        return Attitude(float(mean[0]), float(mean[1])), math.sqrt(float(var.max()))

    def update(self, measured: Attitude, cov_deg2: np.ndarray, t: float) -> tuple[Attitude, float]:
        """Fuse a frame's own estimate (2 x 2 roll/pitch covariance, deg^2); returns the fused attitude and sigma."""
        z = np.array([measured.roll_deg, measured.pitch_deg])
        r = np.maximum(np.diag(cov_deg2), 1e-6)
        if self._mean is None:
            mean, prior = np.zeros(2), np.full(2, self.sigma_deg**2)
        else:
            mean, prior = self._prior(t)
        gain = prior / (prior + r)
        self._mean = mean + gain * (z - mean)
        self._var = (1.0 - gain) * prior
        self._t = t
        return Attitude(float(self._mean[0]), float(self._mean[1])), math.sqrt(float(self._var.max()))
