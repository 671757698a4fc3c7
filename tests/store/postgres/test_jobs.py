"""The PostgreSQL job queue: a claim skips jobs another transaction has locked instead of waiting, and two
processes queueing a generation of one region at once get one after the other."""

from __future__ import annotations

import threading
import time

import pytest

from app.config import Settings
from app.errors import Conflict
from app.store import Stores, open_stores
from app.store.postgres.database import connect


def test_a_claim_skips_a_job_locked_by_another_claim(stores: Stores, pg_url: str) -> None:
    first = stores.jobs.enqueue("ingest", None, {"n": 1})
    second = stores.jobs.enqueue("ingest", None, {"n": 2})
    with connect(pg_url) as other, other.transaction():  # another worker, in the middle of claiming `first`
        other.execute("SELECT id FROM jobs WHERE id = %s FOR UPDATE", (first.id,))
        started = time.monotonic()
        got = stores.jobs.claim("w2")
        assert time.monotonic() - started < 2.0  # not waiting for the other transaction
        assert got is not None and got.id == second.id
    again = stores.jobs.claim("w3")
    assert again is not None and again.id == first.id
    assert stores.jobs.claim("w4") is None


def test_generations_queued_at_once_for_one_region_are_serialised(stores: Stores, settings: Settings) -> None:
    region = stores.regions.create_region("r", {}).id
    barrier = threading.Barrier(4)
    outcomes: list[object] = []

    def queue() -> None:
        own = open_stores(settings)
        try:
            barrier.wait(timeout=10)
            outcomes.append(own.jobs.enqueue_generation("ingest", region, {}))
        except Conflict as exc:
            outcomes.append(exc)
        finally:
            own.close()

    threads = [threading.Thread(target=queue) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    jobs = stores.jobs.list_jobs(region)
    assert len(outcomes) == 4 and len(jobs) == 1  # one queued, three refused: never two at once
    assert sum(isinstance(o, Conflict) for o in outcomes) == 3
    assert jobs[0].params["generation"] == 1


def test_reclaim_in_two_processes_requeues_a_stale_job_once(stores: Stores, settings: Settings) -> None:
    stores.jobs.timeout_s = 1.0
    job = stores.jobs.enqueue("ingest", None, {})
    assert stores.jobs.claim("dead") is not None
    with stores.db.tx() as c:
        c.execute("UPDATE jobs SET heartbeat_at = %s WHERE id = %s", (time.time() - 5, job.id))
    others = [open_stores(settings) for _ in range(2)]
    try:
        for other in others:
            other.jobs.timeout_s = 1.0
        claims = [other.jobs.claim(f"w{i}") for i, other in enumerate(others)]
    finally:
        for other in others:
            other.close()
    assert [c.id for c in claims if c is not None] == [job.id]
    assert stores.jobs.get_job(job.id).attempts == 2


@pytest.mark.parametrize("kinds", [None, ("adapt",)])
def test_claim_by_kind_uses_the_kind_list(stores: Stores, kinds: tuple[str, ...] | None) -> None:
    stores.jobs.enqueue("ingest", None, {})
    adapt = stores.jobs.enqueue("adapt", None, {})
    got = stores.jobs.claim("w", kinds)
    assert got is not None and (got.kind == "ingest" if kinds is None else got.id == adapt.id)
