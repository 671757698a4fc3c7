"""Frames that used to take the server down, sent to `vnps serve` in its own process: decompression bombs,
telemetry that asks for huge normalised frames, oversize stream frames. Memory is the server's, from /proc."""

from __future__ import annotations

import asyncio
import json
import time
from typing import Any

import httpx
import pytest
import websockets

from app.config import Settings
from app.store.models import Region
from reliability.servers import ServerProcess

GROWTH_LIMIT_MB = 100.0


def post_image(server: ServerProcess, region: Region, image: bytes, timeout: float = 30.0,
               **fields: Any) -> tuple[httpx.Response, float]:
    """POST /v1/localize; the answer and how long it took."""
    start = time.monotonic()
    r = httpx.post(f"{server.url}/v1/localize", data={"region_id": region.id, **fields},
                   files={"image": ("frame.png", image, "image/png")}, timeout=timeout)
    return r, time.monotonic() - start


@pytest.mark.parametrize("size", ["8000", "30000"])
def test_png_bomb_is_refused_fast_without_memory(size: str, bombs: dict[str, bytes], naip_process: ServerProcess,
                                                 naip_region: tuple[Settings, Region]) -> None:
    _, region = naip_region
    naip_process.reset_peak()
    before = naip_process.rss_mb()
    r, took = post_image(naip_process, region, bombs[size])
    growth = naip_process.peak_mb() - before
    assert r.status_code in (413, 422), r.text
    assert r.json()["code"] in ("too_large", "bad_image") and f"{size} x {size} px" in r.json()["detail"]
    assert took < 1.0, f"answered in {took:.2f} s"
    assert growth < GROWTH_LIMIT_MB, f"the server grew by {growth:.0f} MB"
    assert naip_process.alive()


@pytest.mark.parametrize(("altitude", "hfov"), [(20000.0, 150.0), (20000.0, 170.0)])
def test_telemetry_asking_for_a_huge_frame_is_422(altitude: float, hfov: float, frame: bytes,
                                                  naip_process: ServerProcess,
                                                  naip_region: tuple[Settings, Region]) -> None:
    _, region = naip_region
    naip_process.reset_peak()
    before = naip_process.rss_mb()
    r, took = post_image(naip_process, region, frame, altitude_m=altitude, hfov_deg=hfov)
    growth = naip_process.peak_mb() - before
    assert r.status_code == 422 and r.json()["code"] == "invalid_input", r.text
    assert "check the telemetry" in r.json()["detail"]
    assert took < 2.0 and growth < GROWTH_LIMIT_MB, (took, growth)


async def _exchange(url: str, steps: list[tuple[dict[str, Any], bytes]], timeout: float = 30.0) -> list[dict[str, Any]]:
    """Open a stream, send each (header, image) and collect one answer to each."""
    out = []
    async with websockets.connect(url, max_size=2**26) as ws:
        hello = json.loads(await asyncio.wait_for(ws.recv(), timeout))
        assert hello["type"] == "session"
        for header, image in steps:
            await ws.send(json.dumps(header))
            await ws.send(image)
            out.append(json.loads(await asyncio.wait_for(ws.recv(), timeout)))
    return out


def test_stream_bomb_gets_an_error_and_the_next_frame_is_answered(
    bombs: dict[str, bytes], frame: bytes, naip_process: ServerProcess, naip_region: tuple[Settings, Region],
) -> None:
    _, region = naip_region
    header = {"type": "frame", "seq": 0, "t": 0.0, "altitude_m": 400.0, "heading_deg": 0.0, "hfov_deg": 60.0}
    naip_process.reset_peak()
    before = naip_process.rss_mb()
    steps = [(header, bombs["30000"]), (header | {"seq": 1, "t": 0.5}, bombs["8000"]),
             (header | {"seq": 2, "t": 1.0}, frame)]
    answers = asyncio.run(_exchange(f"{naip_process.ws_url}/v1/stream?region_id={region.id}", steps))
    growth = naip_process.peak_mb() - before
    assert [(a["type"], a["seq"]) for a in answers] == [("error", 0), ("error", 1), ("fix", 2)], answers
    assert answers[0]["code"] == answers[1]["code"] == "too_large"
    assert growth < GROWTH_LIMIT_MB


def test_frames_up_to_the_image_limit_are_answered_not_dropped(frame: bytes, naip_process: ServerProcess,
                                                              naip_region: tuple[Settings, Region]) -> None:
    """17 MB is under the 20 MiB default: answered (it is no image); 25 MB is over it: `too_large`. The
    socket stays open for the next frame either way."""
    _, region = naip_region
    header = {"type": "frame", "seq": 0, "t": 0.0, "altitude_m": 400.0, "heading_deg": 0.0, "hfov_deg": 60.0}
    steps = [(header, b"\x00" * (17 * 2**20)), (header | {"seq": 1, "t": 0.5}, b"\x00" * (25 * 2**20)),
             (header | {"seq": 2, "t": 1.0}, frame)]
    answers = asyncio.run(_exchange(f"{naip_process.ws_url}/v1/stream?region_id={region.id}", steps))
    assert [a.get("code", a["type"]) for a in answers] == ["bad_image", "too_large", "fix"], answers
