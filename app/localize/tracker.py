"""A constant-velocity Kalman filter on the working-CRS position, with innovation gating."""

from __future__ import annotations

import numpy as np

from app.localize.config import KalmanConfig

__all__ = ["ConstantVelocityFilter", "KalmanConfig"]


class ConstantVelocityFilter:
    """State [x, y, vx, vy] in metres and metres per second."""

    def __init__(self, config: KalmanConfig | None = None) -> None:
        self.config = config or KalmanConfig()
        self.state: np.ndarray | None = None
        self.cov = np.eye(4)
        self.t: float | None = None

    @property
    def initialised(self) -> bool:
        return self.state is not None

    def reset(self, x: float, y: float, t: float, sigma_m: float) -> None:
        """Start from a position with unknown velocity."""
        self.state = np.array([x, y, 0.0, 0.0])
        v = self.config.initial_velocity_sigma_mps
        self.cov = np.diag([sigma_m**2, sigma_m**2, v**2, v**2])
        self.t = t

    def set_velocity(self, v: np.ndarray, sigma_mps: float | None = None) -> None:
        """Seed the velocity (e.g. from two fixes before the lock); sigma defaults to the config's."""
        if sigma_mps is None:
            sigma_mps = self.config.seeded_velocity_sigma_mps
        if self.state is not None:
            self.state[2:] = v
            self.cov[2, 2] = self.cov[3, 3] = sigma_mps**2

    def predict(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance to time t; returns (position, 2x2 position covariance)."""
        if self.state is None or self.t is None:
            raise RuntimeError("filter not initialised")
        dt = max(0.0, t - self.t)
        f = np.eye(4)
        f[0, 2] = f[1, 3] = dt
        q = self.config.accel_sigma**2
        g = np.array([[dt**2 / 2, 0], [0, dt**2 / 2], [dt, 0], [0, dt]])
        self.state = f @ self.state
        self.cov = f @ self.cov @ f.T + g @ g.T * q
        self.t = t
        return self.state[:2].copy(), self.cov[:2, :2].copy()

    def gate(self, z: np.ndarray, sigma_m: float) -> float:
        """Mahalanobis distance of a measurement from the prediction."""
        if self.state is None:
            return 0.0
        s = self.cov[:2, :2] + np.eye(2) * sigma_m**2
        d = z - self.state[:2]
        return float(np.sqrt(d @ np.linalg.solve(s, d)))

    def update(self, z: np.ndarray, sigma_m: float) -> bool:
        """Fuse a position measurement; returns False (and ignores it) when it fails the gate."""
        if self.state is None:
            return False
        if self.gate(z, sigma_m) > self.config.gate_sigma:
            return False
        h = np.zeros((2, 4))
        h[0, 0] = h[1, 1] = 1.0
        s = h @ self.cov @ h.T + np.eye(2) * sigma_m**2
        k = self.cov @ h.T @ np.linalg.inv(s)
        self.state = self.state + k @ (z - h @ self.state)
        self.cov = (np.eye(4) - k @ h) @ self.cov
        return True

    def reanchor(self, z: np.ndarray, sigma_m: float) -> None:
        """Take a trusted position that the gate refused (the filter was overconfident): the position
        becomes the measurement, the velocity is kept with its uncertainty widened."""
        if self.state is None:
            return
        self.state[:2] = z
        self.cov[:2, :] = 0.0
        self.cov[:, :2] = 0.0
        self.cov[0, 0] = self.cov[1, 1] = sigma_m**2
        v = self.config.seeded_velocity_sigma_mps
        self.cov[2, 2] = max(self.cov[2, 2], v**2)
        self.cov[3, 3] = max(self.cov[3, 3], v**2)

    def update_velocity(self, v: np.ndarray, sigma_mps: float) -> bool:
        """Fuse a velocity measurement (e.g. visual odometry); gated like positions."""
        if self.state is None:
            return False
        h = np.zeros((2, 4))
        h[0, 2] = h[1, 3] = 1.0
        s = h @ self.cov @ h.T + np.eye(2) * sigma_mps**2
        d = v - h @ self.state
        if float(np.sqrt(d @ np.linalg.solve(s, d))) > self.config.gate_sigma:
            return False
        k = self.cov @ h.T @ np.linalg.inv(s)
        self.state = self.state + k @ d
        self.cov = (np.eye(4) - k @ h) @ self.cov
        return True

    @property
    def position_sigma(self) -> float:
        """1-sigma position uncertainty (metres, the larger axis)."""
        return float(np.sqrt(np.linalg.eigvalsh(self.cov[:2, :2]).max()))

    @property
    def speed(self) -> float:
        return 0.0 if self.state is None else float(np.hypot(self.state[2], self.state[3]))
