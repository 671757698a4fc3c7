"""`POST /v1/localize` over HTTP: a fix for a real frame, and each refusal with its status and reason."""

from __future__ import annotations

import cv2
import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from support import NAIP_2020, api_client

from app.client import Client
from app.config import Settings
from app.geo.camera import footprint_m
from app.sim.flight import load_rgb
from app.sim.render import render_view
from app.store.models import Region


def frame_jpeg(x: float, y: float, heading_deg: float, altitude_m: float, size: int = 256) -> bytes:
    """A nadir frame of the 2020 NAIP image centred on working-CRS (x, y), as JPEG."""
    image, transform = load_rgb(NAIP_2020)
    px, py = ~transform @ (x, y)
    ratio = footprint_m(altitude_m, 60.0) / size / abs(transform.a)
    view = render_view(image, (px, py), heading_deg, ratio, size)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(view, cv2.COLOR_RGB2BGR))
    assert ok
    return buf.tobytes()


def png_bytes(side: int) -> bytes:
    """A noise PNG `side` pixels square (hard to compress)."""
    img = np.random.default_rng(0).integers(0, 256, (side, side, 3), dtype=np.uint8)
    return cv2.imencode(".png", img)[1].tobytes()


def post(client: TestClient, image: bytes, **fields: object) -> httpx.Response:
    """POST an image to /v1/localize."""
    return client.post("/v1/localize", files={"image": ("frame.jpg", image, "image/jpeg")}, data=fields)


def test_fix_for_a_frame_of_a_ready_region(naip_region: tuple[Settings, Region]) -> None:
    settings, region = naip_region
    jpeg = frame_jpeg(488000.0, 5207500.0, 30.0, 420.0)
    with api_client(settings) as client:  # app.client over the in-process app
        fix = Client(str(client.base_url), http=client).localize(region.id, jpeg, altitude_m=420, heading_deg=30,
                                                                 hfov_deg=60)
    assert fix["region_id"] == region.id and fix["crs"] == "EPSG:26914"
    assert fix["status"] in ("ok", "ambiguous", "no_match") and 0.0 <= fix["confidence"] <= 1.0
    assert fix["timing_ms"]["total"] > 0
    if fix["x"] is not None:  # inside the map, and lat/lon agree with x/y
        assert 485900 <= fix["x"] <= 490570 and 5205630 <= fix["y"] <= 5209245
        assert fix["altitude_m"] == 420 and 47.0 < fix["lat"] < 47.04 and -99.19 < fix["lon"] < -99.12
    assert all(-1.0 <= c["score"] <= 1.0 for c in fix["candidates"])


def test_unknown_region_is_404(settings: Settings) -> None:
    with api_client(settings) as client:
        r = post(client, png_bytes(64), region_id="nope")
    assert r.status_code == 404 and r.json() == {"detail": "region 'nope' does not exist", "code": "not_found"}


def test_region_not_ready_is_409(settings: Settings, pending_region: str) -> None:
    with api_client(settings) as client:
        r = post(client, png_bytes(64), region_id=pending_region)
    assert r.status_code == 409 and r.json()["code"] == "not_ready" and "pending" in r.json()["detail"]


@pytest.mark.parametrize(
    ("image", "words"),
    [(b"\xff\xd8 not really a jpeg", "does not decode"), (b"", "the image is empty"), (png_bytes(8), "at least 16 px")],
)
def test_undecodable_image_is_422(image: bytes, words: str, settings: Settings, pending_region: str) -> None:
    with api_client(settings) as client:
        r = post(client, image, region_id=pending_region)
    assert r.status_code == 422 and r.json()["code"] == "bad_image" and words in r.json()["detail"]


def test_image_over_the_limit_is_413(settings: Settings, pending_region: str) -> None:
    settings = settings.model_copy(update={"max_image_mb": 0.0625})  # 64 KiB
    big = png_bytes(256)
    assert len(big) > 0.0625 * 2**20
    with api_client(settings) as client:
        r = post(client, big, region_id=pending_region)
    assert r.status_code == 413 and "limit of 0.0625 MiB" in r.json()["detail"]


@pytest.mark.parametrize(
    ("fields", "words"),
    [
        ({"altitude_m": 0.1}, "altitude_m must be between 0.5 and 20000 m"),
        ({"altitude_m": 30000}, "altitude_m must be between"),
        ({"hfov_deg": 175}, "hfov_deg must be between 1 and 170"),
        ({"prior_lat": 47.0, "prior_lon": -99.1}, "a prior needs all of prior_lat, prior_lon and prior_radius_m"),
        ({"prior_radius_m": 100}, "a prior needs all of"),
        ({"prior_lat": 95, "prior_lon": 0, "prior_radius_m": 10}, "prior_lat: Input should be less than or equal to 90"),
        ({"altitude_m": "low"}, "altitude_m: Input should be a valid number"),
    ],
)
def test_bad_field_is_422(fields: dict[str, object], words: str, settings: Settings, pending_region: str) -> None:
    with api_client(settings) as client:
        r = post(client, png_bytes(64), region_id=pending_region, **fields)
    assert r.status_code == 422 and r.json()["code"] == "invalid_input", r.text
    assert words in r.json()["detail"]


def test_missing_image_is_422(settings: Settings) -> None:
    with api_client(settings) as client:
        r = client.post("/v1/localize", data={"region_id": "x"})
    assert r.status_code == 422 and r.json() == {"detail": "image: Field required", "code": "invalid_input"}
