"""`POST /v1/localize` without region_id: the region is chosen among the ready ones (the prior narrows them), and
two regions claiming different places give no fix, with the reason."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import pytest
from affine import Affine
from neighbours import TILE_CRS, tile_transform
from support import NAIP_2012, api_client, ingest, make_settings, naip_rgb, write_geotiff

from app.client import Client
from app.config import Settings
from app.geo.grid import from_wgs84, to_wgs84
from app.runtime.encoder import Encoders
from app.sim.flight import Camera, load_rgb, render_flight
from app.sim.route import Pose
from app.store import open_stores
from app.store.models import Region

ALTITUDE_M, HEADING_DEG = 420.0, 30.0
TWIN_SHIFT_M = 20_000.0  # the second copy of the twin map lies this far east of the first


def frame_at(col: float, row: float, source: Path = NAIP_2012) -> tuple[bytes, Pose]:
    """A JPEG frame (the default camera) over tile pixel (col, row), and its true pose."""
    image, transform = load_rgb(source)
    x, y = transform @ (col, row)
    pose = Pose(0.0, float(x), float(y), ALTITUDE_M, HEADING_DEG)
    frame = next(render_flight(image, transform, [pose], Camera(), seed=5))
    return frame.jpeg, pose


def localize(settings: Settings, jpeg: bytes, **fields: Any) -> dict[str, Any]:
    """A one-shot fix through the API (no region_id unless given), with altitude and heading."""
    with api_client(settings) as http:
        return Client(str(http.base_url), http=http).localize(fields.pop("region_id", None), jpeg,
                                                              altitude_m=ALTITUDE_M, heading_deg=HEADING_DEG,
                                                              hfov_deg=60.0, **fields)


def error_m(fix: dict[str, Any], pose: Pose) -> float:
    """Ground distance (m) of a fix from the truth, through lat/lon."""
    x, y = from_wgs84(TILE_CRS, [fix["lon"]], [fix["lat"]])
    return math.hypot(float(x[0]) - pose.x, float(y[0]) - pose.y)


def lat_lon(col: float, row: float) -> tuple[float, float]:
    """WGS84 (lat, lon) of a tile pixel."""
    transform, _, _ = tile_transform()
    x, y = transform @ (col, row)
    lon, lat = to_wgs84(TILE_CRS, [x], [y])
    return float(lat[0]), float(lon[0])


@pytest.mark.parametrize(("col", "which"), [(120, "west"), (800, "east")])
def test_the_region_that_holds_the_frame_is_chosen(neighbour_regions: tuple[Settings, Region, Region],
                                                   col: int, which: str) -> None:
    settings, west, east = neighbour_regions
    expected = west if which == "west" else east
    jpeg, pose = frame_at(col, 360)
    fix = localize(settings, jpeg)
    print(f"{which}: {fix['region_id']} {fix['status']} confidence {fix['confidence']:.2f}, "
          f"{error_m(fix, pose):.1f} m off, {fix['timing_ms']['total']:.0f} ms for both regions")
    assert fix["region_id"] == expected.id and fix["crs"] == expected.crs
    assert fix["status"] == "ok" and fix["reason"] is None
    assert error_m(fix, pose) < 25.0


def test_a_prior_restricts_the_candidate_regions(neighbour_regions: tuple[Settings, Region, Region]) -> None:
    settings, west, east = neighbour_regions
    jpeg, pose = frame_at(120, 360)  # only on the west map
    lat, lon = lat_lon(800, 360)  # a place only the east map reaches
    elsewhere = localize(settings, jpeg, prior=(lat, lon, 300.0))
    lat, lon = lat_lon(120, 360)
    here = localize(settings, jpeg, prior=(lat, lon, 500.0))
    assert elsewhere["region_id"] == east.id and elsewhere["status"] != "ok"  # west was not searched
    assert here["region_id"] == west.id and here["status"] == "ok" and error_m(here, pose) < 25.0


@pytest.fixture(scope="module")
def twins(tmp_path_factory: pytest.TempPathFactory, model_dir: Path,
          encoders: Encoders) -> tuple[Settings, Region, Region]:
    """Two regions with the same 1.6 x 1.6 km of NAIP imagery, the second georeferenced 20 km east of the first."""
    out = tmp_path_factory.mktemp("twins")
    settings = make_settings(out / "data", model_dir)
    transform, _, _ = tile_transform()
    pixels = naip_rgb((300, 200, 320, 320))
    placed = transform @ Affine.translation(300, 200)
    opened = open_stores(settings)
    try:
        made = []
        for name, shift in (("here", 0.0), ("there", TWIN_SHIFT_M)):
            tif = write_geotiff(out / f"{name}.tif", pixels, TILE_CRS, Affine.translation(shift, 0) @ placed)
            region, job = ingest(opened, settings, encoders, tif, name, altitude_m_min=380.0, altitude_m_max=480.0)
            assert job.state == "succeeded", job.error
            made.append(region)
    finally:
        opened.close()
    return settings, made[0], made[1]


def test_two_regions_claiming_different_places_give_no_fix(twins: tuple[Settings, Region, Region]) -> None:
    settings, here, there = twins
    jpeg, pose = frame_at(460, 360)  # the twins' centre
    searched = localize(settings, jpeg)
    named = localize(settings, jpeg, region_id=there.id)  # each copy alone claims the frame
    lat, lon = lat_lon(460, 360)
    narrowed = localize(settings, jpeg, prior=(lat, lon, 1000.0))
    print(f"twins: {searched['reason']}; alone: {named['status']} {named['confidence']:.2f}")
    assert named["status"] == "ok" and named["confidence"] >= 0.65
    assert searched["status"] == "no_match" and searched["x"] is None and searched["lat"] is None
    assert searched["confidence"] == 0.0
    reason = searched["reason"]
    assert here.id in reason and there.id in reason and re.search(r"\b(199|200)\d\d m apart", reason)
    assert narrowed["region_id"] == here.id and narrowed["status"] == "ok" and error_m(narrowed, pose) < 25.0


def test_more_candidates_than_allowed_is_422(neighbour_regions: tuple[Settings, Region, Region]) -> None:
    settings, _, _ = neighbour_regions
    jpeg, _ = frame_at(120, 360)
    with api_client(settings.model_copy(update={"max_search_regions": 1})) as http:
        r = http.post("/v1/localize", files={"image": ("f.jpg", jpeg, "image/jpeg")}, data={"altitude_m": "420"})
        lat, lon = lat_lon(120, 360)
        far = http.post("/v1/localize", files={"image": ("f.jpg", jpeg, "image/jpeg")},
                        data={"prior_lat": "10", "prior_lon": "10", "prior_radius_m": "1000"})
        narrow = http.post("/v1/localize", files={"image": ("f.jpg", jpeg, "image/jpeg")},
                           data={"prior_lat": str(lat), "prior_lon": str(lon), "prior_radius_m": "200",
                                 "altitude_m": "420", "heading_deg": "30"})
    assert r.status_code == 422 and r.json()["code"] == "invalid_input"
    assert "there are 2 ready regions, more than VNPS_MAX_SEARCH_REGIONS (1)" in r.json()["detail"]
    assert far.status_code == 422 and "no ready region lies within 1000 m of the prior" in far.json()["detail"]
    assert narrow.status_code == 200 and narrow.json()["status"] == "ok"  # the prior brings it down to one


def test_no_ready_region_is_409(settings: Settings) -> None:
    jpeg, _ = frame_at(120, 360)
    opened = open_stores(settings)
    opened.regions.create_region("pending", {})
    opened.close()
    with api_client(settings) as http:
        r = http.post("/v1/localize", files={"image": ("f.jpg", jpeg, "image/jpeg")}, data={"altitude_m": "420"})
    assert r.status_code == 409 and r.json() == {"detail": "no region is ready to search", "code": "not_ready"}


def test_an_empty_region_id_is_still_refused(neighbour_regions: tuple[Settings, Region, Region]) -> None:
    settings, _, _ = neighbour_regions
    with api_client(settings) as http:
        r = http.post("/v1/localize", files={"image": ("f.jpg", b"x", "image/jpeg")}, data={"region_id": "x" * 65})
    assert r.status_code == 422 and r.json()["detail"].startswith("region_id:")

