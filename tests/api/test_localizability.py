"""The localizability API: the GeoJSON of a region's cells and its bbox, the tile layer, route assessment."""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from support import api_client, ingest_in

from app.api import localizability as api_module
from app.config import Settings
from app.geo.tiles import lonlat_to_pixel, zoom_range
from app.localize.localizability_grid import COLOUR_STOPS, OVERLAY_ALPHA, colourize
from app.localize.route_assessment import AVAILABLE_P
from app.runtime.encoder import Encoders
from app.store import open_stores
from app.store.models import Region


@pytest.fixture(scope="module")
def crop_region(tmp_path_factory: pytest.TempPathFactory, model_dir: Path, encoders: Encoders,
                crop_tif: Path) -> tuple[Settings, Region]:
    """The NAIP crop ingested once for these tests (altitudes 380-480 m: reference 430 m)."""
    return ingest_in(tmp_path_factory.mktemp("loc-data"), model_dir, encoders, crop_tif, "crop",
                     altitude_m_min=380, altitude_m_max=480)


@pytest.fixture
def api(crop_region: tuple[Settings, Region]) -> Iterator[TestClient]:
    with api_client(crop_region[0]) as client:
        yield client


def collection(api: TestClient, region: Region, bbox: str | None = None) -> dict[str, Any]:
    r = api.get(f"/v1/regions/{region.id}/localizability", params={"bbox": bbox} if bbox else None)
    assert r.status_code == 200, r.text
    return r.json()


def test_the_geojson_has_one_point_per_cell_with_its_prediction(api: TestClient,
                                                                crop_region: tuple[Settings, Region]) -> None:
    region = crop_region[1]
    doc = collection(api, region)
    props = doc["properties"]
    assert doc["type"] == "FeatureCollection" and len(doc["features"]) == region.cells
    assert props["reference_altitude_m"] == 430.0 and props["hfov_deg"] == 60.0
    assert props["colour_by"] == "predicted_error_m"
    assert [s["predicted_error_m"] for s in props["colour_scale"]] == [e for e, _ in COLOUR_STOPS]
    b = region.bounds
    assert b is not None
    seen = set()
    for f in doc["features"]:
        lon, lat = f["geometry"]["coordinates"]
        assert f["geometry"]["type"] == "Point" and b.west < lon < b.east and b.south < lat < b.north
        p = f["properties"]
        assert 0.0 <= p["p_unique"] <= 1.0 and p["predicted_error_m"] > 0
        seen.add((p["row"], p["col"]))
    assert len(seen) == region.cells
    errors = np.array([f["properties"]["predicted_error_m"] for f in doc["features"]])
    assert errors.std() > 0  # the map says something: not one value everywhere


