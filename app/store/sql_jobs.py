"""The durable job queue, written once for both backends: claim with a lease, heartbeat, reclaim jobs whose
worker died. What differs (placeholders, row locks) comes from the database's dialect."""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Sequence
from typing import Any

from app.errors import Conflict, NotFound
from app.store.database import utcnow
from app.store.dialect import Connection, SqlDatabase
from app.store.interfaces import LeaseLost
from app.store.models import Job
from app.store.rows import job_from

INSERT = ("INSERT INTO jobs (id, kind, region_id, state, params, created_at, updated_at)"
          " VALUES (?, ?, ?, 'queued', ?, ?, ?)")


class SqlJobQueue:
    """Jobs in the `jobs` table; several workers (threads, processes, or hosts on PostgreSQL) may share it."""

    def __init__(self, db: SqlDatabase, timeout_s: float = 60.0, max_attempts: int = 3) -> None:
        self.db = db
        self.dialect = db.dialect
        self.timeout_s = timeout_s
        self.max_attempts = max_attempts

    def enqueue(self, kind: str, region_id: str | None, params: dict[str, Any]) -> Job:
        """Add a queued job."""
        now = utcnow()
        job_id = uuid.uuid4().hex[:12]
        with self.db.tx() as c:
            self.dialect.run(c, INSERT, (job_id, kind, region_id, json.dumps(params), now, now))
        return self.get_job(job_id)

    def enqueue_generation(
        self, kind: str, region_id: str, params: dict[str, Any], blocked_by: Sequence[str] | None = None
    ) -> Job:
        """Queue a job that writes a new generation of the region, in one transaction with its checks.

        Refuses (Conflict) when the region has a queued or running job of a kind in `blocked_by`
        (None: of any kind); `params["generation"]` is set above the published and queued ones. The region's
        row is locked meanwhile, so two of these for one region run one after the other.
        """
        now = utcnow()
        job_id = uuid.uuid4().hex[:12]
        with self.db.tx() as c:
            region = self.dialect.run(
                c, f"SELECT generation FROM regions WHERE id = ?{self.dialect.for_update}", (region_id,)
            ).fetchone()
            if region is None:
                raise NotFound(f"region {region_id!r} does not exist")
            rows = self.dialect.run(c, "SELECT id, kind, state, params FROM jobs WHERE region_id = ?",
                                    (region_id,)).fetchall()
            for other_id, kind_, state, _ in rows:
                if state in ("queued", "running") and (blocked_by is None or kind_ in blocked_by):
                    raise Conflict(f"region {region_id!r} already has a {state} {kind_} job ({other_id}); "
                                   "try again when that one has ended")
            queued = [int(json.loads(r[3]).get("generation", 0)) for r in rows]
            generation = max([region[0], *queued]) + 1
            self.dialect.run(c, INSERT,
                             (job_id, kind, region_id, json.dumps({**params, "generation": generation}), now, now))
        return self.get_job(job_id)

    def get_job(self, job_id: str) -> Job:
        """The job, or NotFound."""
        with self.db.read() as c:
            row = self.dialect.run(self.dialect.named_rows(c), "SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        if row is None:
            raise NotFound(f"job {job_id!r} does not exist")
        return job_from(row)

    def list_jobs(self, region_id: str | None = None) -> list[Job]:
        """Jobs, newest first, optionally of one region."""
        query, args = "SELECT * FROM jobs", []
        if region_id is not None:
            query, args = query + " WHERE region_id = ?", [region_id]
        query += f" ORDER BY created_at DESC, {self.dialect.order_key} DESC"
        with self.db.read() as c:
            rows = self.dialect.run(self.dialect.named_rows(c), query, args).fetchall()
        return [job_from(r) for r in rows]

    def counts(self) -> dict[tuple[str, str], int]:
        """Jobs by (kind, state)."""
        with self.db.read() as c:
            rows = c.execute("SELECT kind, state, COUNT(*) FROM jobs GROUP BY kind, state").fetchall()
        return {(r[0], r[1]): int(r[2]) for r in rows}

    def claim(self, worker_id: str, kinds: Sequence[str] | None = None) -> Job | None:
        """Take the oldest queued job (of one of `kinds`, default any), reclaiming jobs whose heartbeat is older
        than the timeout; on PostgreSQL a job another worker is claiming right now is skipped, never waited for."""
        now = time.time()
        with self.db.tx() as c:
            self._reap(c, now)
            kind_sql, args = "", list[Any]()
            if kinds is not None:
                among, args = self.dialect.any_of("kind", kinds)
                kind_sql = " AND " + among
            row = self.dialect.run(
                c, f"SELECT id FROM jobs WHERE state = 'queued'{kind_sql} ORDER BY created_at, {self.dialect.order_key}"
                   f" LIMIT 1{self.dialect.skip_locked}", args,
            ).fetchone()
            if row is None:
                return None
            self.dialect.run(
                c, "UPDATE jobs SET state = 'running', worker_id = ?, heartbeat_at = ?, attempts = attempts + 1,"
                   " updated_at = ? WHERE id = ?",
                (worker_id, now, utcnow(), row[0]),
            )
        return self.get_job(row[0])

    def reap_stale(self) -> list[Job]:
        """Queue again the running jobs whose worker stopped responding; those out of attempts fail, and are
        returned (their region and files still need cleaning up by the caller)."""
        with self.db.tx() as c:
            given_up = self._reap(c, time.time())
        return [self.get_job(job_id) for job_id in given_up]

    def _reap(self, c: Connection, now: float) -> list[str]:
        stale = self.dialect.run(
            c, f"SELECT id, attempts FROM jobs WHERE state = 'running' AND heartbeat_at < ?{self.dialect.skip_locked}",
            (now - self.timeout_s,),
        ).fetchall()
        given_up = []
        for job_id, attempts in stale:
            if attempts >= self.max_attempts:
                self.dialect.run(
                    c, "UPDATE jobs SET state = 'failed', error = ?, updated_at = ? WHERE id = ?",
                    (f"worker stopped responding {attempts} times; giving up", utcnow(), job_id),
                )
                given_up.append(job_id)
            else:
                self.dialect.run(c, "UPDATE jobs SET state = 'queued', worker_id = NULL WHERE id = ?", (job_id,))
        return given_up

    def heartbeat(self, job_id: str, worker_id: str, progress: float, message: str | None = None) -> None:
        """Record progress (0..1); raises LeaseLost when another worker owns the job now."""
        with self.db.tx() as c:
            cur = self.dialect.run(
                c, "UPDATE jobs SET progress = ?, message = COALESCE(?, message), heartbeat_at = ?, updated_at = ?"
                   " WHERE id = ? AND worker_id = ? AND state = 'running'",
                (min(max(progress, 0.0), 1.0), message, time.time(), utcnow(), job_id, worker_id),
            )
            if cur.rowcount == 0:
                raise LeaseLost(f"job {job_id} is no longer held by {worker_id}")

    def finish(self, job_id: str, worker_id: str, result: dict[str, Any] | None = None) -> None:
        """Mark the job succeeded, with what it reports."""
        self._end(job_id, worker_id, "succeeded", None, result)

    def cancel(self, job_id: str) -> None:
        """Remove a job that no worker has started (Conflict once one has, even if it is queued again)."""
        with self.db.tx() as c:
            row = self.dialect.run(
                c, f"SELECT state, attempts FROM jobs WHERE id = ?{self.dialect.for_update}", (job_id,)
            ).fetchone()
            if row is None:
                raise NotFound(f"job {job_id!r} does not exist")
            if row[0] != "queued" or row[1] > 0:
                what = row[0] if row[1] == 0 else "queued again after a worker died"
                raise Conflict(f"job {job_id!r} is {what}: only a job no worker has started can be cancelled")
            self.dialect.run(c, "DELETE FROM jobs WHERE id = ?", (job_id,))

    def active(self, region_id: str) -> list[Job]:
        """The region's queued and running jobs."""
        return [j for j in self.list_jobs(region_id) if j.state in ("queued", "running")]

    def fail(self, job_id: str, worker_id: str, error: str, retry: bool = False) -> None:
        """Mark the job failed (or queue it again when `retry` and attempts remain)."""
        job = self.get_job(job_id)
        if retry and job.attempts < self.max_attempts:
            self._end(job_id, worker_id, "queued", error)
        else:
            self._end(job_id, worker_id, "failed", error)

    def _end(
        self, job_id: str, worker_id: str, state: str, error: str | None, result: dict[str, Any] | None = None
    ) -> None:
        progress_sql = ", progress = 1" if state == "succeeded" else ""
        with self.db.tx() as c:
            cur = self.dialect.run(
                c, f"UPDATE jobs SET state = ?, error = ?, result = ?, updated_at = ?{progress_sql}"
                   " WHERE id = ? AND worker_id = ? AND state = 'running'",
                (state, error, json.dumps(result) if result is not None else None, utcnow(), job_id, worker_id),
            )
            if cur.rowcount == 0:
                raise LeaseLost(f"job {job_id} is no longer held by {worker_id}")
