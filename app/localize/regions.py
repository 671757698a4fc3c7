"""Which ready regions may hold a frame whose region nobody named: the prior's circle against their footprints."""

from __future__ import annotations

import math
from dataclasses import dataclass

from app.errors import InvalidInput, NotReady
from app.store.models import Bounds, Region

EARTH_RADIUS_M = 6_371_008.8


@dataclass(frozen=True)
class Prior:
    """An optional search area (WGS84 centre, radius in metres)."""

    lat: float
    lon: float
    radius_m: float

    def check(self) -> None:
        """InvalidInput unless the centre is a place on Earth and the radius a positive, finite length."""
        if not (math.isfinite(self.radius_m) and self.radius_m > 0):
            raise InvalidInput("prior_radius_m must be a positive, finite number of metres")
        if not (math.isfinite(self.lat) and math.isfinite(self.lon) and -90 <= self.lat <= 90
                and -180 <= self.lon <= 180):
            raise InvalidInput("prior_lat and prior_lon must be finite degrees (-90..90, -180..180)")


def servable(region: Region) -> bool:
    """Whether a region has a published generation with a footprint (what a search may use)."""
    return region.generation > 0 and region.raster_path is not None and region.bounds is not None


def gap_m(bounds: Bounds, lat: float, lon: float) -> float:
    """Ground distance (m) from (lat, lon) to a WGS84 box; 0 inside. Boxes crossing the antimeridian
    (west > east) are handled; the distance is the local equirectangular one, good to a fraction of a
    percent over the few kilometres a prior spans."""
    south, north = bounds.south, bounds.north
    d_lat = max(south - lat, 0.0, lat - north)
    if bounds.west <= bounds.east:
        inside_lon = bounds.west <= lon <= bounds.east
    else:
        inside_lon = lon >= bounds.west or lon <= bounds.east
    d_lon = 0.0 if inside_lon else min(_lon_gap(lon, bounds.west), _lon_gap(lon, bounds.east))
    near_lat = min(max(lat, south), north)
    east_m = math.radians(d_lon) * EARTH_RADIUS_M * math.cos(math.radians(near_lat))
    return math.hypot(east_m, math.radians(d_lat) * EARTH_RADIUS_M)


def _lon_gap(a: float, b: float) -> float:
    d = abs(a - b) % 360.0
    return min(d, 360.0 - d)


def candidate_regions(regions: list[Region], prior: Prior | None, max_regions: int) -> list[Region]:
    """The servable regions whose footprint the prior's circle reaches (every one without a prior), nearest
    first; NotReady when none is servable, InvalidInput when the prior reaches none or more than `max_regions`
    would have to be searched (VNPS_MAX_SEARCH_REGIONS)."""
    ready = [(r, r.bounds) for r in regions if servable(r) and r.bounds is not None]
    if not ready:
        raise NotReady("no region is ready to search")
    if prior is not None:
        prior.check()
        gaps = [(gap_m(b, prior.lat, prior.lon), r.id, r) for r, b in ready]
        chosen = [r for gap, _, r in sorted(gaps, key=lambda g: (g[0], g[1])) if gap <= prior.radius_m]
        if not chosen:
            raise InvalidInput(f"no ready region lies within {prior.radius_m:g} m of the prior")
    else:
        chosen = sorted((r for r, _ in ready), key=lambda r: r.id)
    if len(chosen) > max_regions:
        where = "the prior's circle reaches" if prior is not None else "there are"
        raise InvalidInput(f"{where} {len(chosen)} ready regions, more than VNPS_MAX_SEARCH_REGIONS ({max_regions}) "
                           "searched at once: give region_id, or a prior (prior_lat, prior_lon, prior_radius_m) "
                           "that narrows the search")
    return chosen
