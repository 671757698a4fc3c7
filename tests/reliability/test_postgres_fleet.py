"""Two API processes and two `vnps worker` processes on one PostgreSQL: an upload on one API is ingested by
both workers at once (its cells in chunk leases), the other API shows the job in its feed and serves one-shot
fixes from the region; a worker killed (-9) mid-chunk is replaced by the other, which reclaims its chunk and
finishes with the exact cell count; a stream on one API shows in the other's live feed and session list."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import httpx
import pytest
from api.test_localize import frame_jpeg
from support import NAIP_2012, REPO, make_settings
from websockets.sync.client import connect as ws_connect

from app.client import Client
from app.client.stream import frame_header
from app.config import Settings
from app.geo.grid import Grid
from app.geo.raster import read_working_raster
from app.processes import stop_process
from app.store import Stores, open_stores
from reliability.servers import ServerProcess
from workers.ingest import plan_cells

CELL_M, STRIDE_M = 320.0, 160.0


def planned_cells(raster: Path) -> int:
    """How many cells the grid rule plans on the working raster."""
    rgb, valid, transform, crs = read_working_raster(raster)
    gsd = transform.a
    grid = Grid(transform, crs, rgb.shape[1], rgb.shape[0], round(CELL_M / gsd), round(STRIDE_M / gsd))
    return len(plan_cells(grid, valid).positions)


@contextmanager
def closing_stores(settings: Settings) -> Iterator[Stores]:
    """The test's own connection to the shared database."""
    stores = open_stores(settings)
    try:
        yield stores
    finally:
        stores.close()


@contextmanager
def worker_process(settings: Settings, log: Path) -> Iterator[subprocess.Popen[bytes]]:
    """`vnps worker` on the settings' database, fine-grained heartbeats and a 2 s lease."""
    env = os.environ | {"PYTHONPATH": str(REPO), "VNPS_DATA_DIR": str(settings.data_dir),
                        "VNPS_MODEL_DIR": str(settings.model_dir), "VNPS_DATABASE_URL": settings.database_url,
                        "VNPS_ORT_THREADS": "1", "VNPS_ENCODE_BATCH": "4", "VNPS_JOB_TIMEOUT_S": "2",
                        "VNPS_JOB_HEARTBEAT_S": "0.2", "VNPS_WORKER_POLL_S": "0.1",
                        "VNPS_INGEST_CHUNK_CELLS": "24"}
    with log.open("wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "app.cli", "worker"], cwd=REPO, env=env, stdout=out,
                                stderr=subprocess.STDOUT)
    try:
        yield proc
    finally:
        stop_process(proc)


def feed_job_events(ws_url: str, job_id: str, timeout_s: float) -> list[dict[str, object]]:
    """The `job` events of one job that a process's live feed sends within `timeout_s` (until it ends)."""
    seen: list[dict[str, object]] = []
    deadline = time.monotonic() + timeout_s
    with ws_connect(f"{ws_url}/v1/events", open_timeout=10) as ws:
        while time.monotonic() < deadline:
            try:
                message = json.loads(ws.recv(timeout=max(0.1, deadline - time.monotonic())))
            except TimeoutError:
                break
            job = message.get("job") if message.get("type") == "job" else None
            if isinstance(job, dict) and job.get("id") == job_id:
                seen.append(job)
                if job.get("state") in ("succeeded", "failed"):
                    break
    return seen


class FeedRecorder:
    """Every message of one process's live feed, read on a thread, from its `hello` until the end of the block."""

    def __init__(self, ws_url: str) -> None:
        self.url = f"{ws_url}/v1/events"
        self.messages: list[dict[str, object]] = []
        self.ready, self.stop = threading.Event(), threading.Event()
        self.thread = threading.Thread(target=self._read, daemon=True)

    def _read(self) -> None:
        with ws_connect(self.url, open_timeout=10) as ws:
            while not self.stop.is_set():
                try:
                    message = json.loads(ws.recv(timeout=0.2))
                except TimeoutError:
                    continue
                self.messages.append(message)
                if message.get("type") == "hello":
                    self.ready.set()

    def wait_for(self, kind: str, session_id: str, timeout_s: float = 15.0) -> None:
        """Block until a `kind` event of the session arrives."""
        deadline = time.monotonic() + timeout_s
        while not any(m.get("type") == kind and m.get("session_id") == session_id for m in self.messages):
            assert time.monotonic() < deadline, f"no {kind} of {session_id} in the feed: {self.messages[-5:]}"
            time.sleep(0.05)

    def __enter__(self) -> FeedRecorder:
        self.thread.start()
        assert self.ready.wait(15), "the feed sent no hello"
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(5)


