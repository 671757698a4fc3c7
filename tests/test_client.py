"""`app.client` against real uvicorn servers: regions and jobs, one-shot fixes, errors, sync and async streams."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from rasters import all_nodata, text_file
from support import ServerThread, make_settings
from viewer.flight import flight_frames

from app.client import APIError, AsyncClient, Client, JobFailed, Prior, StreamRefused, stream_url
from app.config import Settings
from app.store import open_stores
from app.store.models import Region

FRAMES = 4


def http_url(server: ServerThread) -> str:
    """The server's HTTP base URL."""
    return f"http://127.0.0.1:{server.port}"


@pytest.fixture(scope="module")
def frames() -> list[tuple[dict[str, Any], bytes]]:
    """A few frames of the simulated flight over the 2020 image (the NAIP map is from 2012)."""
    return flight_frames(FRAMES)


@pytest.fixture(scope="module")
def worker_server(tmp_path_factory: pytest.TempPathFactory, model_dir: Path) -> Iterator[ServerThread]:
    """A server over a fresh data dir with its in-process worker, for uploads."""
    settings = make_settings(tmp_path_factory.mktemp("client-data"), model_dir, run_worker=True)
    with ServerThread(settings) as running:
        yield running


@pytest.fixture(scope="module")
def naip_server(naip_region: tuple[Settings, Region]) -> Iterator[ServerThread]:
    """A server over the shared NAIP region (read only), auth off."""
    with ServerThread(naip_region[0]) as running:
        yield running


def test_urls() -> None:
    assert stream_url("http://h:8000", "r 1") == "ws://h:8000/v1/stream?region_id=r+1"
    assert stream_url("https://example.org/vnps/", "abc") == "wss://example.org/vnps/v1/stream?region_id=abc"
    assert stream_url("http://h", None) == "ws://h/v1/stream"  # the server chooses the region
    assert stream_url("http://h", "r", handover=True) == "ws://h/v1/stream?region_id=r&handover=true"
    assert (stream_url("http://h", None, prior=(47.0, -99.5, 300))
            == "ws://h/v1/stream?prior_lat=47.0&prior_lon=-99.5&prior_radius_m=300.0")
    assert Client("ws://h:8000/").base_url == "http://h:8000"  # `vnps replay --url ws://...`
    assert Client("wss://h", api_key="k").headers == {"Authorization": "Bearer k"}
    assert AsyncClient("https://h/").base_url == "https://h"


def test_add_region_reports_progress_and_returns_the_ready_region(worker_server: ServerThread,
                                                                  small_geotiff: Path) -> None:
    seen: list[dict[str, Any]] = []
    with Client(http_url(worker_server)) as vnps:
        region = vnps.add_region(small_geotiff, "client-sync", on_progress=seen.append, poll_s=0.05,
                                 altitude_m_min=60.0, altitude_m_max=150.0)
        assert region["state"] == "ready" and region["name"] == "client-sync" and region["cells"] > 0
        assert vnps.find_region("client-sync") == region == vnps.region(region["id"])
        assert region["id"] in [r["id"] for r in vnps.regions()]
        assert {j["id"] for j in seen} == {seen[0]["id"]} and seen[0]["region_id"] == region["id"]
        assert seen[-1]["state"] == "succeeded" and seen[-1]["progress"] == 1.0
        progress = [j["progress"] for j in seen]
        assert progress == sorted(progress)
        assert vnps.job(seen[0]["id"])["state"] == "succeeded"
        vnps.delete_region(region["id"])
        with pytest.raises(APIError) as gone:
            vnps.region(region["id"])
        assert vnps.find_region("client-sync") is None
    assert gone.value.status == 404 and gone.value.code == "not_found"
    assert gone.value.detail == f"region '{region['id']}' does not exist"


