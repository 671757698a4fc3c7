"""`WS /v1/stream` against a real uvicorn server: fixes per frame, errors that keep the stream, limits."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Iterator
from typing import Any

import pytest
import websockets
from support import DEMO_ALTITUDES, NAIP_2020, ServerThread
from websockets.asyncio.client import ClientConnection

from app.client import Client, StreamRefused
from app.config import Settings
from app.sim.flight import Camera, SimFrame, load_rgb, render_flight
from app.sim.route import RouteSpec, make_route
from app.store import open_stores
from app.store.models import Region

FRAMES = 12


@pytest.fixture(scope="module")
def flight() -> list[SimFrame]:
    """A short simulated flight over the 2020 image (the map is from 2012), as in `vnps demo`."""
    image, transform = load_rgb(NAIP_2020)
    w, h = image.shape[1] * transform.a, image.shape[0] * -transform.e
    x0, y1 = transform.c, transform.f
    spec = RouteSpec((x0 + 400, x0 + w - 400), (y1 - h + 400, y1 - 400), length_m=FRAMES * 15.0, speed_mps=30.0,
                     fps=2.0, altitude_m=DEMO_ALTITUDES, seed=3)
    poses = make_route(spec)[:FRAMES]
    return list(render_flight(image, transform, poses, Camera(), seed=3))


@pytest.fixture(scope="module")
def server(naip_region: tuple[Settings, Region]) -> Iterator[ServerThread]:
    """A real server over the shared NAIP region, auth off."""
    settings, _ = naip_region
    with ServerThread(settings) as running:
        yield running


def frame_header(seq: int, frame: SimFrame) -> dict[str, Any]:
    """The header announcing a frame, with its telemetry."""
    return {"type": "frame", "seq": seq, "t": frame.pose.t, "altitude_m": frame.altitude_m,
            "heading_deg": frame.heading_deg, "hfov_deg": 60.0}


def header(seq: int, frame: SimFrame) -> str:
    """The text message announcing a frame, with its telemetry."""
    return json.dumps(frame_header(seq, frame))


async def recv(ws: ClientConnection, timeout: float = 30.0) -> dict[str, Any]:
    """The next JSON message."""
    return json.loads(await asyncio.wait_for(ws.recv(), timeout))


async def close_code(ws: ClientConnection, timeout: float = 10.0) -> int | None:
    """Wait for the server to close the connection; returns its close code."""
    with pytest.raises(websockets.ConnectionClosed) as closed:
        await asyncio.wait_for(ws.recv(), timeout)
    return closed.value.rcvd.code if closed.value.rcvd else None


def wait_no_sessions(server: ServerThread, timeout_s: float = 5.0) -> bool:
    """True once the server holds no streaming session."""
    deadline = time.monotonic() + timeout_s
    while server.server.config.app.state.services.engine.sessions:
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def stream_url(server: ServerThread, region: Region, query: str = "") -> str:
    """The stream endpoint of the server for a region, with extra query text."""
    return f"{server.ws_url}/v1/stream?region_id={region.id}{query}"


def client(server: ServerThread) -> Client:
    """The API client of a server (the stream answers within 30 s)."""
    return Client(f"http://127.0.0.1:{server.port}", timeout=30.0)


def test_flight_gets_a_fix_for_every_frame(server: ServerThread, naip_region: tuple[Settings, Region],
                                           flight: list[SimFrame]) -> None:
    _, region = naip_region
    with client(server) as vnps, vnps.stream(region.id) as stream:
        hello = stream.hello
        fixes = list(stream.send_all((frame_header(seq, frame), frame.jpeg) for seq, frame in enumerate(flight)))
    assert hello["type"] == "session" and hello["region_id"] == region.id
    assert [f["type"] for f in fixes] == ["fix"] * FRAMES
    assert [f["seq"] for f in fixes] == list(range(FRAMES))
    assert [f["t"] for f in fixes] == [fr.pose.t for fr in flight]
    for fix in fixes:
        assert fix["status"] in ("initializing", "tracking", "lost")
        assert fix["match"] in ("ok", "ambiguous", "no_match")
        assert fix["session_id"] == hello["session_id"] and fix["region_id"] == region.id
        assert fix["skipped"] == 0 and fix["latency_ms"] > 0 and 0 <= fix["confidence"] <= 1
        assert fix["crs"] == "EPSG:26914" and isinstance(fix["accepted"], bool)
    assert fixes[0]["status"] == "initializing" or fixes[0]["accepted"]
    assert wait_no_sessions(server), "the session outlived its connection"


def test_bad_frames_get_errors_and_the_stream_goes_on(server: ServerThread, naip_region: tuple[Settings, Region],
                                                      flight: list[SimFrame]) -> None:
    _, region = naip_region

    async def fly() -> list[dict[str, Any]]:
        out = []
        async with websockets.connect(stream_url(server, region), max_size=2**24) as ws:
            await recv(ws)
            for seq in range(5):
                await ws.send(header(seq, flight[seq]))
                await ws.send(b"\x00garbage, not a JPEG" if seq == 2 else flight[seq].jpeg)
                out.append(await recv(ws))
            await ws.send("{not json")
            out.append(await recv(ws))
            await ws.send(json.dumps({"type": "frame", "seq": 7}))  # no capture time
            out.append(await recv(ws))
            await ws.send(json.dumps({"type": "hello", "seq": 8, "t": 1.0}))
            out.append(await recv(ws))
            await ws.send(flight[5].jpeg)  # an image without its header
            out.append(await recv(ws))
            await ws.send(header(9, flight[5]))
            await ws.send(header(10, flight[6]))  # a header before the previous one's image
            out.append(await recv(ws))
            await ws.send(flight[6].jpeg)
            out.append(await recv(ws))
            await ws.send(json.dumps({"type": "frame", "seq": 11, "t": 9.0, "altitude_m": 0.1}))
            await ws.send(flight[7].jpeg)
            out.append(await recv(ws))
        return out

    out = asyncio.run(fly())
    assert [(m["type"], m["seq"]) for m in out[:5]] == [("fix", 0), ("fix", 1), ("error", 2), ("fix", 3), ("fix", 4)]
    assert out[2]["code"] == "bad_image" and "does not decode" in out[2]["message"]
    assert out[5]["code"] == "bad_message" and out[5]["seq"] is None and "not JSON" in out[5]["message"]
    assert out[6]["code"] == "bad_message" and out[6]["seq"] == 7 and out[6]["message"].startswith("t:")
    assert out[7]["code"] == "bad_message" and out[7]["seq"] == 8 and out[7]["message"].startswith("type:")
    assert out[8] == {"type": "error", "seq": None, "code": "unexpected_binary",
                      "message": "send a frame header (text) before each image"}
    assert out[9]["code"] == "missing_image" and out[9]["seq"] == 9
    assert out[10]["type"] == "fix" and out[10]["seq"] == 10
    assert out[11]["code"] == "invalid_input" and out[11]["seq"] == 11 and "altitude_m must be" in out[11]["message"]


def test_newest_frame_wins_when_frames_come_faster_than_fixes(
    server: ServerThread, naip_region: tuple[Settings, Region], flight: list[SimFrame]
) -> None:
    _, region = naip_region
    burst = 24

    async def fly() -> list[dict[str, Any]]:
        async with websockets.connect(stream_url(server, region), max_size=2**24) as ws:
            await recv(ws)
            for seq in range(burst):  # back-to-back, without waiting for fixes
                frame = flight[seq % FRAMES]
                await ws.send(header(seq, frame))
                await ws.send(frame.jpeg)
            fixes = []
            while not fixes or fixes[-1]["seq"] != burst - 1:
                fixes.append(await recv(ws))
            return fixes

    fixes = asyncio.run(fly())
    assert all(f["type"] == "fix" for f in fixes)
    seqs = [f["seq"] for f in fixes]
    assert seqs == sorted(seqs) and seqs[-1] == burst - 1
    assert max(f["skipped"] for f in fixes) > 0
    assert len(fixes) + sum(f["skipped"] for f in fixes) == burst  # every frame was answered or counted skipped


def test_max_sessions_refuses_the_next_connection(naip_region: tuple[Settings, Region]) -> None:
    settings, region = naip_region
    with ServerThread(settings.model_copy(update={"max_sessions": 1})) as running, client(running) as vnps:
        with vnps.stream(region.id) as first, pytest.raises(StreamRefused) as second, vnps.stream(region.id):
            pass
        assert wait_no_sessions(running)
        with vnps.stream(region.id) as again:  # the first session closed: there is room again
            pass
    refusal = second.value.message
    assert first.hello["type"] == "session"
    assert refusal is not None and refusal["type"] == "error" and refusal["code"] == "busy"
    assert "already runs 1 sessions (VNPS_MAX_SESSIONS)" in refusal["message"]
    assert second.value.close_code == 1013
    assert again.hello["type"] == "session"


def test_idle_session_is_closed(naip_region: tuple[Settings, Region]) -> None:
    settings, region = naip_region

    async def idle(running: ServerThread) -> tuple[dict[str, Any], dict[str, Any], int | None, float]:
        async with websockets.connect(stream_url(running, region)) as ws:
            hello = await recv(ws)
            start = time.monotonic()
            notice = await recv(ws, timeout=10)
            code = await close_code(ws)
            return hello, notice, code, time.monotonic() - start

    with ServerThread(settings.model_copy(update={"session_idle_s": 1.0})) as running:
        hello, notice, code, waited = asyncio.run(idle(running))
        closed = wait_no_sessions(running)
    assert hello["type"] == "session"
    assert notice["code"] == "idle" and "no frame for 1 s" in notice["message"]
    assert code == 1000 and 0.9 <= waited < 5.0
    assert closed


def test_auth_on_refuses_a_stream_without_a_key(naip_region: tuple[Settings, Region]) -> None:
    settings, region = naip_region
    settings = settings.model_copy(update={"auth": True})
    stores = open_stores(settings)
    _, secret = stores.keys.create_key("gs", "station")
    stores.close()

    async def attempts(running: ServerThread) -> list[tuple[dict[str, Any], int | None]]:
        out = []
        for query in ("", "&token=vnps_wrong"):
            async with websockets.connect(stream_url(running, region, query)) as ws:
                out.append((await recv(ws), await close_code(ws)))
        async with websockets.connect(stream_url(running, region, f"&token={secret}")) as ws:
            out.append((await recv(ws), None))
        async with websockets.connect(stream_url(running, region),
                                      additional_headers={"Authorization": f"Bearer {secret}"}) as ws:
            out.append((await recv(ws), None))
        async with websockets.connect(f"{running.ws_url}/v1/stream?region_id=nope&token={secret}") as ws:
            out.append((await recv(ws), await close_code(ws)))
        return out

    with ServerThread(settings) as running:
        (none, none_code), (wrong, wrong_code), (by_token, _), (by_header, _), (unknown, unknown_code) = asyncio.run(
            attempts(running))
    assert none["code"] == "unauthorized" and "API key is required" in none["message"] and none_code == 1008
    assert wrong["code"] == "unauthorized" and wrong_code == 1008
    assert by_token["type"] == "session" and by_header["type"] == "session"
    assert unknown["code"] == "not_found" and unknown_code == 1008


def test_frame_over_the_image_limit_gets_too_large(naip_region: tuple[Settings, Region],
                                                   flight: list[SimFrame]) -> None:
    settings, region = naip_region
    big, small = flight[0], flight[1]
    limit_mb = 0.01  # 10 KiB
    assert len(big.jpeg) > limit_mb * 2**20

    with ServerThread(settings.model_copy(update={"max_image_mb": limit_mb})) as running:
        with client(running) as vnps, vnps.stream(region.id) as stream:
            refused = stream.send(frame_header(0, big), big.jpeg)
            next_one = stream.send(frame_header(1, small), b"\xff\xd8 tiny but broken")
    assert refused["seq"] == 0 and refused["code"] == "too_large" and "0.01 MiB" in refused["message"]
    assert next_one["seq"] == 1 and next_one["code"] == "bad_image"  # the stream stayed open
