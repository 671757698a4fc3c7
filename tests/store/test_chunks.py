"""Chunk leases of a job on both backends: one split, exclusive claims across connections, heartbeats that keep
the job alive, reclaim of a dead worker's chunk (resuming at its last cell), exactly one last finisher, and a
failed chunk or a deleted region stopping the others."""

from __future__ import annotations

import threading
import time

import pytest

from app.config import Settings
from app.store import Stores, open_stores
from app.store.interfaces import LeaseLost
from app.store.models import Job
from store.backends import run_sql


def running_job(stores: Stores, worker: str = "w1") -> Job:
    """An ingestion job of a fresh region, claimed by `worker`."""
    region = stores.regions.create_region("r", {})
    stores.jobs.enqueue("ingest", region.id, {"generation": 1})
    job = stores.jobs.claim(worker)
    assert job is not None
    return job


def test_split_is_made_once_by_the_holder(stores: Stores) -> None:
    job = running_job(stores)
    with pytest.raises(LeaseLost):
        stores.chunks.split(job.id, "w2", 10, 4)
    chunks = stores.chunks.split(job.id, "w1", 10, 4)
    assert [(c.index, c.start, c.stop, c.state) for c in chunks] == [
        (0, 0, 4, "queued"), (1, 4, 8, "queued"), (2, 8, 10, "queued")]
    claimed = stores.chunks.claim("w1", job.id)
    assert claimed is not None and claimed.index == 0 and claimed.attempts == 1
    again = stores.chunks.split(job.id, "w1", 10, 4)  # a resumed job keeps its chunks and their state
    assert [c.state for c in again] == ["running", "queued", "queued"]
    fresh = stores.chunks.split(job.id, "w1", 10, 5, reset=True)  # its files were made again: so are its chunks
    assert [(c.start, c.stop, c.state, c.attempts) for c in fresh] == [(0, 5, "queued", 0), (5, 10, "queued", 0)]


