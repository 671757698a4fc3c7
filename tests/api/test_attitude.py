"""The camera's roll and pitch on the public surfaces: accepted by the one-shot form and the stream header and
handed to the engine's Telemetry, refused when non-finite, beyond 45 degrees or too tilted for the field of
view (422 one-shot; an `invalid_input` error on the stream, which goes on), and the Fix's `image_center`,
`attitude` and `attitude_source` keys."""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
import websockets
from fastapi.testclient import TestClient
from support import ServerThread, api_client
from viewer.flight import flight_frames

from app.client import Client, frame_header
from app.config import Settings
from app.localize.engine import Engine
from app.localize.frame import Telemetry
from app.localize.session import StreamSession
from app.store.models import Region

from .test_localize import frame_jpeg, png_bytes

NEW_FIX_KEYS = {"image_center", "attitude", "attitude_source"}
# (roll_deg, pitch_deg, hfov_deg) the service refuses, and a word of the reason
REFUSED: list[tuple[float, float, float | None, str]] = [
    (math.nan, 0.0, 60.0, "roll_deg"),
    (0.0, math.inf, 60.0, "pitch_deg"),
    (0.0, -math.inf, 60.0, "pitch_deg"),
    (50.0, 0.0, 60.0, "roll_deg"),
    (0.0, -50.0, 60.0, "pitch_deg"),
    (30.0, 30.0, 90.0, "tilt + hfov / 2"),  # 41.4 degrees of tilt + 45: the view's edge beyond 75 degrees
    (45.0, 0.0, None, "tilt + hfov / 2"),  # the server's default HFOV (60): 45 + 30 = 75 is too much
]


@pytest.fixture
def seen(monkeypatch: pytest.MonkeyPatch) -> list[Telemetry]:
    """The Telemetry the engine is given, one-shot and stream (recorded, then handled as always)."""
    got: list[Telemetry] = []
    localize, process = Engine.localize, StreamSession.process

    def one_shot(self: Engine, region_id: str, image: Any, telemetry: Telemetry, *args: Any) -> Any:
        got.append(telemetry)
        return localize(self, region_id, image, telemetry, *args)

    def stream_frame(self: StreamSession, rgb: Any, telemetry: Telemetry, t: float) -> Any:
        got.append(telemetry)
        return process(self, rgb, telemetry, t)

    monkeypatch.setattr(Engine, "localize", one_shot)
    monkeypatch.setattr(StreamSession, "process", stream_frame)
    return got


def post(client: TestClient, region_id: str, **fields: object) -> httpx.Response:
    return client.post("/v1/localize", files={"image": ("f.png", png_bytes(64), "image/png")},
                       data={"region_id": region_id} | {k: str(v) for k, v in fields.items()})


def test_one_shot_roll_and_pitch_reach_the_engine(naip_region: tuple[Settings, Region], seen: list[Telemetry]) -> None:
    settings, region = naip_region
    jpeg = frame_jpeg(488000.0, 5207500.0, 30.0, 420.0)
    with api_client(settings) as http:
        vnps = Client(str(http.base_url), http=http)
        fix = vnps.localize(region.id, jpeg, altitude_m=420, heading_deg=30, hfov_deg=60, roll_deg=2.5,
                            pitch_deg=-4.0)
        level = vnps.localize(region.id, jpeg, altitude_m=420, heading_deg=30, hfov_deg=60)
    assert [(t.roll_deg, t.pitch_deg) for t in seen] == [(2.5, -4.0), (None, None)]
    assert seen[0].attitude is not None and seen[1].attitude is None
    for answer in (fix, level):
        assert NEW_FIX_KEYS <= set(answer) and answer["status"] in ("ok", "ambiguous", "no_match")
        if answer["image_center"] is not None:
            assert set(answer["image_center"]) == {"lat", "lon", "x", "y"}
        if answer["attitude"] is not None:
            assert set(answer["attitude"]) == {"roll_deg", "pitch_deg", "yaw_deg"}
        assert answer["attitude_source"] in (None, "telemetry", "estimated", "fused", "assumed")


