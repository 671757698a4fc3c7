"""Chunk leases of a job, written once for both backends: a running job's cells split into contiguous chunks
that any number of workers claim (`FOR UPDATE SKIP LOCKED` on PostgreSQL), heartbeat and finish; a chunk whose
worker stopped heartbeating is queued again (resuming at its last recorded cell) and, after `max_attempts`,
fails its job. Every chunk heartbeat also keeps its job alive, so the job is reclaimed only when no worker
works on it. The worker that finishes the last chunk becomes the job's holder (it alone publishes)."""

from __future__ import annotations

import time
from typing import Any

from app.store.database import utcnow
from app.store.dialect import Connection, SqlDatabase
from app.store.interfaces import LeaseLost
from app.store.models import Chunk

COLUMNS = "job_id, idx, start_cell, stop_cell, state, done_cells, attempts, worker_id, heartbeat_at"
MAX_CHUNKS = 100_000  # chunks per job at most (a region's cells / the chunk size)


def _chunk(row: Any) -> Chunk:
    return Chunk(job_id=row[0], index=int(row[1]), start=int(row[2]), stop=int(row[3]), state=row[4],
                 done=int(row[5]), attempts=int(row[6]), worker_id=row[7], heartbeat_at=row[8])


class SqlChunkQueue:
    """Chunks in the `job_chunks` table, leased like jobs (same timeout and attempts)."""

    def __init__(self, db: SqlDatabase, timeout_s: float = 60.0, max_attempts: int = 3) -> None:
        self.db = db
        self.dialect = db.dialect
        self.timeout_s = timeout_s
        self.max_attempts = max_attempts

    def _hold_job(self, c: Connection, job_id: str) -> None:
        """Lock the job's row (PostgreSQL: finishes of one job's chunks run one after the other); LeaseLost
        when the job no longer runs."""
        row = self.dialect.run(c, f"SELECT state FROM jobs WHERE id = ?{self.dialect.for_update}", (job_id,)).fetchone()
        if row is None or row[0] != "running":
            raise LeaseLost(f"job {job_id} is {'gone' if row is None else row[0]}")

    def split(self, job_id: str, worker_id: str, total: int, size: int, reset: bool = False) -> list[Chunk]:
        """The job's chunks of `size` cells over `total`, made now unless the job has them already (a resumed
        job keeps its chunks and what they did; with `reset`, its files were made again and so are its chunks);
        LeaseLost unless `worker_id` holds the job."""
        if total < 0 or size < 1:
            raise ValueError("a split needs total >= 0 and size >= 1")
        size = max(size, -(-total // MAX_CHUNKS))
        with self.db.tx() as c:
            held = self.dialect.run(c, f"SELECT worker_id, state FROM jobs WHERE id = ?{self.dialect.for_update}",
                                    (job_id,)).fetchone()
            if held is None or held[0] != worker_id or held[1] != "running":
                raise LeaseLost(f"job {job_id} is no longer held by {worker_id}")
            rows = self.dialect.run(c, f"SELECT {COLUMNS} FROM job_chunks WHERE job_id = ? ORDER BY idx",
                                    (job_id,)).fetchall()
            if rows and not reset and max(int(r[3]) for r in rows) == total:
                return [_chunk(r) for r in rows]
            self.dialect.run(c, "DELETE FROM job_chunks WHERE job_id = ?", (job_id,))
            for index, start in enumerate(range(0, total, size)):
                self.dialect.run(c, "INSERT INTO job_chunks (job_id, idx, start_cell, stop_cell, state)"
                             " VALUES (?, ?, ?, ?, 'queued')", (job_id, index, start, min(start + size, total)))
        return self.chunks(job_id)

    def chunks(self, job_id: str) -> list[Chunk]:
        """The job's chunks, in order."""
        with self.db.read() as c:
            rows = self.dialect.run(c, f"SELECT {COLUMNS} FROM job_chunks WHERE job_id = ? ORDER BY idx",
                                    (job_id,)).fetchall()
        return [_chunk(r) for r in rows]

    def claim(self, worker_id: str, job_id: str | None = None) -> Chunk | None:
        """Take the first queued chunk of a running job (of `job_id` only, when given), one job's chunks in
        order; a chunk another worker is claiming right now is skipped on PostgreSQL, never waited for."""
        now = time.time()
        job_sql, args = ("id = ? AND ", [job_id]) if job_id is not None else ("", [])
        with self.db.tx() as c:
            row = self.dialect.run(
                c, "SELECT job_id, idx FROM job_chunks WHERE state = 'queued' AND job_id IN"
                   f" (SELECT id FROM jobs WHERE {job_sql}state = 'running') ORDER BY job_id, idx"
                   f" LIMIT 1{self.dialect.skip_locked}", args,
            ).fetchone()
            if row is None:
                return None
            self.dialect.run(c, "UPDATE job_chunks SET state = 'running', worker_id = ?, heartbeat_at = ?,"
                         " attempts = attempts + 1 WHERE job_id = ? AND idx = ?", (worker_id, now, row[0], row[1]))
            self.dialect.run(c, "UPDATE jobs SET heartbeat_at = ? WHERE id = ? AND state = 'running'", (now, row[0]))
            got = self.dialect.run(c, f"SELECT {COLUMNS} FROM job_chunks WHERE job_id = ? AND idx = ?",
                                   (row[0], row[1])).fetchone()
        return _chunk(got)

    def beat(self, chunk: Chunk, worker_id: str, done: int, span: tuple[float, float] = (0.0, 1.0)) -> int:
        """Record that `done` cells of the chunk are on disk; keeps the job alive and sets its progress to the
        share of all its chunks' cells done, placed on `span`. Returns the job's cells done; LeaseLost when the
        chunk was reclaimed or the job ended (failed, deleted)."""
        now = time.time()
        with self.db.tx() as c:
            cur = self.dialect.run(
                c, "UPDATE job_chunks SET done_cells = ?, heartbeat_at = ? WHERE job_id = ? AND idx = ?"
                   " AND worker_id = ? AND state = 'running'",
                (max(0, min(int(done), chunk.stop - chunk.start)), now, chunk.job_id, chunk.index, worker_id),
            )
            if cur.rowcount == 0:
                raise LeaseLost(f"chunk {chunk.index} of job {chunk.job_id} is no longer held by {worker_id}")
            cells, total = self.dialect.run(c, "SELECT COALESCE(SUM(done_cells), 0), COALESCE(MAX(stop_cell), 0)"
                                        " FROM job_chunks WHERE job_id = ?", (chunk.job_id,)).fetchone()
            lo, hi = span
            fraction = lo + (hi - lo) * (int(cells) / int(total) if total else 1.0)
            cur = self.dialect.run(
                c, "UPDATE jobs SET heartbeat_at = ?, progress = ?, message = ?, updated_at = ?"
                   " WHERE id = ? AND state = 'running'",
                (now, min(max(fraction, 0.0), 1.0), f"encoded {cells}/{total} cells", utcnow(), chunk.job_id),
            )
            if cur.rowcount == 0:
                raise LeaseLost(f"job {chunk.job_id} no longer runs")
        return int(cells)

    def finish(self, chunk: Chunk, worker_id: str) -> bool:
        """Mark the chunk done; True when it was the job's last one, and `worker_id` now holds the job (it
        publishes). Finishes of one job's chunks are serialised on its row, so exactly one sees the last."""
        now = time.time()
        with self.db.tx() as c:
            self._hold_job(c, chunk.job_id)
            cur = self.dialect.run(
                c, "UPDATE job_chunks SET state = 'done', done_cells = stop_cell - start_cell, heartbeat_at = ?"
                   " WHERE job_id = ? AND idx = ? AND worker_id = ? AND state = 'running'",
                (now, chunk.job_id, chunk.index, worker_id),
            )
            if cur.rowcount == 0:
                raise LeaseLost(f"chunk {chunk.index} of job {chunk.job_id} is no longer held by {worker_id}")
            left = self.dialect.run(c, "SELECT COUNT(*) FROM job_chunks WHERE job_id = ? AND state != 'done'",
                                    (chunk.job_id,)).fetchone()[0]
            if int(left):
                return False
            self.dialect.run(c, "UPDATE jobs SET worker_id = ?, heartbeat_at = ?, updated_at = ? WHERE id = ?",
                             (worker_id, now, utcnow(), chunk.job_id))
            return True

    def all_done(self, job_id: str) -> bool:
        """Whether the job has chunks and every one is done."""
        with self.db.read() as c:
            row = self.dialect.run(c, "SELECT COUNT(*), SUM(CASE WHEN state = 'done' THEN 1 ELSE 0 END) FROM job_chunks"
                               " WHERE job_id = ?", (job_id,)).fetchone()
        return int(row[0]) > 0 and int(row[0]) == int(row[1] or 0)

    def fail(self, job_id: str, worker_id: str, error: str) -> None:
        """A chunk of the job failed for good here (bad data, a full disk): the job fails and its other chunks
        stop (their workers' next heartbeat is LeaseLost). LeaseLost unless `worker_id` holds a running chunk
        of the job (it may have been reclaimed meanwhile) or the job itself."""
        with self.db.tx() as c:
            self._hold_job(c, job_id)
            held = self.dialect.run(c, "SELECT COUNT(*) FROM job_chunks WHERE job_id = ? AND worker_id = ?"
                                       " AND state = 'running'", (job_id, worker_id)).fetchone()[0]
            holder = self.dialect.run(c, "SELECT worker_id FROM jobs WHERE id = ?", (job_id,)).fetchone()[0]
            if not int(held) and holder != worker_id:
                raise LeaseLost(f"no chunk of job {job_id} is held by {worker_id}")
            self._fail_job(c, job_id, error)

    def _fail_job(self, c: Connection, job_id: str, error: str) -> None:
        self.dialect.run(c, "UPDATE jobs SET state = 'failed', error = ?, updated_at = ? WHERE id = ?",
                         (error, utcnow(), job_id))
        self.dialect.run(c, "UPDATE job_chunks SET state = 'failed' WHERE job_id = ? AND state != 'done'", (job_id,))

    def release(self, job_id: str, worker_id: str) -> int:
        """Queue again the job's chunks `worker_id` holds (it stops: it lost the job's lease); keeps what they
        did. Returns how many."""
        with self.db.tx() as c:
            cur = self.dialect.run(c, "UPDATE job_chunks SET state = 'queued', worker_id = NULL WHERE job_id = ?"
                               " AND worker_id = ? AND state = 'running'", (job_id, worker_id))
            return int(cur.rowcount)

    def reap_stale(self) -> list[str]:
        """Queue again the running chunks (of running jobs) whose worker stopped heartbeating; a chunk out of
        attempts fails its job. Returns the ids of the jobs that failed so (the caller cleans them up)."""
        now = time.time()
        given_up: list[str] = []
        with self.db.tx() as c:
            stale = self.dialect.run(
                c, "SELECT job_id, idx, attempts FROM job_chunks WHERE state = 'running' AND heartbeat_at < ?"
                   f" AND job_id IN (SELECT id FROM jobs WHERE state = 'running'){self.dialect.skip_locked}",
                (now - self.timeout_s,),
            ).fetchall()
            for job_id, index, attempts in stale:
                if job_id in given_up:
                    continue
                if int(attempts) >= self.max_attempts:
                    self._fail_job(c, job_id, f"a worker encoding chunk {index} stopped responding {attempts} times;"
                                              " giving up")
                    given_up.append(job_id)
                else:
                    self.dialect.run(c, "UPDATE job_chunks SET state = 'queued', worker_id = NULL"
                                        " WHERE job_id = ? AND idx = ?", (job_id, index))
        return given_up
