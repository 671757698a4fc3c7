"""Map tiles: Web Mercator math, pixels against the working raster, errors, caching and ETags."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest
import rasterio
from fastapi.testclient import TestClient
from rasterio.warp import transform as warp_transform
from support import LOCAL_URL, make_settings, run_jobs

from app.api.app import create_app
from app.config import Settings
from app.geo.raster import build_working_raster
from app.geo.tiles import TileRenderer, lonlat_to_pixel, tile_bounds_wgs84, tile_overlaps, zoom_range
from app.runtime.encoder import Encoders
from app.store import open_stores
from app.store.models import Bounds

Z = 15  # about 3 m per tile pixel at 47 N: finer than the 5 m map, one tile is ~800 m across


def decode(png: bytes) -> np.ndarray:
    """An RGBA array from PNG bytes."""
    bgra = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert bgra is not None and bgra.shape == (256, 256, 4)
    return cv2.cvtColor(bgra, cv2.COLOR_BGRA2RGBA)


def tile_at(lon: float, lat: float, z: int = Z) -> tuple[int, int, int, int]:
    """(x, y) of the tile holding lon/lat, and the pixel (col, row) inside it."""
    px, py = lonlat_to_pixel(lon, lat, z)
    return int(px // 256), int(py // 256), int(px % 256), int(py % 256)


def working_raster(settings: Settings, region_id: str) -> Path:
    (path,) = (settings.files.rasters / region_id).glob("g*.tif")
    return path


def test_tile_math_round_trips() -> None:
    lon, lat = -99.15, 47.02
    x, y, col, row = tile_at(lon, lat)
    b = tile_bounds_wgs84(Z, x, y)
    assert b.west <= lon < b.east and b.south < lat <= b.north
    assert (lon - b.west) / (b.east - b.west) * 256 == pytest.approx(col, abs=1)
    assert tile_bounds_wgs84(0, 0, 0).north == pytest.approx(85.0511, abs=1e-4)
    region = Bounds(-99.19, 47.0, -99.12, 47.04)
    assert tile_overlaps(region, Z, x, y)
    assert not tile_overlaps(region, Z, x + 20, y)
    low, high = zoom_range(5.0, region)  # a 5 m/px map: native zoom about 14.4
    assert (low, high) == (6, 17)


def test_tile_has_the_rasters_colour_at_a_known_point(client: httpx.Client, sample_region: dict,
                                                      viewer_settings: Settings) -> None:
    b = sample_region["bounds"]
    lon, lat = b["west"] + 0.37 * (b["east"] - b["west"]), b["south"] + 0.55 * (b["north"] - b["south"])
    x, y, col, row = tile_at(lon, lat)
    r = client.get(f"/v1/regions/{sample_region['id']}/tiles/{Z}/{x}/{y}.png")
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    tile = decode(r.content)
    assert (tile[..., 3] == 255).all()  # well inside the map: opaque everywhere
    with rasterio.open(working_raster(viewer_settings, sample_region["id"])) as ds:
        xs, ys = warp_transform("EPSG:4326", ds.crs, [lon], [lat])
        r0, c0 = ds.index(xs[0], ys[0])
        around = ds.read([1, 2, 3], window=((r0 - 1, r0 + 2), (c0 - 1, c0 + 2))).reshape(3, -1).astype(int)
    pixel = tile[row, col, :3].astype(int)
    assert np.all(pixel >= around.min(axis=1) - 12) and np.all(pixel <= around.max(axis=1) + 12), (pixel, around)
    # and the tile is not one flat colour: it is imagery
    assert tile[..., :3].std() > 5


def test_transparent_outside_the_data(client: httpx.Client, sample_region: dict) -> None:
    b = sample_region["bounds"]
    inside = (b["west"] + 0.0005, b["north"] - 0.0005)
    outside = (b["west"] - 0.0005, b["north"] + 0.0005)
    x, y, col, row = tile_at(*inside)
    xo, yo, col_o, row_o = tile_at(*outside)
    assert (xo, yo) == (x, y), "both points should fall in the corner tile"
    tile = decode(client.get(f"/v1/regions/{sample_region['id']}/tiles/{Z}/{x}/{y}.png").raise_for_status().content)
    assert tile[row, col, 3] == 255
    assert tile[row_o, col_o, 3] == 0
    assert 0.01 < (tile[..., 3] > 0).mean() < 0.99  # a corner: partly map, partly transparent


def test_outside_the_region_or_zoom_range_is_404(client: httpx.Client, sample_region: dict) -> None:
    rid = sample_region["id"]
    b = sample_region["bounds"]
    x, y, _, _ = tile_at(b["east"], b["north"])
    far = client.get(f"/v1/regions/{rid}/tiles/{Z}/{x + 5}/{y}.png")
    assert far.status_code == 404 and far.json()["code"] == "not_found"
    assert client.get(f"/v1/regions/{rid}/tiles/25/0/0.png").status_code == 404  # past max zoom
    assert client.get(f"/v1/regions/{rid}/tiles/2/0/0.png").status_code == 404  # below min zoom
    assert client.get(f"/v1/regions/{rid}/tiles/{Z}/{2**Z}/0.png").status_code == 404  # not a tile
    assert client.get(f"/v1/regions/nope/tiles/{Z}/{x}/{y}.png").json()["code"] == "not_found"


def test_zoomed_out_tile_uses_the_whole_footprint(client: httpx.Client, sample_region: dict) -> None:
    b = sample_region["bounds"]
    tj = client.get(f"/v1/regions/{sample_region['id']}/tilejson.json").raise_for_status().json()
    assert tj["tiles"][0].endswith("/{z}/{x}/{y}.png?g=1") and tj["minzoom"] < 12 < tj["maxzoom"]
    z = 11
    x0, y0, _, _ = tile_at(b["west"], b["north"], z)
    x1, y1, _, _ = tile_at(b["east"], b["south"], z)
    opaque = 0
    for x in range(x0, x1 + 1):
        for y in range(y0, y1 + 1):
            png = client.get(f"/v1/regions/{sample_region['id']}/tiles/{z}/{x}/{y}.png").raise_for_status().content
            opaque += int((decode(png)[..., 3] > 128).sum())
    # the 4.7 x 3.6 km map covers ~90 x 70 px at z11 (~52 m/px at 47 N), read from the COG overview
    (px0, py0), (px1, py1) = lonlat_to_pixel(b["west"], b["north"], z), lonlat_to_pixel(b["east"], b["south"], z)
    assert opaque == pytest.approx((px1 - px0) * (py1 - py0), rel=0.05)


def test_caching_headers_and_304(client: httpx.Client, sample_region: dict) -> None:
    b = sample_region["bounds"]
    x, y, _, _ = tile_at((b["west"] + b["east"]) / 2, (b["south"] + b["north"]) / 2)
    url = f"/v1/regions/{sample_region['id']}/tiles/{Z}/{x}/{y}.png"
    first = client.get(url)
    etag = first.headers["etag"]
    assert "public" in first.headers["cache-control"] and "max-age=" in first.headers["cache-control"]
    again = client.get(url, headers={"If-None-Match": etag})
    assert again.status_code == 304 and again.content == b"" and again.headers["etag"] == etag
    assert client.get(url, headers={"If-None-Match": '"other"'}).status_code == 200
    assert client.get(url).content == first.content  # served from the LRU cache, same bytes


def test_not_ready_is_409_and_a_new_generation_changes_the_etag(
    tmp_path: Path, model_dir: Path, encoders: Encoders, small_geotiff: Path
) -> None:
    settings = make_settings(tmp_path / "data", model_dir)  # no worker: jobs run when the test says
    with TestClient(create_app(settings), base_url=LOCAL_URL) as api:
        with small_geotiff.open("rb") as fh:
            created = api.post("/v1/regions", files={"file": ("small.tif", fh, "image/tiff")},
                               data={"name": "small"}).raise_for_status().json()
        rid = created["region"]["id"]
        pending = api.get(f"/v1/regions/{rid}/tiles/17/0/0.png")
        assert pending.status_code == 409 and pending.json()["code"] == "not_ready"
        stores = open_stores(settings)
        try:
            assert run_jobs(stores, settings, encoders, created["job"]["id"]).state == "succeeded"
            b = api.get(f"/v1/regions/{rid}").json()["bounds"]
            x, y, _, _ = tile_at((b["west"] + b["east"]) / 2, (b["south"] + b["north"]) / 2, 17)
            url = f"/v1/regions/{rid}/tiles/17/{x}/{y}.png"
            first = api.get(url)
            assert first.status_code == 200
            with small_geotiff.open("rb") as fh:  # replace the map: a new generation
                again = api.post(f"/v1/regions/{rid}/ingest", files={"file": ("small.tif", fh, "image/tiff")})
            assert api.get(url, headers={"If-None-Match": first.headers["etag"]}).status_code == 304  # not yet
            assert run_jobs(stores, settings, encoders, again.raise_for_status().json()["job"]["id"]).state == "succeeded"
        finally:
            stores.close()
        second = api.get(url, headers={"If-None-Match": first.headers["etag"]})
        assert second.status_code == 200 and second.headers["etag"] != first.headers["etag"]
        assert math.isfinite(decode(second.content)[..., 3].mean())


def test_renderer_caches_by_key_within_a_byte_budget(tmp_path: Path, small_geotiff: Path) -> None:
    cog = build_working_raster(small_geotiff, tmp_path / "w.tif", 1.0, 10**8)
    b = cog.bounds_wgs84
    x, y, _, _ = tile_at((b.west + b.east) / 2, (b.south + b.north) / 2, 18)
    one = len(TileRenderer().png("probe", cog.path, 18, x, y))
    renderer = TileRenderer(max_bytes=int(one * 2.5))
    first = renderer.png(("r", 1, 18, x, y), cog.path, 18, x, y)
    assert renderer.png(("r", 1, 18, x, y), cog.path, 18, x, y) is first and renderer.hits == 1
    for generation in (2, 3, 4):  # a new generation is a new key: rendered again
        renderer.png(("r", generation, 18, x, y), cog.path, 18, x, y)
    assert len(renderer) == 2 and renderer.bytes <= renderer.max_bytes
    renderer.png(("r", 1, 18, x, y), cog.path, 18, x, y)  # evicted: rendered again
    assert renderer.misses == 5