@pytest.mark.parametrize(("roll", "pitch", "hfov", "words"), REFUSED)
def test_one_shot_refuses_a_bad_attitude(roll: float, pitch: float, hfov: float | None, words: str,
                                         settings: Settings, pending_region: str) -> None:
    fields: dict[str, object] = {"roll_deg": roll, "pitch_deg": pitch} | ({"hfov_deg": hfov} if hfov else {})
    with api_client(settings) as client:
        r = post(client, pending_region, **fields)
    assert r.status_code == 422 and r.json()["code"] == "invalid_input", r.text
    assert words in r.json()["detail"]


def test_one_shot_checks_the_tilt_against_the_server_default_hfov(settings: Settings, pending_region: str) -> None:
    with api_client(settings.model_copy(update={"default_hfov_deg": 80.0})) as client:
        wide = post(client, pending_region, roll_deg=40)  # 40 + 80 / 2 = 80
        narrow = post(client, pending_region, roll_deg=40, hfov_deg=40)  # 40 + 20 = 60: on to the region
    assert wide.status_code == 422 and "with hfov_deg 80" in wide.json()["detail"]
    assert narrow.status_code == 409 and narrow.json()["code"] == "not_ready"


def test_the_openapi_document_describes_the_attitude(settings: Settings) -> None:
    with api_client(settings) as client:
        doc = client.get("/openapi.json").json()
    form = doc["paths"]["/v1/localize"]["post"]["requestBody"]["content"]["multipart/form-data"]["schema"]
    for name in ("roll_deg", "pitch_deg"):
        assert form["properties"][name]["maximum"] == 45 and form["properties"][name]["minimum"] == -45
        assert "nadir" in form["properties"][name]["description"]
    fix = doc["components"]["schemas"]["FixPublic"]["properties"]
    assert NEW_FIX_KEYS <= set(fix) and all("nadir" in fix[k]["description"] for k in ("lat", "lon", "x", "y"))
    assert set(doc["components"]["schemas"]["ImageCenterPublic"]["properties"]) == {"lat", "lon", "x", "y"}
    assert set(doc["components"]["schemas"]["AttitudePublic"]["properties"]) == {"roll_deg", "pitch_deg", "yaw_deg"}


@pytest.fixture(scope="module")
def server(naip_region: tuple[Settings, Region]) -> Iterator[ServerThread]:
    with ServerThread(naip_region[0]) as running:
        yield running


def test_stream_roll_and_pitch_reach_the_engine_and_bad_ones_are_refused(
        server: ServerThread, naip_region: tuple[Settings, Region], seen: list[Telemetry]) -> None:
    _, region = naip_region
    (first, jpeg), (second, jpeg2) = flight_frames(2)
    engine: Engine = server.server.config.app.state.services.engine
    with Client(f"http://127.0.0.1:{server.port}", timeout=60) as vnps, vnps.stream(region.id) as stream:
        tilted = stream.send(frame_header(0, first["t"], altitude_m=first["altitude_m"],
                                          heading_deg=first["heading_deg"], hfov_deg=60.0, roll_deg=3.0,
                                          pitch_deg=-2.0), jpeg)
        refused = []
        for seq, (roll, pitch, hfov, _) in enumerate(REFUSED, start=10):
            header = {k: v for k, v in first.items() if k != "type"} | {"seq": seq, "roll_deg": roll,
                                                                          "pitch_deg": pitch}
            header.pop("hfov_deg")
            refused.append(stream.send(header | ({"hfov_deg": hfov} if hfov else {}), jpeg))
        frames = engine.sessions[stream.session_id].frames
        level = stream.send({k: v for k, v in second.items() if k != "type"} | {"seq": 1}, jpeg2)
    assert tilted["type"] == "fix" and tilted["seq"] == 0 and NEW_FIX_KEYS <= set(tilted)
    assert level["type"] == "fix" and level["seq"] == 1 and NEW_FIX_KEYS <= set(level)  # the stream went on
    for answer, (_, _, _, words), seq in zip(refused, REFUSED, range(10, 10 + len(REFUSED)), strict=True):
        assert (answer["type"], answer["code"], answer["seq"]) == ("error", "invalid_input", seq), answer
        assert words in answer["message"]
    assert frames == 1  # the refused frames never reached the session
    assert [(t.roll_deg, t.pitch_deg) for t in seen] == [(3.0, -2.0), (None, None)]


