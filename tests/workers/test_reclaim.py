"""A worker process killed mid-job is replaced; a re-ingest swaps generations while the old one serves."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from support import NAIP_2012, VNPS, build_tiny_encoders, enqueue_ingest, ingest, make_settings

from app.config import Settings
from app.geo.grid import Grid
from app.geo.raster import read_working_raster
from app.runtime.encoder import Encoders
from app.store import Stores, open_stores
from workers.ingest import plan_cells
from workers.runner import Worker


@pytest.fixture(scope="module")
def slow_model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Random encoders heavy enough (~10 ms a cell) that an ingestion lasts a few seconds."""
    return build_tiny_encoders(tmp_path_factory.mktemp("slow-models"), width=64, extra_convs=4)


def planned_cells(raster: Path, cell_size_m: float, stride_m: float) -> int:
    """How many cells the grid rule plans on a working raster."""
    rgb, valid, transform, crs = read_working_raster(raster)
    gsd = transform.a
    grid = Grid(transform, crs, rgb.shape[1], rgb.shape[0], round(cell_size_m / gsd), round(stride_m / gsd))
    return len(plan_cells(grid, valid).positions)


def wait_progress(stores: Stores, job_id: str, fraction: float, proc: subprocess.Popen[bytes],
                  timeout_s: float = 90.0) -> float:
    """Block until the job reports `fraction` progress; returns the progress seen."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = stores.jobs.get_job(job_id)
        if job.progress >= fraction:
            return job.progress
        assert job.state in ("queued", "running"), job.error
        assert proc.poll() is None, "the worker exited early"
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} never reached {fraction:.0%}")


@pytest.mark.slow
def test_killed_worker_process_job_is_reclaimed_and_finished(tmp_path: Path, slow_model_dir: Path) -> None:
    settings = make_settings(tmp_path / "data", slow_model_dir, job_timeout_s=2.0, encode_batch=4)
    stores = open_stores(settings)
    region_id, job = enqueue_ingest(stores, NAIP_2012, "naip", cell_size_m=320, stride_m=160)
    env = os.environ | {"VNPS_DATA_DIR": str(settings.data_dir), "VNPS_MODEL_DIR": str(slow_model_dir),
                        "VNPS_ENCODE_BATCH": "4", "VNPS_JOB_TIMEOUT_S": "2", "VNPS_ORT_THREADS": "1",
                        "VNPS_JOB_HEARTBEAT_S": "0.2"}  # fine-grained progress, so the kill lands mid-encoding
    proc = subprocess.Popen([str(VNPS), "worker"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        seen = wait_progress(stores, job.id, 0.3, proc)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    dead = stores.jobs.get_job(job.id)
    assert dead.state == "running" and dead.attempts == 1 and 0.3 <= seen < 0.9, (dead, seen)
    assert stores.regions.get_region(region_id).state == "ingesting"

    messages: list[str] = []
    worker = Worker(settings, stores, Encoders(slow_model_dir, 1), on_progress=lambda j, f, m: messages.append(m))
    deadline = time.monotonic() + 10
    while (done := worker.run_once()) is None:  # not claimable until its heartbeat is 2 s old
        assert time.monotonic() < deadline, "the dead worker's job was never reclaimed"
        time.sleep(0.1)
    # the dead worker's chunk is reclaimed (its job too when both leases went stale in the same poll)
    assert done.id == job.id and done.state == "succeeded" and done.attempts in (1, 2), done
    assert [c.attempts for c in stores.chunks.chunks(job.id)] == [2] and done.worker_id == worker.worker_id
    region = stores.regions.get_region(region_id)
    assert region.state == "ready" and region.generation == 1
    assert region.cell_size_m == 320.0 and region.stride_m == 160.0
    planned = planned_cells(Path(region.raster_path or ""), 320.0, 160.0)
    assert region.cells == planned > 400
    with stores.db.read() as c:
        rows = c.execute("SELECT cell_row, cell_col FROM cells WHERE region_id = ?", (region_id,)).fetchall()
        vectors = c.execute("SELECT COUNT(*) FROM cell_vectors WHERE part = ?", (f"{region_id}/1",)).fetchone()[0]
    assert len(rows) == len({tuple(r) for r in rows}) == planned, "duplicate (row, col) cells"
    assert vectors == planned
    # the second attempt resumed the first one's encoded cells instead of starting over
    first = next(m for m in messages if m.startswith("encoded "))
    resumed_from = int(first.split()[1].split("/")[0])
    assert resumed_from > 0.2 * planned, first
    assert not (settings.files.scratch(job.id)).exists()
    stores.close()


def test_reingest_replaces_a_ready_region_atomically(small_geotiff: Path, settings: Settings, stores: Stores,
                                                     encoders: Encoders) -> None:
    region, job = ingest(stores, settings, encoders, small_geotiff, cell_size_m=64, stride_m=32)
    assert job.state == "succeeded" and region.cells == 49
    old_ids = {c.id for c in stores.regions.cells(region.id)}
    old_raster = Path(region.raster_path or "")
    job2 = stores.jobs.enqueue("ingest", region.id, {"source": str(small_geotiff), "generation": 2,
                                                     "cell_size_m": 64, "stride_m": 16})
    reader = open_stores(settings)  # a separate connection, as the API process would have
    during: list[tuple[float, str, int, bool, bool, bool]] = []
    probe = np.random.default_rng(0).normal(size=128).astype(np.float32)

    def look(_: object, fraction: float, message: str) -> None:
        r = reader.regions.get_region(region.id)
        cells = {c.id for c in reader.regions.cells(region.id)}
        hits = {h.cell.id for h in reader.regions.search(region.id, r.generation, probe, k=3)}
        during.append((fraction, r.state, r.generation, cells == old_ids, hits <= old_ids, old_raster.exists()))

    worker = Worker(settings, stores, encoders, on_progress=look)
    assert worker.run_once().state == "succeeded"  # type: ignore[union-attr]
    before_switch = [d for d in during if d[0] < 1.0]  # encoding and writing the new vectors
    assert len(before_switch) >= 5 and max(d[0] for d in before_switch) > 0.9
    assert all(d[1:] == ("ready", 1, True, True, True) for d in before_switch), during
    assert during[-1][:3] == (1.0, "ready", 2) and not during[-1][3]
    after = reader.regions.get_region(region.id)
    assert after.generation == 2 and after.cells == 13 * 13 and after.state == "ready"
    assert after.stride_m == 16.0 and stores.jobs.get_job(job2.id).attempts == 1
    with stores.db.read() as c:
        gens = [r[0] for r in c.execute("SELECT DISTINCT generation FROM cells WHERE region_id = ?", (region.id,))]
        parts = [r[0] for r in c.execute("SELECT DISTINCT part FROM cell_vectors")]
        pcas = [r[0] for r in c.execute("SELECT generation FROM region_pca WHERE region_id = ?", (region.id,))]
    assert gens == [2] and parts == [f"{region.id}/2"] and pcas == [2]
    assert not old_raster.exists() and Path(after.raster_path or "").name == "g2.tif"
    assert not {c.id for c in reader.regions.cells(region.id)} & old_ids
    reader.close()
