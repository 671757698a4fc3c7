"""A shared SQLite handle: one connection guarded by a lock, with explicit transactions."""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path

from app.store.db import connect, migrate


def utcnow() -> str:
    """Current time as an ISO-8601 UTC string (seconds precision)."""
    return datetime.now(UTC).isoformat(timespec="seconds")


class Database:
    """One connection to the database file, migrated on open, usable from several threads."""

    def __init__(self, path: Path | str, migrations_dir: Path) -> None:
        if str(path) != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._conn = connect(path)
        self._lock = threading.RLock()
        with self._lock:
            migrate(self._conn, migrations_dir)

    @contextmanager
    def tx(self, immediate: bool = True) -> Iterator[sqlite3.Connection]:
        """A transaction; `BEGIN IMMEDIATE` takes the write lock up front."""
        with self._lock:
            self._conn.execute("BEGIN IMMEDIATE" if immediate else "BEGIN")
            try:
                yield self._conn
            except BaseException:
                self._conn.execute("ROLLBACK")
                raise
            self._conn.execute("COMMIT")

    @contextmanager
    def read(self) -> Iterator[sqlite3.Connection]:
        """The connection for reads (autocommit, one consistent statement at a time)."""
        with self._lock:
            yield self._conn

    def close(self) -> None:
        with self._lock:
            self._conn.close()
