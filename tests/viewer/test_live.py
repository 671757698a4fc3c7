"""The live feed (/v1/events) and the sessions API against a real server, and their authentication."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
import websockets
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect
from support import LOCAL_URL, make_settings

from app.api.app import create_app
from app.store import open_stores
from viewer.flight import Flight, flight_frames


async def collect(url: str, until: Any, timeout: float = 60.0) -> list[dict[str, Any]]:
    """Messages of the feed at `url` until `until(messages)` is true."""
    messages: list[dict[str, Any]] = []
    async with websockets.connect(url) as ws:
        deadline = time.monotonic() + timeout
        while not until(messages):
            left = deadline - time.monotonic()
            assert left > 0, [m["type"] for m in messages]
            messages.append(json.loads(await asyncio.wait_for(ws.recv(), left)))
    return messages


def test_feed_relays_a_flight_and_the_sessions_api_follows_it(live_server, sample_region: dict,
                                                             client: httpx.Client) -> None:
    frames = flight_frames(6)
    flight: Flight | None = None

    async def run() -> list[dict[str, Any]]:
        nonlocal flight
        messages: list[dict[str, Any]] = []
        async with websockets.connect(f"{live_server.ws_url}/v1/events") as ws:
            hello = json.loads(await ws.recv())
            assert hello == {"type": "hello", "jobs": True, "poll_s": 1.0}
            flight = Flight(f"http://127.0.0.1:{live_server.port}", sample_region["id"], frames, 0.0).start()
            while not any(m["type"] == "fix" and m["seq"] == len(frames) - 1 for m in messages):
                messages.append(json.loads(await asyncio.wait_for(ws.recv(), 60)))
            # the session is still open: the REST views agree with the feed
            await asyncio.to_thread(check_live, messages)
            flight.land()
            while not any(m["type"] == "session_closed" for m in messages):
                messages.append(json.loads(await asyncio.wait_for(ws.recv(), 30)))
        return messages

    def check_live(messages: list[dict[str, Any]]) -> None:
        assert flight is not None and flight.error is None
        sid = flight.session_id
        listed = {s["id"]: s for s in client.get("/v1/sessions").raise_for_status().json()}
        assert listed[sid]["live"] and listed[sid]["frames"] == len(frames)
        assert listed[sid]["region_id"] == sample_region["id"]
        track = client.get(f"/v1/sessions/{sid}/track").raise_for_status().json()
        line, *point = track["features"]
        located = [m for m in messages if m["type"] == "fix" and m["lat"] is not None]
        assert line["geometry"]["type"] == "LineString"
        assert len(line["geometry"]["coordinates"]) == len(located)
        if located:
            assert point[0]["geometry"]["coordinates"] == pytest.approx([located[-1]["lon"], located[-1]["lat"]], abs=1e-6)
            assert point[0]["properties"]["state"] == located[-1]["status"]

    messages = asyncio.run(run())
    assert flight is not None
    sid = flight.session_id
    kinds = [m["type"] for m in messages if m.get("session_id") == sid]
    assert kinds[0] == "session_open" and kinds[-1] == "session_closed"
    fixes = [m for m in messages if m["type"] == "fix" and m["session_id"] == sid]
    assert [f["seq"] for f in fixes] == list(range(len(frames)))
    assert all("candidates" not in f and f["latency_ms"] > 0 for f in fixes)
    # a closed session stays readable for a while
    closed = client.get(f"/v1/sessions/{sid}").raise_for_status().json()
    assert closed["live"] is False and closed["frames"] == len(frames)
    assert client.get(f"/v1/sessions/{sid}/track").status_code == 200
    assert client.get("/v1/sessions/nope/track").status_code == 404


def test_feed_reports_job_progress_and_region_changes(live_server, client: httpx.Client, small_geotiff: Path) -> None:
    created: dict[str, Any] = {}

    def done(messages: list[dict[str, Any]]) -> bool:
        if messages and not created:  # hello arrived: now upload
            with small_geotiff.open("rb") as fh:
                created.update(client.post("/v1/regions", files={"file": ("small.tif", fh, "image/tiff")},
                                           data={"name": "feed-test"}).raise_for_status().json())
        rid, job_id = created.get("region", {}).get("id"), created.get("job", {}).get("id")
        return any(m["type"] == "region" and m["region"]["id"] == rid and m["region"]["state"] == "ready"
                   for m in messages) and any(m["type"] == "job" and m["job"]["id"] == job_id
                                              and m["job"]["state"] == "succeeded" for m in messages)

    messages = asyncio.run(collect(f"{live_server.ws_url}/v1/events", done))
    jobs = [m["job"] for m in messages if m["type"] == "job" and m["job"]["id"] == created["job"]["id"]]
    assert jobs[-1]["state"] == "succeeded" and jobs[-1]["progress"] == 1.0
    progress = [j["progress"] for j in jobs]
    assert progress == sorted(progress)
    client.delete(f"/v1/regions/{created['region']['id']}").raise_for_status()


def test_feed_and_tiles_take_the_key_as_a_token(tmp_path: Path, model_dir: Path, small_geotiff: Path) -> None:
    settings = make_settings(tmp_path / "data", model_dir, auth=True)
    stores = open_stores(settings)
    _, operator = stores.keys.create_key("op", "operator")
    _, station = stores.keys.create_key("gs", "station")
    stores.close()
    with TestClient(create_app(settings), base_url=LOCAL_URL) as api:
        with small_geotiff.open("rb") as fh:
            rid = api.post("/v1/regions", files={"file": ("s.tif", fh, "image/tiff")}, data={"name": "s"},
                           headers={"Authorization": f"Bearer {operator}"}).raise_for_status().json()["region"]["id"]
        tile = f"/v1/regions/{rid}/tiles/17/0/0.png"
        assert api.get(tile).status_code == 401
        assert api.get(tile + "?token=wrong").status_code == 401
        assert api.get(tile + f"?token={station}").status_code == 409  # authenticated; not ingested yet
        assert api.get("/v1/sessions").status_code == 401
        assert api.get("/v1/sessions", headers={"Authorization": f"Bearer {station}"}).json() == []
        with api.websocket_connect(f"/v1/events?token={station}") as ws:
            assert ws.receive_json() == {"type": "hello", "jobs": False, "poll_s": 1.0}  # jobs: operators only
        with api.websocket_connect(f"/v1/events?token={operator}") as ws:
            assert ws.receive_json()["jobs"] is True
            assert ws.receive_json()["type"] == "job"  # the queued ingestion
            api.delete(f"/v1/regions/{rid}", headers={"Authorization": f"Bearer {operator}"}).raise_for_status()
            while (event := ws.receive_json())["type"] != "region_deleted":
                pass
            assert event["region_id"] == rid
        with api.websocket_connect("/v1/events?token=wrong") as ws:
            assert ws.receive_json()["code"] == "unauthorized"
            with pytest.raises(WebSocketDisconnect) as closed:
                ws.receive_json()
            assert closed.value.code == 1008
