"""The durable job queue: claim order, exclusive claims across connections, leases, reclaim, give-up."""

from __future__ import annotations

import threading
import time

import pytest

from app.config import Settings
from app.store import Stores, open_stores
from app.store.jobs import LeaseLost
from store.backends import run_sql


def age_heartbeat(stores: Stores, job_id: str, seconds: float) -> None:
    """Pretend the job's last heartbeat was `seconds` ago."""
    run_sql(stores, "UPDATE jobs SET heartbeat_at = ? WHERE id = ?", time.time() - seconds, job_id)


def test_claim_takes_oldest_queued_first(stores: Stores) -> None:
    ids = [stores.jobs.enqueue("ingest", None, {"n": i}).id for i in range(4)]
    claimed = [stores.jobs.claim("w1") for _ in range(4)]
    assert [j.id for j in claimed if j] == ids
    assert all(j is not None and j.state == "running" and j.attempts == 1 and j.worker_id == "w1" for j in claimed)
    assert stores.jobs.claim("w1") is None


def test_two_workers_never_get_the_same_job(settings: Settings) -> None:
    setup = open_stores(settings)
    job_ids = {setup.jobs.enqueue("ingest", None, {"n": i}).id for i in range(60)}
    setup.close()
    claims: dict[str, list[str]] = {}
    barrier = threading.Barrier(4)

    def work(name: str) -> None:
        own = open_stores(settings)  # its own connection(s), as another process would have
        mine = claims.setdefault(name, [])
        barrier.wait()
        while (job := own.jobs.claim(name)) is not None:
            mine.append(job.id)
            own.jobs.finish(job.id, name)
        own.close()

    threads = [threading.Thread(target=work, args=(f"w{i}",)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    every = [j for ids in claims.values() for j in ids]
    assert len(every) == 60 and set(every) == job_ids, "a job was claimed twice or lost"
    check = open_stores(settings)
    jobs = check.jobs.list_jobs()
    assert all(j.state == "succeeded" and j.attempts == 1 for j in jobs)
    check.close()


def test_stale_job_is_reclaimed_and_old_holder_loses_its_lease(stores: Stores) -> None:
    stores.jobs.timeout_s = 2.0
    job = stores.jobs.enqueue("ingest", None, {})
    assert stores.jobs.claim("w1") is not None
    stores.jobs.heartbeat(job.id, "w1", 0.4, "encoding")
    assert stores.jobs.claim("w2") is None  # w1 is alive
    age_heartbeat(stores, job.id, 3.0)
    taken = stores.jobs.claim("w2")
    assert taken is not None and taken.id == job.id and taken.worker_id == "w2" and taken.attempts == 2
    assert taken.progress == pytest.approx(0.4)
    with pytest.raises(LeaseLost):
        stores.jobs.heartbeat(job.id, "w1", 0.5)
    with pytest.raises(LeaseLost):
        stores.jobs.finish(job.id, "w1")
    stores.jobs.heartbeat(job.id, "w2", 0.6)
    stores.jobs.finish(job.id, "w2")
    done = stores.jobs.get_job(job.id)
    assert done.state == "succeeded" and done.progress == 1.0 and done.attempts == 2


def test_job_fails_after_max_attempts(stores: Stores) -> None:
    stores.jobs.timeout_s, stores.jobs.max_attempts = 1.0, 3
    job = stores.jobs.enqueue("ingest", None, {})
    for attempt in (1, 2, 3):
        claimed = stores.jobs.claim(f"w{attempt}")
        assert claimed is not None and claimed.attempts == attempt
        age_heartbeat(stores, job.id, 5.0)
    assert stores.jobs.claim("w4") is None
    failed = stores.jobs.get_job(job.id)
    assert failed.state == "failed" and failed.attempts == 3
    assert "3 times" in (failed.error or "")


def test_fail_with_retry_requeues_until_attempts_run_out(stores: Stores) -> None:
    stores.jobs.max_attempts = 2
    job = stores.jobs.enqueue("ingest", None, {})
    stores.jobs.claim("w1")
    stores.jobs.fail(job.id, "w1", "flaky", retry=True)
    assert stores.jobs.get_job(job.id).state == "queued"
    stores.jobs.claim("w1")
    stores.jobs.fail(job.id, "w1", "flaky again", retry=True)
    final = stores.jobs.get_job(job.id)
    assert final.state == "failed" and final.error == "flaky again" and final.attempts == 2


def test_claim_by_kind_skips_jobs_this_worker_cannot_run(stores: Stores) -> None:
    adapt = stores.jobs.enqueue("adapt", None, {})
    ingest = stores.jobs.enqueue("ingest", None, {})
    got = stores.jobs.claim("plain", ("ingest",))
    assert got is not None and got.id == ingest.id
    assert stores.jobs.claim("plain", ("ingest",)) is None
    assert stores.jobs.get_job(adapt.id).state == "queued"
    capable = stores.jobs.claim("trainer", ("ingest", "adapt"))
    assert capable is not None and capable.id == adapt.id


def test_finished_job_keeps_its_result_and_active_lists_unfinished_ones(stores: Stores) -> None:
    region = stores.regions.create_region("r", {})
    first = stores.jobs.enqueue("adapt", region.id, {"steps": 3})
    second = stores.jobs.enqueue("ingest", region.id, {})
    assert {j.id for j in stores.jobs.active(region.id)} == {first.id, second.id}
    claimed = stores.jobs.claim("w")
    assert claimed is not None and claimed.id == first.id and claimed.result is None
    stores.jobs.finish(first.id, "w", {"applied": True, "before": {"recall_at_1": 0.5}})
    done = stores.jobs.get_job(first.id)
    assert done.state == "succeeded" and done.result == {"applied": True, "before": {"recall_at_1": 0.5}}
    assert [j.id for j in stores.jobs.active(region.id)] == [second.id]


def test_only_a_job_no_worker_started_can_be_cancelled(stores: Stores) -> None:
    from app.errors import Conflict

    fresh = stores.jobs.enqueue("ingest", None, {})
    ran = stores.jobs.enqueue("ingest", None, {})
    stores.jobs.cancel(fresh.id)
    claimed = stores.jobs.claim("w")
    assert claimed is not None and claimed.id == ran.id
    age_heartbeat(stores, ran.id, 3600)
    assert stores.jobs.claim("w2", ("adapt",)) is None  # the reclaim puts it back in the queue
    assert stores.jobs.get_job(ran.id).state == "queued"
    with pytest.raises(Conflict, match="queued again"):
        stores.jobs.cancel(ran.id)
