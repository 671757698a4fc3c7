"""Route assessment: the localizability map sampled along a planned route (before a flight).

The route (WGS84 vertices, an altitude per vertex) is projected into the region's working CRS and sampled
every `spacing_m`. Each sample takes the prediction of the cell whose centre is nearest; a sample is
`available` when it lies over an ingested cell, its altitude is within the region's expected range and
its p_unique is at least AVAILABLE_P. The predictions are the map's, made for its reference altitude:
the altitude only decides whether a sample is inside the range the map was laid out for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from rasterio._err import CPLE_BaseError
from rasterio.errors import RasterioError

from app.errors import InvalidInput
from app.geo.grid import from_wgs84, to_wgs84
from app.localize.localizability_grid import ScoreGrid, finite_or_none

AVAILABLE_P = 0.5  # a sample is available when a unique, correct lock is at least this likely
MAX_SAMPLES = 5000  # the spacing grows on long routes so that no route yields more samples


@dataclass(frozen=True)
class RouteSample:
    """One point along the route."""

    distance_m: float
    lon: float
    lat: float
    altitude_m: float
    inside: bool
    altitude_in_range: bool
    available: bool
    predicted_error_m: float | None
    p_unique: float | None


@dataclass(frozen=True)
class RouteAssessment:
    """Every sample and the summary of the route."""

    spacing_m: float
    length_m: float
    samples: list[RouteSample]

    def summary(self) -> dict[str, float | int | None]:
        """Share available, mean / 95th-percentile predicted error (over samples inside the map), longest
        stretch without availability (metres along the route), samples outside the map."""
        errors = np.array([s.predicted_error_m for s in self.samples if s.predicted_error_m is not None])
        available = [s.available for s in self.samples]
        return {
            "samples": len(self.samples),
            "length_m": round(self.length_m, 1),
            "share_available": round(sum(available) / len(available), 4) if available else 0.0,
            "mean_predicted_error_m": round(float(errors.mean()), 1) if errors.size else None,
            "p95_predicted_error_m": round(float(np.quantile(errors, 0.95)), 1) if errors.size else None,
            "longest_unavailable_m": round(self.longest_unavailable_m(), 1),
            "outside_share": round(sum(not s.inside for s in self.samples) / len(self.samples), 4)
            if self.samples else 0.0,
        }

    def longest_unavailable_m(self) -> float:
        """The longest run of consecutive unavailable samples, each standing for the route around it
        (half the way to its neighbours)."""
        d = np.array([s.distance_m for s in self.samples])
        if d.size == 0:
            return 0.0
        mids = np.concatenate([[d[0]], (d[1:] + d[:-1]) / 2, [d[-1]]])
        lengths = mids[1:] - mids[:-1]
        best = run = 0.0
        for sample, length in zip(self.samples, lengths, strict=True):
            run = run + float(length) if not sample.available else 0.0
            best = max(best, run)
        return best


def assess_route(
    scores: ScoreGrid, lonlat: np.ndarray, altitudes_m: np.ndarray, spacing_m: float,
    altitude_range_m: tuple[float, float],
) -> RouteAssessment:
    """Sample the route (N x 2 lon/lat vertices, N altitudes) every `spacing_m` (more where it is long)."""
    crs = scores.grid.crs
    try:
        xs, ys = from_wgs84(crs, lonlat[:, 0].tolist(), lonlat[:, 1].tolist())
    except (RasterioError, CPLE_BaseError) as exc:  # a vertex outside the working projection's domain (far from the region)
        raise InvalidInput("the route reaches too far from the region to be placed on its map") from exc
    pts = np.column_stack([np.asarray(xs, np.float64), np.asarray(ys, np.float64)])
    if not np.isfinite(pts).all():
        raise InvalidInput("the route reaches too far from the region to be placed on its map")
    seg = np.hypot(*(pts[1:] - pts[:-1]).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(cum[-1])
    if length <= 0:
        raise InvalidInput("the route has zero length: give at least two distinct positions")
    spacing = max(spacing_m, length / (MAX_SAMPLES - 1))
    count = int(math.floor(length / spacing)) + 1
    dist = np.linspace(0.0, spacing * (count - 1), count)
    if length - dist[-1] > 1e-6 * max(1.0, length):
        dist = np.append(dist, length)  # the route's end is always a sample
    x = np.interp(dist, cum, pts[:, 0])
    y = np.interp(dist, cum, pts[:, 1])
    alt = np.interp(dist, cum, altitudes_m)
    error, p = scores.at(x, y)
    lons, lats = to_wgs84(crs, x.tolist(), y.tolist())
    low, high = altitude_range_m
    samples = []
    for i in range(len(dist)):
        inside = bool(np.isfinite(error[i]) and np.isfinite(p[i]))
        in_range = bool(low <= alt[i] <= high)
        samples.append(RouteSample(
            distance_m=round(float(dist[i]), 1), lon=float(lons[i]), lat=float(lats[i]),
            altitude_m=round(float(alt[i]), 1), inside=inside, altitude_in_range=in_range,
            available=inside and in_range and float(p[i]) >= AVAILABLE_P,
            predicted_error_m=finite_or_none(round(float(error[i]), 1)) if inside else None,
            p_unique=finite_or_none(round(float(p[i]), 4)) if inside else None,
        ))
    return RouteAssessment(spacing, length, samples)
