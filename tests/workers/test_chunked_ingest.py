"""Ingestion in chunk leases on both backends: two workers share one region's chunks and publish exactly what
one worker publishes (same cells, same vectors, same PCA); a chunk whose worker died is reclaimed where it
stopped and the job finishes with the exact cell count."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from support import NAIP_2012, build_tiny_encoders, enqueue_ingest, make_settings

from app.config import Settings
from app.errors import BadRaster
from app.geo.grid import Grid
from app.geo.raster import read_working_raster
from app.runtime.encoder import Encoders
from app.store import Stores, open_stores
from app.store.models import Job, Region
from workers import chunks as chunks_module
from workers.generation import plan_cells
from workers.runner import Worker

CELL_M, STRIDE_M = 320.0, 160.0


@pytest.fixture(scope="module")
def slow_model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Random encoders heavy enough (~10 ms a cell) that two workers overlap on one region."""
    return build_tiny_encoders(tmp_path_factory.mktemp("slow-models"), width=64, extra_convs=4)


@pytest.fixture(params=("sqlite", "postgresql"))
def settings(request: pytest.FixtureRequest, tmp_path: Path, slow_model_dir: Path) -> Settings:
    """Small chunks (a few encode batches) on either backend."""
    base = make_settings(tmp_path / "data", slow_model_dir, encode_batch=4, ingest_chunk_cells=24,
                         job_heartbeat_s=0.2, worker_poll_s=0.02)
    if request.param == "postgresql":
        return base.model_copy(update={"database_url": request.getfixturevalue("pg_url")})
    return base


@pytest.fixture
def stores(settings: Settings) -> Iterator[Stores]:
    opened = open_stores(settings)
    yield opened
    opened.close()


def published(stores: Stores, region_id: str) -> tuple[list[tuple[int, int]], np.ndarray]:
    """The region's cells (row, col) in row-major order and their stored vectors."""
    cells = stores.regions.cells(region_id)
    return [(c.row, c.col) for c in cells], stores.regions.cell_vectors(region_id, [c.id for c in cells])


def wait_ended(stores: Stores, job_id: str, timeout_s: float = 180.0) -> Job:
    """The job once it has ended."""
    deadline = time.monotonic() + timeout_s
    while (job := stores.jobs.get_job(job_id)).state in ("queued", "running"):
        assert time.monotonic() < deadline, f"job not finished: {job}"
        time.sleep(0.05)
    return job


@pytest.mark.slow
def test_two_workers_share_the_chunks_and_publish_what_one_worker_does(
    settings: Settings, stores: Stores, slow_model_dir: Path
) -> None:
    one = settings.model_copy(update={"ingest_chunk_cells": 10**6})  # the whole region in one chunk
    single_region, single_job = enqueue_ingest(stores, NAIP_2012, "one", cell_size_m=CELL_M, stride_m=STRIDE_M)
    Worker(one, stores, Encoders(slow_model_dir, 1)).run_until(single_job)
    assert stores.jobs.get_job(single_job.id).state == "succeeded"
    assert [(c.start, c.state) for c in stores.chunks.chunks(single_job.id)] == [(0, "done")]

    region_id, job = enqueue_ingest(stores, NAIP_2012, "two", cell_size_m=CELL_M, stride_m=STRIDE_M)
    own = [open_stores(settings) for _ in range(2)]  # each worker on its own connection(s), as another process
    workers = [Worker(settings, s, Encoders(slow_model_dir, 1)) for s in own]
    threads = [w.start_thread() for w in workers]
    try:
        done = wait_ended(stores, job.id)
        chunks = stores.chunks.chunks(job.id)
    finally:
        for w in workers:
            w.stop_event.set()
        for t in threads:
            t.join(30)
        for s in own:
            s.close()
    assert done.state == "succeeded", done.error
    holders = {c.worker_id for c in chunks}
    assert len(chunks) >= 10 and all(c.state == "done" for c in chunks)
    assert holders == {w.worker_id for w in workers}, "both workers should have encoded chunks"
    assert done.worker_id in holders  # the worker of the last chunk published

    cells_1, vectors_1 = published(stores, single_region)
    cells_2, vectors_2 = published(stores, region_id)
    region = stores.regions.get_region(region_id)
    assert region.state == "ready" and region.cells == len(cells_2) == stores.regions.get_region(single_region).cells
    assert cells_2 == cells_1 and len(set(cells_2)) == len(cells_2) > 400
    np.testing.assert_array_equal(vectors_2, vectors_1)  # same batches, same encoder: the same bits
    pca_1, pca_2 = stores.regions.load_pca(single_region), stores.regions.load_pca(region_id)
    np.testing.assert_array_equal(pca_2.components, pca_1.components)
    assert not settings.files.scratch(job.id).exists()  # published: the shared scratch is gone


