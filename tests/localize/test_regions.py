"""Choosing regions without a region_id: candidates from footprints, one answer from several, CRS handover maps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rasterio.crs import CRS

from app.errors import InvalidInput, NotReady
from app.geo.grid import from_wgs84, to_wgs84
from app.localize.choice import best_fix, conflict, ground_distance_m
from app.localize.fix import Fix
from app.localize.handover import LocalMap
from app.localize.regions import Prior, candidate_regions, gap_m
from app.store.models import Bounds, Region

UTM14, UTM13 = CRS.from_epsg(26914), CRS.from_epsg(32613)


def region(rid: str, west: float, south: float, east: float, north: float, generation: int = 1) -> Region:
    """A region row with a WGS84 footprint (published unless generation is 0)."""
    return Region(id=rid, name=rid, state="ready" if generation else "pending", created_at="", updated_at="",
                  bounds=Bounds(west, south, east, north), generation=generation,
                  raster_path=f"/{rid}.tif" if generation else None)


REGIONS = [region("b", -99.20, 47.00, -99.15, 47.04), region("a", -99.17, 47.00, -99.12, 47.04),
           region("far", 10.0, 10.0, 10.1, 10.1), region("pending", -99.2, 47.0, -99.1, 47.1, generation=0)]


def test_gap_is_zero_inside_and_metres_outside() -> None:
    box = Bounds(-99.2, 47.0, -99.1, 47.1)
    assert gap_m(box, 47.05, -99.15) == 0.0
    assert gap_m(box, 47.1 + 0.01, -99.15) == pytest.approx(1112.0, rel=0.002)  # 0.01 deg of latitude
    east = gap_m(box, 47.05, -99.1 + 0.01)
    assert east == pytest.approx(0.01 * math.pi / 180 * 6_371_008.8 * math.cos(math.radians(47.05)), rel=1e-6)
    across = Bounds(179.9, -1.0, -179.9, 1.0)  # a box over the antimeridian
    assert gap_m(across, 0.0, 179.95) == 0.0 and gap_m(across, 0.0, -179.95) == 0.0
    assert gap_m(across, 0.0, -179.8) == pytest.approx(11_119.5, rel=0.001)


def test_candidates_are_the_servable_regions_the_prior_reaches_nearest_first() -> None:
    assert [r.id for r in candidate_regions(REGIONS, None, 4)] == ["a", "b", "far"]  # no prior: every servable one
    near_a = Prior(47.02, -99.125, 1000.0)  # inside a only; b's east edge is 1.9 km away
    assert [r.id for r in candidate_regions(REGIONS, near_a, 4)] == ["a"]
    assert [r.id for r in candidate_regions(REGIONS, Prior(47.02, -99.125, 3000.0), 4)] == ["a", "b"]
    assert [r.id for r in candidate_regions(REGIONS, Prior(47.02, -99.19, 3000.0), 4)] == ["b", "a"]


@pytest.mark.parametrize(("regions", "prior", "limit", "error", "words"), [
    ([REGIONS[3]], None, 4, NotReady, "no region is ready to search"),
    (REGIONS, Prior(0.0, 0.0, 5000.0), 4, InvalidInput, "no ready region lies within 5000 m of the prior"),
    (REGIONS, None, 2, InvalidInput, "there are 3 ready regions, more than VNPS_MAX_SEARCH_REGIONS (2)"),
    (REGIONS, Prior(47.02, -99.16, 100.0), 1, InvalidInput, "the prior's circle reaches 2 ready regions"),
    (REGIONS, Prior(47.02, -99.16, 0.0), 4, InvalidInput, "prior_radius_m must be a positive"),
    (REGIONS, Prior(math.nan, -99.16, 10.0), 4, InvalidInput, "prior_lat and prior_lon must be finite"),
    (REGIONS, Prior(47.0, 181.0, 10.0), 4, InvalidInput, "prior_lat and prior_lon must be finite"),
])
def test_searches_that_cannot_be_run_are_refused(regions: list[Region], prior: Prior | None, limit: int,
                                                 error: type[Exception], words: str) -> None:
    with pytest.raises(error, match=words.replace("(", r"\(").replace(")", r"\)")):
        candidate_regions(regions, prior, limit)


def fix(rid: str, status: str, confidence: float, lat: float | None = 47.02, lon: float | None = -99.15,
        uncertainty_m: float = 10.0) -> Fix:
    """A fix of region `rid` at (lat, lon)."""
    return Fix(status, rid, "EPSG:26914", lat=lat, lon=lon, x=0.0 if lat is not None else None,  # type: ignore[arg-type]
               y=0.0 if lat is not None else None, confidence=confidence, uncertainty_m=uncertainty_m)


def test_the_most_confident_claim_wins_when_the_regions_agree() -> None:
    near = fix("b", "ok", 0.8, lat=47.02 + 30 / 111_000)  # 30 m north: the same place (regions_agree_m 50)
    chosen = best_fix([fix("a", "ok", 0.9), near, fix("c", "no_match", 0.0, lat=None, lon=None)], 50.0)
    assert chosen.region_id == "a" and chosen.status == "ok" and chosen.reason is None
    assert ground_distance_m(fix("a", "ok", 1.0), near) == pytest.approx(30.0, rel=0.01)


def test_claims_of_different_places_give_no_fix() -> None:
    far = fix("b", "ok", 0.7, lat=47.02 + 0.01)  # 1.1 km north
    chosen = best_fix([fix("a", "ok", 0.9), far], 50.0)
    assert chosen.status == "no_match" and chosen.x is None and chosen.lat is None and chosen.confidence == 0.0
    assert chosen.reason is not None and "regions a and b both place the frame" in chosen.reason
    assert "1112 m apart" in chosen.reason
    wide = fix("b", "ok", 0.7, lat=47.02 + 0.01, uncertainty_m=1500.0)  # its own radius covers the other
    assert conflict([fix("a", "ok", 0.9), wide], 50.0) is None


def test_without_a_claim_the_most_confident_answer_is_given_as_it_is() -> None:
    elsewhere = fix("b", "ambiguous", 0.5, lat=47.1)
    chosen = best_fix([fix("a", "ambiguous", 0.3), elsewhere, fix("c", "no_match", 0.0, None, None)], 50.0)
    assert chosen is elsewhere and chosen.status == "ambiguous"
    claimed = fix("a", "ok", 0.7)
    assert best_fix([claimed, elsewhere], 50.0) is claimed  # an unclaimed rival does not veto a claim


def test_a_local_map_carries_points_velocities_and_headings_between_utm_zones() -> None:
    x, y = 487_500.0, 5_207_000.0
    mapping = LocalMap.between(UTM14, UTM13, x, y)
    lon, lat = to_wgs84(UTM14, [x + 800.0], [y - 600.0])
    want = np.array([v[0] for v in from_wgs84(UTM13, lon, lat)])
    assert np.hypot(*(mapping.point(np.array([x + 800.0, y - 600.0])) - want)) < 0.05  # 1 km away: centimetres
    # grid north of zone 13 lies east of zone 14's here (the point is 6 degrees east of 13's meridian)
    assert mapping.rotation_deg == pytest.approx(-4.4, abs=0.1)
    # k = k0 (1 + (dlon cos lat)^2 / 2): zone 13's 5.86 degrees out against zone 14's 0.14 -> a ratio of 1.00243
    assert mapping.scale == pytest.approx(1.00243, abs=0.0001)
    v = mapping.vector(np.array([30.0, 0.0]))
    assert float(np.hypot(*v)) == pytest.approx(30.0 * mapping.scale, rel=1e-6)
    assert math.degrees(math.atan2(v[0], v[1])) == pytest.approx(90.0 + mapping.rotation_deg, abs=1e-3)
    cov = mapping.covariance(np.diag([4.0, 4.0, 1.0, 1.0]))  # conformal: a round covariance stays round
    assert np.allclose(cov, np.diag([4.0, 4.0, 1.0, 1.0]) * mapping.scale**2, rtol=1e-4, atol=1e-4)
    same = LocalMap.between(UTM14, UTM14, x, y)
    assert same.rotation_deg == pytest.approx(0.0, abs=1e-9) and same.scale == pytest.approx(1.0, abs=1e-9)