@pytest.mark.slow
def test_two_apis_and_two_workers_share_one_postgresql(tmp_path: Path, pg_url: str, model_dir: Path) -> None:
    settings = make_settings(tmp_path / "data", model_dir, database_url=pg_url)
    settings.data_dir.mkdir(parents=True)
    env = {"VNPS_DATABASE_URL": pg_url}
    with ExitStack() as stack:
        api_a = stack.enter_context(ServerProcess(settings, tmp_path / "api-a.log", **env))
        api_b = stack.enter_context(ServerProcess(settings, tmp_path / "api-b.log", **env))
        workers = [stack.enter_context(worker_process(settings, tmp_path / f"worker-{i}.log")) for i in range(2)]
        for api in (api_a, api_b):  # both migrated (once, under the advisory lock) and answering from PostgreSQL
            ready = httpx.get(f"{api.url}/readyz", timeout=60).json()
            assert ready["checks"]["database"] == "ok" and ready["checks"]["migrations"] == "ok", ready
        with NAIP_2012.open("rb") as fh:
            r = httpx.post(f"{api_a.url}/v1/regions", files={"file": ("naip.tif", fh, "image/tiff")},
                           data={"name": "fleet", "cell_size_m": CELL_M, "stride_m": STRIDE_M}, timeout=60)
        assert r.status_code == 202, r.text
        region_id, job_id = r.json()["region"]["id"], r.json()["job"]["id"]

        stores = stack.enter_context(closing_stores(settings))
        deadline = time.monotonic() + 120
        while True:  # both workers encode chunks of the one job at once
            job = stores.jobs.get_job(job_id)
            assert job.state in ("queued", "running") and time.monotonic() < deadline, job
            running = [c for c in stores.chunks.chunks(job_id) if c.state == "running"]
            busy = [p for p in workers if any(f":{p.pid}:" in (c.worker_id or "") for c in running)]
            if job.progress >= 0.3 and len(busy) == 2:
                [victim] = [p for p in workers if f":{p.pid}:" in (job.worker_id or "")]  # it prepared the job
                victim.send_signal(signal.SIGSTOP)  # frozen, it can neither finish nor take a chunk
                cut = [c.index for c in stores.chunks.chunks(job_id)
                       if c.state == "running" and f":{victim.pid}:" in (c.worker_id or "")]
                if cut:  # killed while it holds a chunk
                    break
                victim.send_signal(signal.SIGCONT)  # between two chunks: let it take the next one
            time.sleep(0.02)
        [survivor] = [p for p in workers if p is not victim]
        victim.send_signal(signal.SIGKILL)
        victim.wait(10)
        assert victim.returncode == -signal.SIGKILL
        feed = feed_job_events(api_b.ws_url, job_id, timeout_s=10)  # the other API's feed shows the unfinished job
        assert feed and feed[0]["state"] == "running" and feed[0]["region_id"] == region_id, feed

        deadline = time.monotonic() + 180
        while (job := stores.jobs.get_job(job_id)).state in ("queued", "running"):
            assert time.monotonic() < deadline, f"job not finished: {job}"
            assert survivor.poll() is None, "the surviving worker exited"
            time.sleep(0.1)
        # the survivor's chunk heartbeats kept the job alive (1 attempt); it is claimed again (2) only when the
        # killed worker's chunk and the job went stale in the same poll
        assert job.state == "succeeded" and job.attempts in (1, 2), job
        assert job.worker_id is not None and f":{survivor.pid}:" in job.worker_id  # it finished the last chunk
        chunks = {c.index: c for c in stores.chunks.chunks(job_id)}
        assert cut and all(chunks[i].attempts == 2 and f":{survivor.pid}:" in (chunks[i].worker_id or "") for i in cut)
        assert all(c.state == "done" for c in chunks.values()) and len(chunks) > 10

        region = httpx.get(f"{api_b.url}/v1/regions/{region_id}", timeout=30).json()
        planned = planned_cells(Path(stores.regions.get_region(region_id).raster_path or ""))
        assert region["state"] == "ready" and region["cells"] == planned > 400
        with stores.db.read() as c:
            rows = c.execute("SELECT cell_row, cell_col FROM cells WHERE region_id = %s", (region_id,)).fetchall()
        assert len(rows) == len(set(rows)) == planned, "cells lost or written twice"

        jpeg = frame_jpeg(488000.0, 5207500.0, 30.0, 420.0)
        fix = httpx.post(f"{api_b.url}/v1/localize", files={"image": ("f.jpg", jpeg, "image/jpeg")},
                         data={"region_id": region_id, "altitude_m": 420, "heading_deg": 30}, timeout=120)
        assert fix.status_code == 200, fix.text
        body = fix.json()
        assert body["region_id"] == region_id and body["status"] in ("ok", "ambiguous", "no_match")
        assert body["candidates"], "no candidates retrieved from the region's vectors"
        if body["status"] == "ok":
            assert abs(body["x"] - 488000.0) < 150 and abs(body["y"] - 5207500.0) < 150, body

        # a stream on one API process shows in the other's live feed (LISTEN/NOTIFY)
        with FeedRecorder(api_b.ws_url) as feed_b, Client(api_a.url) as client:
            with client.stream(region_id) as stream:
                for seq in range(2):
                    answer = stream.send(frame_header(seq, 0.5 * seq, altitude_m=420, heading_deg=30), jpeg)
                    assert answer["type"] == "fix", answer
                session_id = stream.session_id
                # the other process lists the session (the shared registry), with the process that holds it
                listed = httpx.get(f"{api_b.url}/v1/sessions", timeout=30).json()
                [remote] = [s for s in listed if s["id"] == session_id]
                assert remote["live"] is True and remote["region_id"] == region_id, remote
                assert remote["instance"] and f":{api_a.pid}:" in remote["instance"], remote
            feed_b.wait_for("session_closed", session_id)
        kinds = [m["type"] for m in feed_b.messages if m.get("session_id") == session_id]
        assert kinds[0] == "session_open" and kinds.count("fix") == 2 and kinds[-1] == "session_closed", kinds
        [ended] = [s for s in httpx.get(f"{api_b.url}/v1/sessions", timeout=30).json() if s["id"] == session_id]
        assert ended["live"] is False and ended["frames"] == 2, ended
        assert api_a.alive() and api_b.alive()
