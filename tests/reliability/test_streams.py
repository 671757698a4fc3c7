"""A stream never dies silently, counts against the session limit while it is open, and is closed when its
key is revoked; keys never reach the logs."""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
import websockets
from support import ServerThread
from websockets.asyncio.client import ClientConnection

from app.config import Settings
from app.localize.session import StreamSession
from app.store import open_stores
from app.store.models import Region

HEADER = {"type": "frame", "seq": 0, "t": 0.0, "altitude_m": 400.0, "heading_deg": 0.0, "hfov_deg": 60.0}


async def recv(ws: ClientConnection, timeout: float = 20.0) -> dict[str, Any]:
    return json.loads(await asyncio.wait_for(ws.recv(), timeout))


def test_an_unexpected_exception_becomes_an_error_and_the_session_goes_on(
    naip_region: tuple[Settings, Region], frame: bytes, monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
) -> None:
    settings, region = naip_region
    original = StreamSession.process

    def flaky(self: StreamSession, rgb: Any, telemetry: Any, t: float) -> Any:
        if t == 1.0:
            raise MemoryError("simulated: the frame's work ran out of memory")
        if t == 2.0:
            raise ZeroDivisionError("simulated: a bug in a registration method")
        return original(self, rgb, telemetry, t)

    monkeypatch.setattr(StreamSession, "process", flaky)

    async def fly(server: ServerThread) -> list[dict[str, Any]]:
        async with websockets.connect(f"{server.ws_url}/v1/stream?region_id={region.id}", max_size=2**24) as ws:
            await recv(ws)
            out = []
            for seq, t in enumerate((1.0, 2.0, 3.0)):
                await ws.send(json.dumps(HEADER | {"seq": seq, "t": t}))
                await ws.send(frame)
                out.append(await recv(ws))
            return out

    caplog.set_level(logging.ERROR, logger="vnps.api")
    with ServerThread(settings) as server:
        answers = asyncio.run(fly(server))
    assert [(a["type"], a["seq"]) for a in answers] == [("error", 0), ("error", 1), ("fix", 2)], answers
    for answer in answers[:2]:
        assert answer["code"] == "internal" and answer["trace_id"] in answer["message"]
        assert any(answer["trace_id"] in r.getMessage() for r in caplog.records), "the trace id is not logged"


def test_text_messages_do_not_keep_a_session_beyond_the_limits(naip_region: tuple[Settings, Region]) -> None:
    """With one session allowed and 1.5 s idle: a stream that sends only text is closed after 1.5 s, and while
    it is open no second stream gets in."""
    settings, region = naip_region
    settings = settings.model_copy(update={"max_sessions": 1, "session_idle_s": 1.5})

    async def run(server: ServerThread) -> tuple[list[str], float, dict[str, Any]]:
        url = f"{server.ws_url}/v1/stream?region_id={region.id}"
        notices: list[str] = []
        async with websockets.connect(url) as first:
            await recv(first)
            start = time.monotonic()
            second_answer: dict[str, Any] = {}
            try:
                for i in range(40):  # a text message every 0.1 s for up to 4 s
                    await first.send(json.dumps({"type": "ping", "seq": i}))
                    message = await recv(first)
                    notices.append(message["code"])
                    if i == 5:
                        async with websockets.connect(url) as second:
                            second_answer = await recv(second)
                    await asyncio.sleep(0.1)
            except websockets.ConnectionClosed:
                lasted = time.monotonic() - start
                try:
                    for _ in range(100):  # what was sent before the close is still delivered
                        notices.append((await recv(first, timeout=2))["code"])
                except (websockets.ConnectionClosed, TimeoutError):
                    pass
                return notices, lasted, second_answer
            return notices, time.monotonic() - start, second_answer

    with ServerThread(settings) as server:
        notices, lasted, second = asyncio.run(run(server))
    assert second.get("code") == "busy", second
    assert "idle" in notices, notices
    assert lasted < 3.0, f"the text-only stream stayed {lasted:.1f} s"


@pytest.fixture
def keyed(naip_region: tuple[Settings, Region]) -> Iterator[tuple[ServerThread, Settings, Region, str, str]]:
    """A server with auth on, and a station key."""
    settings, region = naip_region
    settings = settings.model_copy(update={"auth": True})
    stores = open_stores(settings)
    key, secret = stores.keys.create_key("revocable", "station")
    stores.close()
    with ServerThread(settings) as server:
        yield server, settings, region, key.id, secret


def test_revoking_a_key_closes_its_sockets(keyed: tuple[ServerThread, Settings, Region, str, str]) -> None:
    server, settings, region, key_id, secret = keyed

    async def run() -> tuple[dict[str, Any], int | None, dict[str, Any], int | None, float]:
        stream = await websockets.connect(f"{server.ws_url}/v1/stream?region_id={region.id}&token={secret}")
        feed = await websockets.connect(f"{server.ws_url}/v1/events?token={secret}")
        await recv(stream)
        await recv(feed)
        start = time.monotonic()
        stores = open_stores(settings)  # as `vnps keys revoke` does, from outside the server
        stores.keys.revoke_key(key_id)
        stores.close()
        out: list[Any] = []
        for ws in (stream, feed):
            message: dict[str, Any] = {}
            try:
                while message.get("code") != "unauthorized":
                    message = await recv(ws, timeout=10)
                await asyncio.wait_for(ws.wait_closed(), 10)
            except websockets.ConnectionClosed:
                pass
            out += [message, ws.close_code]
        return out[0], out[1], out[2], out[3], time.monotonic() - start

    stream_msg, stream_code, feed_msg, feed_code, took = asyncio.run(run())
    assert stream_msg["code"] == feed_msg["code"] == "unauthorized" and "revoked" in stream_msg["message"]
    assert stream_code == feed_code == 1008
    assert took < 6.0


def test_keys_never_reach_the_logs(keyed: tuple[ServerThread, Settings, Region, str, str],
                                   caplog: pytest.LogCaptureFixture) -> None:
    server, _, region, _, secret = keyed
    server.server.config.access_log = True  # for the connections made from now on
    caplog.set_level(logging.INFO)
    levels = {}
    for name in ("uvicorn.access", "uvicorn.error", "uvicorn"):
        logger = logging.getLogger(name)
        levels[name] = logger.level
        logger.setLevel(logging.INFO)
        logger.addHandler(caplog.handler)  # uvicorn's loggers do not propagate
    try:
        base = f"http://127.0.0.1:{server.port}"
        answers = [httpx.get(f"{base}/v1/regions/{region.id}/tilejson.json?token={secret}"),
                   httpx.get(f"{base}/v1/regions?token={secret}"),
                   httpx.get(f"{base}/v1/regions", headers={"Authorization": f"Bearer {secret}"})]

        async def stream() -> None:
            async with websockets.connect(f"{server.ws_url}/v1/stream?region_id={region.id}&token={secret}") as ws:
                await recv(ws)

        asyncio.run(stream())
        time.sleep(0.3)
    finally:
        for name, level in levels.items():
            logging.getLogger(name).removeHandler(caplog.handler)
            logging.getLogger(name).setLevel(level)
    assert [a.status_code for a in answers] == [200, 401, 200]
    lines = [caplog.handler.format(r) for r in caplog.records if r.name.startswith(("uvicorn", "vnps"))]  # the server's
    assert any("token=***" in line for line in lines), lines
    leaked = [line for line in lines if secret in line or secret[5:] in line]
    assert leaked == [], leaked