def test_a_bbox_keeps_the_cells_centred_inside_and_bad_ones_are_refused(
        api: TestClient, crop_region: tuple[Settings, Region], monkeypatch: pytest.MonkeyPatch) -> None:
    region = crop_region[1]
    everything = collection(api, region)["features"]
    lons = sorted(f["geometry"]["coordinates"][0] for f in everything)
    lats = sorted(f["geometry"]["coordinates"][1] for f in everything)
    w, e = lons[len(lons) // 4], lons[3 * len(lons) // 4]
    s, n = lats[len(lats) // 4], lats[3 * len(lats) // 4]
    inside = [f for f in everything
              if w <= f["geometry"]["coordinates"][0] <= e and s <= f["geometry"]["coordinates"][1] <= n]
    part = collection(api, region, f"{w},{s},{e},{n}")["features"]
    assert 0 < len(part) < len(everything)
    assert sorted((f["properties"]["row"], f["properties"]["col"]) for f in part) == sorted(
        (f["properties"]["row"], f["properties"]["col"]) for f in inside)
    assert collection(api, region, "10,10,11,11")["features"] == []  # far away: nothing, not an error
    for bad in ("1,2,3", "a,b,c,d", "nan,0,1,1", "0,0,inf,1", "5,0,1,1", "0,5,1,1", "0,0,0,0", "-200,0,1,1",
                "0,-91,1,1", "1,2,3,4,5", ""):
        r = api.get(f"/v1/regions/{region.id}/localizability", params={"bbox": bad})
        assert r.status_code == 422, (bad, r.text)
        assert r.json()["code"] == "invalid_input" and "bbox" in r.json()["detail"]
    monkeypatch.setattr(api_module, "MAX_FEATURES", 10)
    r = api.get(f"/v1/regions/{region.id}/localizability")
    assert r.status_code == 413 and "smaller bbox" in r.json()["detail"]


def test_unknown_and_unready_regions(api: TestClient, crop_region: tuple[Settings, Region]) -> None:
    stores = open_stores(crop_region[0])
    pending = stores.regions.create_region("pending", {}).id
    stores.close()
    try:
        for path in ("localizability", "localizability/12/1000/1000.png"):
            assert api.get(f"/v1/regions/nope/{path}").status_code == 404
            r = api.get(f"/v1/regions/{pending}/{path}")
            assert r.status_code == 409 and r.json()["code"] == "not_ready", r.text
        body = {"route": {"type": "LineString", "coordinates": [[0, 0], [0.01, 0]]}}
        assert api.post("/v1/regions/nope/assess", json=body).status_code == 404
        assert api.post(f"/v1/regions/{pending}/assess", json=body).status_code == 409
    finally:
        stores = open_stores(crop_region[0])
        stores.regions.delete_region(pending)
        stores.close()


def test_the_tile_paints_each_cell_on_the_colour_scale(api: TestClient, crop_region: tuple[Settings, Region]) -> None:
    region = crop_region[1]
    assert region.bounds is not None and region.gsd_m is not None
    features = collection(api, region)["features"]
    f = features[len(features) // 2]
    lon, lat = f["geometry"]["coordinates"]
    z = zoom_range(region.gsd_m, region.bounds)[1] - 2  # ~1.2 m tile pixels: a cell spans ~350 of them
    px, py = lonlat_to_pixel(lon, lat, z)
    x, y = int(px // 256), int(py // 256)
    url = f"/v1/regions/{region.id}/localizability/{z}/{x}/{y}.png"
    r = api.get(url)
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    rgba = cv2.cvtColor(cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_UNCHANGED), cv2.COLOR_BGRA2RGBA)
    assert rgba.shape == (256, 256, 4)
    expected = colourize(np.array([[f["properties"]["predicted_error_m"]]]))[0, 0]
    pixel = rgba[int(py % 256), int(px % 256)]
    assert pixel[3] == OVERLAY_ALPHA and np.abs(pixel[:3].astype(int) - expected[:3].astype(int)).max() <= 2
    cached = api.get(url, headers={"If-None-Match": r.headers["etag"]})
    assert cached.status_code == 304 and re.fullmatch(r'"[0-9a-f]+-g\d+-loc-[0-9a-f]{10}"', r.headers["etag"])
    assert api.get(f"/v1/regions/{region.id}/localizability/{z}/0/0.png").status_code == 404  # outside
    assert api.get(f"/v1/regions/{region.id}/localizability/{z + 5}/{x}/{y}.png").status_code == 404  # zoom


def test_colourize_follows_the_stops_and_leaves_gaps_transparent() -> None:
    values = np.array([[1.0, 10.0, 100.0, 1000.0, 1e6, math.nan]])
    rgba = colourize(values)[0]
    stops = dict(COLOUR_STOPS)
    assert tuple(rgba[0, :3]) == stops[10.0] and tuple(rgba[1, :3]) == stops[10.0]
    assert tuple(rgba[2, :3]) == stops[100.0] and tuple(rgba[3, :3]) == stops[1000.0] == tuple(rgba[4, :3])
    assert list(rgba[:, 3]) == [OVERLAY_ALPHA] * 5 + [0]


def row_route(features: list[dict[str, Any]], row: int) -> list[dict[str, Any]]:
    """The features of one grid row, west to east."""
    return sorted((f for f in features if f["properties"]["row"] == row), key=lambda f: f["properties"]["col"])


def test_assessing_a_route_along_a_row_of_cells_gives_their_predictions(
        api: TestClient, crop_region: tuple[Settings, Region]) -> None:
    region = crop_region[1]
    features = collection(api, region)["features"]
    row = row_route(features, max(f["properties"]["row"] for f in features) // 2)
    ends = [row[1]["geometry"]["coordinates"], row[-2]["geometry"]["coordinates"]]
    r = api.post(f"/v1/regions/{region.id}/assess", json={"route": {"type": "LineString", "coordinates": ends},
                                                         "altitude_m": 430})
    assert r.status_code == 200, r.text
    doc = r.json()
    samples, summary = doc["samples"], doc["summary"]
    assert doc["spacing_m"] == pytest.approx(region.stride_m)
    assert len(samples) == len(row) - 2 and summary["samples"] == len(samples)
    assert summary["length_m"] == pytest.approx((len(row) - 3) * float(region.stride_m or 0), rel=1e-3)
    for sample, cell in zip(samples, row[1:-1], strict=True):
        assert sample["inside"] and sample["altitude_in_range"]
        assert sample["predicted_error_m"] == pytest.approx(cell["properties"]["predicted_error_m"], abs=0.11)
        assert sample["p_unique"] == pytest.approx(cell["properties"]["p_unique"], abs=1e-4)
        assert sample["available"] == (cell["properties"]["p_unique"] >= AVAILABLE_P)
    errors = np.array([s["predicted_error_m"] for s in samples])
    assert summary["mean_predicted_error_m"] == pytest.approx(errors.mean(), abs=0.06)
    assert summary["p95_predicted_error_m"] == pytest.approx(np.quantile(errors, 0.95), abs=0.06)
    available = [s["available"] for s in samples]
    assert summary["share_available"] == pytest.approx(sum(available) / len(available), abs=1e-4)
    longest = run = 0.0
    stride = float(region.stride_m or 0)
    for i, ok in enumerate(available):  # each sample stands for a stride (half at the two ends)
        run = 0.0 if ok else run + stride * (0.5 if i in (0, len(available) - 1) else 1.0)
        longest = max(longest, run)
    assert summary["longest_unavailable_m"] == pytest.approx(longest, abs=0.2)
    assert doc["reference"]["altitude_range_m"] == [380.0, 480.0]


def test_altitudes_per_vertex_and_a_route_leaving_the_map(api: TestClient,
                                                          crop_region: tuple[Settings, Region]) -> None:
    region = crop_region[1]
    features = collection(api, region)["features"]
    row = row_route(features, 2)
    (lon0, lat0), (lon1, lat1) = row[0]["geometry"]["coordinates"], row[-1]["geometry"]["coordinates"]
    beyond = [lon1 + 3 * (lon1 - lon0), lat1]  # three times as far again: past the map's east edge
    r = api.post(f"/v1/regions/{region.id}/assess", json={
        "route": {"type": "LineString", "coordinates": [[lon0, lat0], [lon1, lat1], beyond]},
        "altitudes_m": [430, 430, 900]})
    assert r.status_code == 200, r.text
    samples = r.json()["samples"]
    outside = [s for s in samples if not s["inside"]]
    assert outside and all(not s["available"] and s["predicted_error_m"] is None for s in outside)
    assert r.json()["summary"]["outside_share"] == pytest.approx(len(outside) / len(samples), abs=1e-4)
    high = [s for s in samples if s["altitude_m"] > 480]
    assert high and all(not s["altitude_in_range"] and not s["available"] for s in high)
    tail = samples[-1]["distance_m"] - outside[0]["distance_m"]  # the stretch past the edge, all unavailable
    assert tail > 0 and r.json()["summary"]["longest_unavailable_m"] >= tail


BAD_ROUTES: list[tuple[Any, str]] = [
    ({"route": {"type": "Point", "coordinates": [0, 0]}}, "LineString"),
    ({"route": {"type": "LineString", "coordinates": [[0, 0]]}}, "at least 2"),
    ({"route": {"type": "LineString", "coordinates": [[0, 0]] * 1001}}, "at most 1000"),
    ({"route": {"type": "LineString", "coordinates": [[0, 0], [200, 0]]}}, "lon"),
    ({"route": {"type": "LineString", "coordinates": [[0, 0], [0, 1, 2, 3]]}}, "at most 3"),
    ({"route": {"type": "LineString", "coordinates": [[0, 0], [True, 1]]}}, "number"),
    ({"route": {"type": "LineString", "coordinates": [[0, 0], ["1", 1]]}}, "number"),
    ({"route": {"type": "LineString", "coordinates": [[0, 0], [0, 1]]}, "altitude_m": 0}, "greater than or equal"),
    ({"route": {"type": "LineString", "coordinates": [[0, 0], [0, 1]]}, "altitude_m": 400,
      "altitudes_m": [400, 400]}, "not both"),
    ({"route": {"type": "LineString", "coordinates": [[0, 0], [0, 1]]}, "altitudes_m": [400]}, "one altitude"),
    ({"route": {"type": "LineString", "coordinates": [[0, 0], [0, 1]]}, "speed": 3}, "speed"),
    ({"route": {"type": "LineString", "coordinates": [[0, 0], [0, 1]]}}, "does not cross"),
]


@pytest.mark.parametrize(("body", "words"), BAD_ROUTES)
def test_bad_routes_are_refused(api: TestClient, crop_region: tuple[Settings, Region], body: Any, words: str) -> None:
    r = api.post(f"/v1/regions/{crop_region[1].id}/assess", json=body)
    assert r.status_code == 422, r.text
    assert words in r.text


def test_non_finite_numbers_in_a_route_are_refused(api: TestClient, crop_region: tuple[Settings, Region]) -> None:
    for raw in ('{"route": {"type": "LineString", "coordinates": [[0, 0], [NaN, 1]]}}',
                '{"route": {"type": "LineString", "coordinates": [[0, 0], [0, 1]]}, "altitude_m": Infinity}'):
        r = api.post(f"/v1/regions/{crop_region[1].id}/assess", content=raw,
                     headers={"content-type": "application/json"})
        assert r.status_code in (400, 422), r.text