def test_async_add_region_and_upload_then_wait(worker_server: ServerThread, small_geotiff: Path) -> None:
    async def run() -> tuple[dict[str, Any], list[dict[str, Any]], dict[str, Any], dict[str, Any]]:
        seen: list[dict[str, Any]] = []
        async with AsyncClient(http_url(worker_server)) as vnps:
            region = await vnps.add_region(small_geotiff, "client-async", on_progress=seen.append, poll_s=0.05)
            created = await vnps.upload_region(small_geotiff, "client-async-2", gsd_m=2.0)
            job = await vnps.wait_job(created["job"]["id"], timeout_s=120, poll_s=0.05)
            second = await vnps.region(created["region"]["id"])
            for rid in (region["id"], second["id"]):
                await vnps.delete_region(rid)
            return region, seen, job, second

    region, seen, job, second = asyncio.run(run())
    assert region["state"] == "ready" and seen[-1]["state"] == "succeeded"
    assert job["state"] == "succeeded" and job["kind"] == "ingest" and job["region_id"] == second["id"]
    assert second["state"] == "ready" and second["gsd_m"] == 2.0


def test_failed_job_and_refused_upload_raise(worker_server: ServerThread, tmp_path: Path) -> None:
    seen: list[dict[str, Any]] = []
    with Client(http_url(worker_server)) as vnps:
        with pytest.raises(JobFailed) as failed:
            vnps.add_region(all_nodata(tmp_path / "blank.tif"), "client-blank", on_progress=seen.append, poll_s=0.05)
        with pytest.raises(APIError) as refused:
            vnps.upload_region(text_file(tmp_path / "table.tif"), "client-csv")
        with pytest.raises(APIError) as bad_field:
            vnps.upload_region(tmp_path / "blank.tif", "client-blank", gsd_m=-1.0)
        vnps.delete_region(failed.value.job["region_id"])
    assert failed.value.code == "job_failed" and failed.value.status is None
    assert failed.value.job["state"] == "failed" and seen[-1] == failed.value.job
    assert "no valid pixels" in failed.value.detail and "no valid pixels" in str(failed.value)
    assert refused.value.status == 422 and refused.value.code == "bad_raster"
    assert bad_field.value.status == 422 and bad_field.value.code == "invalid_input"
    assert bad_field.value.detail.startswith("gsd_m:")


def test_wait_job_times_out(tmp_path: Path, model_dir: Path, small_geotiff: Path) -> None:
    settings = make_settings(tmp_path / "data", model_dir)  # no worker: the job stays queued
    with ServerThread(settings) as running, Client(http_url(running)) as vnps:
        created = vnps.upload_region(small_geotiff, "never")
        with pytest.raises(TimeoutError, match=r"did not finish within 0\.2 s"):
            vnps.wait_job(created["job"]["id"], timeout_s=0.2, poll_s=0.05)
        assert vnps.job(created["job"]["id"])["state"] == "queued"


def test_localize_and_its_errors(naip_server: ServerThread, naip_region: tuple[Settings, Region],
                                 frames: list[tuple[dict[str, Any], bytes]]) -> None:
    _, region = naip_region
    header, jpeg = frames[0]
    with Client(http_url(naip_server)) as vnps:
        fix = vnps.localize(region.id, jpeg, altitude_m=header["altitude_m"], heading_deg=header["heading_deg"],
                            hfov_deg=60.0)
        near = vnps.localize(region.id, jpeg, prior=Prior(47.02, -99.15, 5000.0))
        with pytest.raises(APIError) as unknown:
            vnps.localize("nope", jpeg)
        with pytest.raises(APIError) as low:
            vnps.localize(region.id, jpeg, altitude_m=0.1)
        with pytest.raises(APIError) as broken:
            vnps.localize(region.id, b"\xff\xd8 not really a jpeg")
    assert fix["region_id"] == region.id and fix["crs"] == "EPSG:26914"
    assert fix["status"] in ("ok", "ambiguous", "no_match") and fix["timing_ms"]["total"] > 0
    assert fix["altitude_m"] == pytest.approx(header["altitude_m"])
    assert near["region_id"] == region.id and near["status"] in ("ok", "ambiguous", "no_match")
    assert (unknown.value.status, unknown.value.code) == (404, "not_found")
    assert unknown.value.detail == "region 'nope' does not exist"
    assert str(unknown.value) == "404 not_found: region 'nope' does not exist"
    assert (low.value.status, low.value.code) == (422, "invalid_input") and "altitude_m must be" in low.value.detail
    assert (broken.value.status, broken.value.code) == (422, "bad_image")


