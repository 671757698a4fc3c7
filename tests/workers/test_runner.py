"""The job runner: a worker that loses its lease stops without touching the region; errors are recorded."""

from __future__ import annotations

import time
from pathlib import Path

from support import enqueue_ingest

from app.config import Settings
from app.runtime.encoder import Encoders
from app.store import Stores
from app.store.models import Job
from workers.runner import HANDLERS, Worker


def test_worker_that_loses_its_lease_stops_and_the_next_one_finishes(
    small_geotiff: Path, settings: Settings, stores: Stores, encoders: Encoders
) -> None:
    settings = settings.model_copy(update={"job_heartbeat_s": 0.001, "encode_batch": 4})
    region_id, job = enqueue_ingest(stores, small_geotiff, cell_size_m=64, stride_m=32)
    taken: list[str] = []

    def steal(j: Job, fraction: float, message: str) -> None:
        if message.startswith("encoded") and not taken:  # another worker reclaims the job mid-encoding
            with stores.db.tx() as c:
                c.execute("UPDATE jobs SET heartbeat_at = ? WHERE id = ?", (time.time() - 120, j.id))
            thief = stores.jobs.claim("thief")
            assert thief is not None and thief.id == j.id
            taken.append(thief.worker_id or "")

    first = Worker(settings, stores, encoders, on_progress=steal)
    after = first.run_once()
    assert taken == ["thief"]
    assert after is not None and after.state == "running" and after.worker_id == "thief" and after.error is None
    assert after.progress < 0.9  # it stopped at its next heartbeat, long before publishing
    region = stores.regions.get_region(region_id)
    assert region.generation == 0 and region.cells == 0 and region.state == "ingesting"
    with stores.db.tx() as c:  # the thief dies too; a third worker picks the job up
        c.execute("UPDATE jobs SET heartbeat_at = ? WHERE id = ?", (time.time() - 120, job.id))
    done = Worker(settings, stores, encoders).run_once()
    assert done is not None and done.state == "succeeded" and done.attempts == 3
    region = stores.regions.get_region(region_id)
    assert region.state == "ready" and region.cells == 49


def test_unexpected_exception_is_recorded_as_an_internal_error(settings: Settings, stores: Stores,
                                                               encoders: Encoders) -> None:
    def broken(*_: object) -> None:
        raise ZeroDivisionError("division by zero")

    HANDLERS["broken"] = broken
    try:
        region = stores.regions.create_region("r", {})
        job = stores.jobs.enqueue("broken", region.id, {})
        done = Worker(settings, stores, encoders, kinds=("broken",)).run_once()
    finally:
        del HANDLERS["broken"]
    assert done is not None and done.id == job.id and done.state == "failed"
    assert done.error == "internal error: ZeroDivisionError: division by zero"
    failed = stores.regions.get_region(region.id)
    assert failed.state == "failed" and failed.error == done.error
    assert Worker(settings, stores, encoders).run_once() is None


def test_deleting_a_region_mid_ingestion_stops_its_job(small_geotiff: Path, settings: Settings, stores: Stores,
                                                       encoders: Encoders) -> None:
    settings = settings.model_copy(update={"job_heartbeat_s": 0.001, "encode_batch": 4})
    region_id, job = enqueue_ingest(stores, small_geotiff, cell_size_m=64, stride_m=32)
    deleted: list[float] = []

    def delete(_: Job, fraction: float, message: str) -> None:
        if message.startswith("encoded") and not deleted:
            stores.regions.delete_region(region_id)  # what DELETE /v1/regions/{id} does in the store
            deleted.append(fraction)

    outcome = Worker(settings, stores, encoders, on_progress=delete).run_once()
    assert deleted and outcome is not None and outcome.id == job.id  # the worker stopped without raising
    assert stores.regions.list_regions() == [] and stores.jobs.list_jobs() == []
    with stores.db.read() as c:
        assert c.execute("SELECT COUNT(*) FROM cells").fetchone()[0] == 0
    assert Worker(settings, stores, encoders).run_once() is None
