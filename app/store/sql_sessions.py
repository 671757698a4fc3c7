"""The shared session registry, written once for both backends: every API process records its live streaming
sessions (who owns them, their latest summary) so that any process can list the sessions of all of them.

A process upserts a session when it opens, when its summary changed (the caller bounds that to about once a
second) and when it closes, and touches all its open rows at once every few seconds (`beat`). A row whose
process stopped touching it for longer than the lease is listed as closed (`live` false): its process died."""

from __future__ import annotations

import json
import time
from typing import Any

from app.store.dialect import SqlDatabase
from app.store.models import SessionRecord

COLUMNS = ("id, region_id, instance, state, frames, heading_deg, uncertainty_m, last_fix, opened_at,"
           " heartbeat_at, closed_at")
UPSERT = (f"INSERT INTO stream_sessions ({COLUMNS}) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"
          " ON CONFLICT (id) DO UPDATE SET region_id = excluded.region_id, state = excluded.state,"
          " frames = excluded.frames,"
          " heading_deg = excluded.heading_deg, uncertainty_m = excluded.uncertainty_m,"
          " last_fix = excluded.last_fix, heartbeat_at = excluded.heartbeat_at, closed_at = excluded.closed_at"
          " WHERE stream_sessions.instance = excluded.instance")
LIST_MAX = 500  # rows a listing returns at most


class SqlSessionRegistry:
    """Sessions in the `stream_sessions` table; rows older than the lease belong to a process that stopped."""

    def __init__(self, db: SqlDatabase, lease_s: float = 30.0) -> None:
        self.db = db
        self.dialect = db.dialect
        self.lease_s = lease_s

    def record(self, session: SessionRecord, closed: bool = False) -> None:
        """Insert or update a session of `session.instance` with its summary (and, with `closed`, close it);
        a row another process owns is left alone."""
        now = time.time()
        fix = json.dumps(session.last_fix) if session.last_fix is not None else None
        with self.db.tx() as c:
            self.dialect.run(c, UPSERT, (
                session.id, session.region_id, session.instance, session.state, int(session.frames),
                session.heading_deg, session.uncertainty_m, fix, session.opened_at or now, now,
                now if closed else None,
            ))

    def beat(self, instance: str) -> int:
        """Touch every open session of `instance` (one statement); returns how many."""
        with self.db.tx() as c:
            cur = self.dialect.run(c, "UPDATE stream_sessions SET heartbeat_at = ? WHERE instance = ? AND closed_at IS NULL",
                                   (time.time(), instance))
            return int(cur.rowcount)

    def close_instance(self, instance: str) -> int:
        """Close every open session of `instance` (its process is stopping); returns how many."""
        with self.db.tx() as c:
            cur = self.dialect.run(c, "UPDATE stream_sessions SET closed_at = ? WHERE instance = ? AND closed_at IS NULL",
                                   (time.time(), instance))
            return int(cur.rowcount)

    def list_sessions(self, exclude_instance: str | None = None, limit: int = LIST_MAX) -> list[SessionRecord]:
        """Sessions of every process (but `exclude_instance`), live ones first, each group newest first."""
        query, args = f"SELECT {COLUMNS} FROM stream_sessions", list[Any]()
        if exclude_instance is not None:
            query, args = query + " WHERE instance != ?", [exclude_instance]
        query += " ORDER BY opened_at DESC LIMIT ?"
        with self.db.read() as c:
            rows = self.dialect.run(c, query, [*args, max(0, min(int(limit), LIST_MAX))]).fetchall()
        records = [self._record(r, time.time()) for r in rows]
        return sorted(records, key=lambda s: not s.live)

    def get_session(self, session_id: str) -> SessionRecord | None:
        """One session of any process, or None."""
        with self.db.read() as c:
            row = self.dialect.run(c, f"SELECT {COLUMNS} FROM stream_sessions WHERE id = ?", (session_id,)).fetchone()
        return None if row is None else self._record(row, time.time())

    def prune(self, keep_s: float) -> int:
        """Delete sessions closed (or abandoned by their process) more than `keep_s` ago; returns how many."""
        cutoff = time.time() - keep_s
        with self.db.tx() as c:
            cur = self.dialect.run(
                c, "DELETE FROM stream_sessions WHERE (closed_at IS NOT NULL AND closed_at < ?)"
                   " OR (closed_at IS NULL AND heartbeat_at < ?)",
                (cutoff, cutoff - self.lease_s),
            )
            return int(cur.rowcount)

    def _record(self, row: Any, now: float) -> SessionRecord:
        closed_at = row[10]
        abandoned = closed_at is None and row[9] < now - self.lease_s
        if abandoned:  # its process stopped touching it: closed when the lease ran out
            closed_at = row[9] + self.lease_s
        return SessionRecord(
            id=row[0], region_id=row[1], instance=row[2], state=row[3], frames=int(row[4]), heading_deg=row[5],
            uncertainty_m=row[6], last_fix=json.loads(row[7]) if row[7] else None, opened_at=float(row[8]),
            heartbeat_at=float(row[9]), closed_at=closed_at, live=closed_at is None,
        )