def check_answers(answers: list[dict[str, Any]], session_id: str, region_id: str,
                  frames: list[tuple[dict[str, Any], bytes]]) -> None:
    """One fix per frame, in order, of this session."""
    assert [a["type"] for a in answers] == ["fix"] * len(frames)
    assert [a["seq"] for a in answers] == [h["seq"] for h, _ in frames]
    assert [a["t"] for a in answers] == [h["t"] for h, _ in frames]
    for a in answers:
        assert a["session_id"] == session_id and a["region_id"] == region_id and a["skipped"] == 0
        assert a["status"] in ("initializing", "tracking", "lost") and a["match"] in ("ok", "ambiguous", "no_match")


def test_sync_stream_returns_a_fix_per_frame(naip_server: ServerThread, naip_region: tuple[Settings, Region],
                                             frames: list[tuple[dict[str, Any], bytes]]) -> None:
    _, region = naip_region
    with Client(http_url(naip_server)) as vnps, vnps.stream(region.id) as stream:
        assert stream.hello == {"type": "session", "session_id": stream.session_id, "region_id": region.id,
                                "regions": [region.id], "handover": False}
        first = stream.send(*frames[0])
        rest = list(stream.send_all(frames[1:]))
        broken = stream.send({"seq": 99, "t": 99.0}, b"\x00 not an image")
        after = stream.send(frames[0][0] | {"t": 100.0}, frames[0][1])  # a later capture of the same view
    check_answers([first, *rest], stream.session_id, region.id, frames)
    assert broken["type"] == "error" and broken["seq"] == 99 and broken["code"] == "bad_image"
    assert after["type"] == "fix" and after["seq"] == 0  # the stream stayed open


def test_async_stream_returns_a_fix_per_frame(naip_server: ServerThread, naip_region: tuple[Settings, Region],
                                              frames: list[tuple[dict[str, Any], bytes]]) -> None:
    _, region = naip_region

    async def fly() -> tuple[str, list[dict[str, Any]]]:
        async with AsyncClient(http_url(naip_server)) as vnps, vnps.stream(region.id) as stream:
            return stream.session_id, [answer async for answer in stream.send_all(frames)]

    session_id, answers = asyncio.run(fly())
    check_answers(answers, session_id, region.id, frames)


def test_refused_streams_raise(naip_region: tuple[Settings, Region]) -> None:
    settings, region = naip_region
    with ServerThread(settings.model_copy(update={"max_sessions": 1})) as running:
        with Client(http_url(running)) as vnps, vnps.stream(region.id):
            with pytest.raises(StreamRefused) as busy, vnps.stream(region.id):
                pass

            async def second() -> None:
                async with AsyncClient(http_url(running)) as avnps, avnps.stream(region.id):
                    pass

            with pytest.raises(StreamRefused) as busy_async:
                asyncio.run(second())
        with Client(http_url(running)) as vnps, pytest.raises(StreamRefused) as unknown, vnps.stream("nope"):
            pass
    for refused in (busy.value, busy_async.value):
        assert refused.code == "busy" and refused.close_code == 1013 and refused.status is None
        assert refused.message is not None and refused.message["type"] == "error" and refused.message["seq"] is None
        assert "already runs 1 sessions (VNPS_MAX_SESSIONS)" in refused.detail
        assert str(refused).startswith("busy: the server refused the stream:")
    assert unknown.value.code == "not_found" and unknown.value.close_code == 1008
    assert isinstance(unknown.value, APIError)


def test_api_key_goes_with_every_request_and_the_stream(naip_region: tuple[Settings, Region]) -> None:
    settings, region = naip_region
    settings = settings.model_copy(update={"auth": True})
    stores = open_stores(settings)
    _, station = stores.keys.create_key("client-gs", "station")
    stores.close()
    with ServerThread(settings) as running:
        base = http_url(running)
        with Client(base, api_key=station) as vnps, vnps.stream(region.id) as stream:
            assert region.id in [r["id"] for r in vnps.regions()]
            assert stream.session_id
            with pytest.raises(APIError) as forbidden:
                vnps.delete_region("nope")  # an operator's call: refused before the region is looked up
        with Client(base) as anonymous:
            with pytest.raises(APIError) as unauthorized:
                anonymous.regions()
            with pytest.raises(StreamRefused) as refused, anonymous.stream(region.id):
                pass
    assert (forbidden.value.status, forbidden.value.code) == (403, "forbidden")
    assert (unauthorized.value.status, unauthorized.value.code) == (401, "unauthorized")
    assert refused.value.code == "unauthorized" and refused.value.close_code == 1008