def test_two_workers_never_get_the_same_chunk(settings: Settings, stores: Stores) -> None:
    job = running_job(stores)
    stores.chunks.split(job.id, "w1", 300, 5)
    claims: dict[str, list[int]] = {}
    barrier = threading.Barrier(3)

    def work(name: str) -> None:
        own = open_stores(settings)  # its own connection(s), as another process has
        mine = claims.setdefault(name, [])
        barrier.wait()
        while (chunk := own.chunks.claim(name)) is not None:
            mine.append(chunk.index)
        own.close()

    threads = [threading.Thread(target=work, args=(f"w{i}",)) for i in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    taken = [i for mine in claims.values() for i in mine]
    assert sorted(taken) == list(range(60)) and len(set(taken)) == 60


def test_beats_keep_the_job_alive_and_report_progress(stores: Stores) -> None:
    job = running_job(stores)
    stores.chunks.split(job.id, "w1", 10, 4)
    a = stores.chunks.claim("w1")
    b = stores.chunks.claim("w2")
    assert a is not None and b is not None and (a.index, b.index) == (0, 1)
    run_sql(stores, "UPDATE jobs SET heartbeat_at = ? WHERE id = ?", time.time() - 3600, job.id)
    assert stores.chunks.beat(a, "w1", 4, span=(0.1, 0.9)) == 4
    assert stores.chunks.beat(b, "w2", 2, span=(0.1, 0.9)) == 6
    after = stores.jobs.get_job(job.id)
    assert after.heartbeat_at is not None and after.heartbeat_at > time.time() - 60
    assert after.progress == pytest.approx(0.1 + 0.8 * 6 / 10) and after.message == "encoded 6/10 cells"
    assert stores.jobs.reap_stale() == [] and stores.jobs.get_job(job.id).state == "running"
    with pytest.raises(LeaseLost):
        stores.chunks.beat(a, "w2", 4)  # not w2's chunk


def test_a_dead_workers_chunk_is_reclaimed_where_it_stopped(stores: Stores) -> None:
    job = running_job(stores)
    stores.chunks.split(job.id, "w1", 8, 4)
    dead = stores.chunks.claim("w-dead")
    assert dead is not None
    stores.chunks.beat(dead, "w-dead", 3)
    run_sql(stores, "UPDATE job_chunks SET heartbeat_at = ? WHERE idx = 0", time.time() - 3600)
    assert stores.chunks.reap_stale() == []
    again = stores.chunks.claim("w2")
    assert again is not None and again.index == 0 and again.done == 3 and again.attempts == 2
    with pytest.raises(LeaseLost):
        stores.chunks.beat(dead, "w-dead", 4)  # the dead worker, had it come back, must stop
    with pytest.raises(LeaseLost):
        stores.chunks.finish(dead, "w-dead")


def test_a_worker_that_stops_gives_its_chunks_back(stores: Stores) -> None:
    job = running_job(stores)
    stores.chunks.split(job.id, "w1", 12, 4)
    mine = [stores.chunks.claim("w1"), stores.chunks.claim("w1")]
    other = stores.chunks.claim("w2")
    assert mine[0] is not None and other is not None
    stores.chunks.beat(mine[0], "w1", 4)
    assert stores.chunks.release(job.id, "w1") == 2
    states = {c.index: (c.state, c.worker_id, c.done) for c in stores.chunks.chunks(job.id)}
    assert states == {0: ("queued", None, 4), 1: ("queued", None, 0), 2: ("running", "w2", 0)}
    again = stores.chunks.claim("w3")
    assert again is not None and again.index == 0 and again.done == 4


def test_a_chunk_out_of_attempts_fails_its_job(stores: Stores) -> None:
    job = running_job(stores)
    stores.chunks.split(job.id, "w1", 4, 4)
    for attempt in range(stores.chunks.max_attempts):
        chunk = stores.chunks.claim(f"w{attempt}")
        assert chunk is not None and chunk.attempts == attempt + 1
        run_sql(stores, "UPDATE job_chunks SET heartbeat_at = ?", time.time() - 3600)
        given_up = stores.chunks.reap_stale()
    assert given_up == [job.id]
    failed = stores.jobs.get_job(job.id)
    assert failed.state == "failed" and "stopped responding 3 times" in (failed.error or "")
    assert stores.chunks.claim("w9") is None and [c.state for c in stores.chunks.chunks(job.id)] == ["failed"]


def test_exactly_one_finisher_is_last_and_takes_the_job(settings: Settings, stores: Stores) -> None:
    job = running_job(stores)
    stores.chunks.split(job.id, "w1", 40, 1)
    names = [f"w{i}" for i in range(4)]
    held = {name: [c for _ in range(10) if (c := stores.chunks.claim(name)) is not None] for name in names}
    assert not stores.chunks.all_done(job.id)
    last: list[str] = []
    barrier = threading.Barrier(len(names))

    def finish_all(name: str) -> None:
        own = open_stores(settings)
        barrier.wait()
        for chunk in held[name]:
            if own.chunks.finish(chunk, name):
                last.append(name)
        own.close()

    threads = [threading.Thread(target=finish_all, args=(n,)) for n in names]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert len(last) == 1 and stores.chunks.all_done(job.id)
    assert stores.jobs.get_job(job.id).worker_id == last[0]  # the last finisher publishes, under the job's lease
    stores.jobs.finish(job.id, last[0])
    assert stores.jobs.get_job(job.id).state == "succeeded"


def test_a_failed_chunk_stops_the_others(stores: Stores) -> None:
    job = running_job(stores)
    stores.chunks.split(job.id, "w1", 8, 4)
    a, b = stores.chunks.claim("w1"), stores.chunks.claim("w2")
    assert a is not None and b is not None
    with pytest.raises(LeaseLost):
        stores.chunks.fail(job.id, "w3", "holds nothing")
    stores.chunks.fail(job.id, "w2", "bad block")
    assert stores.jobs.get_job(job.id).state == "failed" and stores.jobs.get_job(job.id).error == "bad block"
    with pytest.raises(LeaseLost):
        stores.chunks.beat(b, "w2", 1)
    with pytest.raises(LeaseLost):
        stores.chunks.finish(b, "w2")


def test_deleting_the_region_ends_its_chunks(stores: Stores) -> None:
    job = running_job(stores)
    stores.chunks.split(job.id, "w1", 8, 4)
    chunk = stores.chunks.claim("w2")
    assert chunk is not None and job.region_id is not None
    stores.regions.delete_region(job.region_id)
    assert stores.chunks.chunks(job.id) == []
    with pytest.raises(LeaseLost):
        stores.chunks.beat(chunk, "w2", 1)
    with pytest.raises(LeaseLost):
        stores.chunks.finish(chunk, "w2")