@pytest.mark.slow
def test_a_dead_workers_chunk_is_reclaimed_and_the_job_has_every_cell(
    settings: Settings, stores: Stores, slow_model_dir: Path
) -> None:
    settings = settings.model_copy(update={"job_timeout_s": 1.0})
    stores.chunks.timeout_s = stores.jobs.timeout_s = 1.0
    region_id, job = enqueue_ingest(stores, NAIP_2012, "dead", cell_size_m=CELL_M, stride_m=STRIDE_M)
    stolen: list[int] = []

    def steal(_job: Job, fraction: float, message: str) -> None:  # a worker that claims a chunk and dies
        if message.startswith("encoded") and not stolen:
            chunk = stores.chunks.claim("host:1:dead", job.id)
            assert chunk is not None
            stores.chunks.beat(chunk, "host:1:dead", 4)  # one batch on disk, then silence
            stolen.append(chunk.index)

    worker = Worker(settings, stores, Encoders(slow_model_dir, 1), on_progress=steal)
    first = worker.run_once()
    assert first is not None and first.id == job.id and first.state == "running"  # handed over: one chunk is out
    deadline = time.monotonic() + 120
    while (current := stores.jobs.get_job(job.id)).state == "running" or current.state == "queued":
        assert time.monotonic() < deadline, current
        if worker.run_once() is None:
            time.sleep(0.1)
    assert current.state == "succeeded", current.error
    assert current.worker_id == worker.worker_id  # it finished the last (reclaimed) chunk and published
    [reclaimed] = [c for c in stores.chunks.chunks(job.id) if c.index == stolen[0]]
    assert reclaimed.attempts == 2 and reclaimed.worker_id == worker.worker_id and reclaimed.state == "done"
    region = stores.regions.get_region(region_id)
    cells, _ = published(stores, region_id)
    assert region.state == "ready" and region.cells == len(cells) == len(set(cells)) == planned_cells(region)


def planned_cells(region: Region) -> int:
    """How many cells the grid rule plans on the region's working raster."""
    rgb, valid, transform, crs = read_working_raster(Path(region.raster_path or ""))
    gsd = transform.a
    grid = Grid(transform, crs, rgb.shape[1], rgb.shape[0], round(CELL_M / gsd), round(STRIDE_M / gsd))
    return len(plan_cells(grid, valid).positions)


@pytest.mark.slow
def test_a_chunk_that_fails_fails_the_job_and_stops_the_other_worker(
    settings: Settings, stores: Stores, slow_model_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    region_id, job = enqueue_ingest(stores, NAIP_2012, "bad", cell_size_m=CELL_M, stride_m=STRIDE_M)
    real = chunks_module.encode_batch_into

    def unreadable_after_100(fh: Any, plan: Any, crops: Any, encoders: Any, start: int, stop: int) -> int:
        if start >= 100:  # a damaged block of the raster
            raise BadRaster("the working raster could not be read at a block")
        return real(fh, plan, crops, encoders, start, stop)

    monkeypatch.setattr(chunks_module, "encode_batch_into", unreadable_after_100)
    helper_stores = open_stores(settings)
    helper = Worker(settings, helper_stores, Encoders(slow_model_dir, 1))
    helped: list[Job | None] = []

    def help_once(_job: Job, fraction: float, message: str) -> None:  # another worker joins mid-encoding
        if message.startswith("encoded") and not helped:
            helped.append(helper.run_once())

    try:
        first = Worker(settings, stores, Encoders(slow_model_dir, 1), on_progress=help_once).run_once()
    finally:
        helper_stores.close()
    assert helped and helped[0] is not None and helped[0].state == "failed"
    assert first is not None and first.state == "failed"  # the preparing worker stopped at its next heartbeat
    failed = stores.jobs.get_job(job.id)
    assert failed.error == "the working raster could not be read at a block"
    region = stores.regions.get_region(region_id)
    assert region.state == "failed" and region.generation == 0 and region.cells == 0
    assert stores.chunks.claim("anyone") is None and not settings.files.scratch(job.id).exists()
