"""Moving a track between two regions' working CRSs (they may be different UTM zones): near the track a
map projection is an offset and a 2 x 2 Jacobian, which carries positions, velocities, covariances and
grid headings across."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from rasterio.crs import CRS

from app.geo.grid import from_wgs84, to_wgs84

STEP_M = 50.0  # the finite-difference step of the Jacobian, metres


@dataclass(frozen=True)
class LocalMap:
    """Source working-CRS coordinates near `origin` -> target working-CRS coordinates, to first order."""

    origin: np.ndarray  # source (x, y)
    image: np.ndarray  # the same point in the target CRS
    jacobian: np.ndarray  # d target / d source, 2 x 2

    @classmethod
    def between(cls, source: CRS, target: CRS, x: float, y: float) -> LocalMap:
        """The map from `source` to `target` around source point (x, y) (through WGS84, as PROJ does)."""
        xs = [x, x + STEP_M, x]
        ys = [y, y, y + STEP_M]
        lon, lat = to_wgs84(source, xs, ys)
        tx, ty = from_wgs84(target, lon, lat)
        pts = np.stack([np.asarray(tx, np.float64), np.asarray(ty, np.float64)], axis=1)
        if not np.isfinite(pts).all():
            raise ValueError("the point lies outside the target CRS's domain")
        jac = np.stack([(pts[1] - pts[0]) / STEP_M, (pts[2] - pts[0]) / STEP_M], axis=1)
        return cls(np.array([x, y], np.float64), pts[0], jac)

    def point(self, xy: np.ndarray) -> np.ndarray:
        """A source position near the origin in the target CRS."""
        return self.image + self.jacobian @ (np.asarray(xy, np.float64) - self.origin)

    def vector(self, v: np.ndarray) -> np.ndarray:
        """A source displacement or velocity in the target CRS."""
        return self.jacobian @ np.asarray(v, np.float64)

    def covariance(self, cov: np.ndarray) -> np.ndarray:
        """A covariance of [x, y, vx, vy] (or of [x, y]) in the target CRS."""
        n = cov.shape[0] // 2
        big = np.kron(np.eye(n), self.jacobian)
        return big @ cov @ big.T

    @property
    def rotation_deg(self) -> float:
        """How far grid north turns, clockwise: a grid heading in the target is the source's plus this."""
        north = self.jacobian @ np.array([0.0, 1.0])
        return math.degrees(math.atan2(float(north[0]), float(north[1])))

    @property
    def scale(self) -> float:
        """Target metres per source metre (the ratio of the two projections' scale factors here)."""
        return math.sqrt(abs(float(np.linalg.det(self.jacobian))))
