"""What a fix says beyond its position: true-north headings and velocity, covariance, capture time, MSL
altitude and vehicle yaw.

The engine works in the working CRS, whose grid north differs from true north by the grid convergence
(about 2.2 degrees at the edge of a UTM zone at 47 N). Headings cross that boundary twice: the station's
heading (from true north) is turned to grid north before the frame is normalised (`grid_telemetry`), and
the matched heading and the filter's velocity are turned back to true north for the fix (`complete`).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from app.geo.camera import footprint_m
from app.localize.fix import Fix
from app.localize.frame import Telemetry
from app.store.models import Region

MAX_MAP_ACCURACY_M = 10_000.0  # a stated map error beyond this is a mistake (the map could not be used)
SIGMA_95 = math.sqrt(-2.0 * math.log(0.05))  # 2.4477: the 95 % radius of a circular 2-D Gaussian, in sigmas


def grid_telemetry(telemetry: Telemetry, convergence_deg: float) -> Telemetry:
    """The station's telemetry with its heading turned from true north to the working CRS's grid north."""
    if telemetry.heading_deg is None:
        return telemetry
    return replace(telemetry, heading_deg=(telemetry.heading_deg - convergence_deg) % 360.0)


def rotation(convergence_deg: float) -> np.ndarray:
    """The 2 x 2 matrix that turns a grid (east, north) vector into true (east, north)."""
    g = math.radians(convergence_deg)
    return np.array([[math.cos(g), math.sin(g)], [-math.sin(g), math.cos(g)]])


def covariance_m2(cov_grid: np.ndarray | None, convergence_deg: float, uncertainty_m: float | None
                  ) -> dict[str, float] | None:
    """1-sigma east/north covariance whose major axis x SIGMA_95 is `uncertainty_m` (circular without `cov_grid`)."""
    if uncertainty_m is None or not math.isfinite(uncertainty_m) or uncertainty_m <= 0:
        return None
    sigma2 = (uncertainty_m / SIGMA_95) ** 2
    cov = np.eye(2) * sigma2
    if cov_grid is not None and np.all(np.isfinite(cov_grid)):
        r = rotation(convergence_deg)
        turned = r @ cov_grid @ r.T
        major = float(np.linalg.eigvalsh(turned).max())
        if major > 0:
            cov = turned * (sigma2 / major)
    return {"ee": round(float(cov[0, 0]), 4), "en": round(float(cov[0, 1]), 4), "nn": round(float(cov[1, 1]), 4)}


def altitude_from_scale(scale: float, gsd_m: float, width_px: int, hfov_deg: float) -> float:
    """Height above ground at which a frame `width_px` wide, matched at `scale` working px per frame px, was taken."""
    return scale * gsd_m * width_px / footprint_m(1.0, hfov_deg)


def map_accuracy_m(region: Region) -> float:
    """The region's map georeferencing error (95 % radius, metres; 0 when not stated)."""
    value = region.params.get("map_accuracy_m")
    return float(value) if isinstance(value, int | float) and math.isfinite(value) and value > 0 else 0.0


def complete(fix: Fix, telemetry: Telemetry, *, convergence_deg: float, yaw_offset_deg: float = 0.0,
             ground_elevation_m: float | None = None, altitude_m: float | None = None,
             velocity: tuple[np.ndarray, float] | None = None, cov_grid: np.ndarray | None = None,
             map_accuracy: float = 0.0) -> Fix:
    """Fill the fix's capture time, altitudes, vehicle yaw, true-north velocity and covariance (in place).

    `velocity` is the filter's grid (east, north) velocity with its 1-sigma; `cov_grid` its 2 x 2 position
    covariance; `altitude_m` the height above ground to report when the fix has none; `map_accuracy` the map's
    own error (95 % radius, m), an isotropic term added to the covariance and so to `uncertainty_m`.
    """
    fix.time_usec = telemetry.time_usec
    located = fix.lat is not None and fix.lon is not None
    if located and fix.altitude_m is None and altitude_m is not None and math.isfinite(altitude_m):
        fix.altitude_m = float(altitude_m)
    if telemetry.altitude_msl_m is not None:
        fix.altitude_msl_m = float(telemetry.altitude_msl_m)
    elif located and ground_elevation_m is not None and fix.altitude_m is not None:
        fix.altitude_msl_m = round(float(ground_elevation_m) + fix.altitude_m, 2)
    if fix.heading_deg is not None:
        fix.yaw_deg = round((fix.heading_deg - yaw_offset_deg) % 360.0, 3)
    if velocity is not None and located:
        east, north = rotation(convergence_deg) @ np.asarray(velocity[0], float)
        fix.velocity_mps = {"east": round(float(east), 3), "north": round(float(north), 3)}
        fix.speed_accuracy_mps = round(float(velocity[1]), 3)
    if located:
        fix.covariance_m2 = covariance_m2(cov_grid, convergence_deg, fix.uncertainty_m)
        if map_accuracy > 0 and fix.covariance_m2 is not None and fix.uncertainty_m is not None:
            extra = (map_accuracy / SIGMA_95) ** 2  # isotropic: every axis grows by it, the major one too
            cov = fix.covariance_m2
            fix.covariance_m2 = {**cov, "ee": round(cov["ee"] + extra, 4), "nn": round(cov["nn"] + extra, 4)}
            fix.uncertainty_m = float(math.hypot(fix.uncertainty_m, map_accuracy))
    return fix