def test_stream_checks_the_tilt_against_the_server_default_hfov(naip_region: tuple[Settings, Region]) -> None:
    settings, region = naip_region

    async def fly(running: ServerThread) -> list[dict[str, Any]]:
        async with websockets.connect(f"{running.ws_url}/v1/stream?region_id={region.id}") as ws:
            await ws.recv()
            out = []
            for seq, hfov in ((1, None), (2, 40.0)):  # 40 + 80 / 2 = 80: refused; 40 + 20 = 60: a bad image
                header = {"type": "frame", "seq": seq, "t": float(seq), "roll_deg": 40.0}
                await ws.send(json.dumps(header | ({"hfov_deg": hfov} if hfov else {})))
                await ws.send(b"not an image")
                out.append(json.loads(await asyncio.wait_for(ws.recv(), 30)))
            return out

    with ServerThread(settings.model_copy(update={"default_hfov_deg": 80.0})) as running:
        wide, narrow = asyncio.run(fly(running))
    assert wide["code"] == "invalid_input" and wide["seq"] == 1 and "with hfov_deg 80" in wide["message"]
    assert narrow["code"] == "bad_image" and narrow["seq"] == 2


@pytest.mark.parametrize(("sigma", "status"), [(3.0, 409), (0.0, 422), (-1.0, 422), (31.0, 422), (math.nan, 422)])
def test_one_shot_tilt_sigma_is_checked(sigma: float, status: int, settings: Settings, pending_region: str) -> None:
    with api_client(settings) as client:
        r = post(client, pending_region, tilt_sigma_deg=sigma)
    assert r.status_code == status, r.text  # a good one goes on to the region (not ready yet: 409)
    if status == 422:
        assert r.json()["code"] == "invalid_input" and "tilt_sigma_deg" in r.json()["detail"]


def test_tilt_sigma_widens_the_uncertainty_of_a_frame_whose_tilt_nobody_measured(
        naip_region: tuple[Settings, Region]) -> None:
    settings, region = naip_region
    jpeg = frame_jpeg(488000.0, 5207500.0, 30.0, 420.0)
    with api_client(settings) as http:
        vnps = Client(str(http.base_url), http=http)
        steady = vnps.localize(region.id, jpeg, altitude_m=420, heading_deg=30, hfov_deg=60, tilt_sigma_deg=1.0)
        loose = vnps.localize(region.id, jpeg, altitude_m=420, heading_deg=30, hfov_deg=60, tilt_sigma_deg=8.0)
    assert steady["status"] == loose["status"] == "ok"
    # cross-year frames: no keypoint fit, so no tilt estimate; the tilt nobody measured widens the radius
    assert steady["attitude_source"] == loose["attitude_source"] == "assumed"
    # by 2.45 x 420 m x tan(sigma): 18 m for 1 degree, 145 m for 8 degrees (in quadrature with the fit's)
    assert 18.0 <= steady["uncertainty_m"] < 145.0 <= loose["uncertainty_m"]


def test_stream_tilt_sigma_is_checked(server: ServerThread, naip_region: tuple[Settings, Region]) -> None:
    _, region = naip_region
    (first, jpeg), = flight_frames(1)
    header = {k: v for k, v in first.items() if k != "type"}
    with Client(f"http://127.0.0.1:{server.port}", timeout=60) as vnps, vnps.stream(region.id) as stream:
        bad = stream.send(header | {"seq": 5, "tilt_sigma_deg": -2.0}, jpeg)
        good = stream.send(header | {"seq": 6, "tilt_sigma_deg": 2.0}, jpeg)
    assert (bad["type"], bad["code"], bad["seq"]) == ("error", "invalid_input", 5) and "tilt_sigma_deg" in bad["message"]
    assert good["type"] == "fix" and good["seq"] == 6

