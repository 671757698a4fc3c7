"""The SQLite database: connections with sqlite-vec loaded, numbered migrations, and one shared handle
guarded by a lock with explicit transactions."""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from types import ModuleType

import sqlite_vec

from app.store.dialect import SQLITE, Dialect
from app.store.interfaces import Backend
from app.store.migrations import migration_files, pending, split_statements


def _sqlite_module() -> ModuleType:
    """The stdlib sqlite3 when it can load extensions, else pysqlite3."""
    if hasattr(sqlite3.Connection, "enable_load_extension"):
        return sqlite3
    import pysqlite3.dbapi2 as pysqlite3

    return pysqlite3


sqlite = _sqlite_module()
Connection = sqlite.Connection
IntegrityError = sqlite.IntegrityError


def connect(path: Path | str) -> sqlite3.Connection:
    """Open the database with sqlite-vec loaded, WAL mode, foreign keys and a busy timeout."""
    conn = sqlite.connect(str(path), timeout=30.0, check_same_thread=False, isolation_level=None)
    conn.row_factory = sqlite.Row
    conn.enable_load_extension(True)
    sqlite_vec.load(conn)
    conn.enable_load_extension(False)
    conn.execute("PRAGMA busy_timeout = 30000")
    if str(path) != ":memory:":
        conn.execute("PRAGMA journal_mode = WAL")
    conn.execute("PRAGMA synchronous = NORMAL")
    conn.execute("PRAGMA foreign_keys = ON")
    return conn


def migrate(conn: sqlite3.Connection, migrations_dir: Path) -> list[int]:
    """Apply the numbered `NNN_name.sql` files not applied yet, in order; returns what was applied."""
    conn.execute(
        "CREATE TABLE IF NOT EXISTS schema_migrations (version INTEGER PRIMARY KEY, name TEXT NOT NULL,"
        " applied_at TEXT NOT NULL)"
    )
    done = {row[0] for row in conn.execute("SELECT version FROM schema_migrations")}
    applied = []
    for version, path in migration_files(migrations_dir):
        if version in done:
            continue
        conn.execute("BEGIN IMMEDIATE")
        try:
            if conn.execute("SELECT 1 FROM schema_migrations WHERE version = ?", (version,)).fetchone():
                conn.execute("ROLLBACK")
                continue
            for statement in split_statements(path.read_text()):
                conn.execute(statement)
            conn.execute(
                "INSERT INTO schema_migrations VALUES (?, ?, ?)",
                (version, path.name, datetime.now(UTC).isoformat()),
            )
            conn.execute("COMMIT")
        except Exception:
            conn.execute("ROLLBACK")
            raise
        applied.append(version)
    return applied


def utcnow() -> str:
    """Current time as an ISO-8601 UTC string (seconds precision)."""
    return datetime.now(UTC).isoformat(timespec="seconds")


class Database:
    """One connection to the database file, migrated on open, usable from several threads."""

    backend: Backend = "sqlite"
    dialect: Dialect = SQLITE

    def __init__(self, path: Path | str, migrations_dir: Path) -> None:
        if str(path) != ":memory:":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.migrations_dir = migrations_dir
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

    def pending_migrations(self) -> list[int]:
        """Versions of the shipped migrations not applied to the file."""
        with self.read() as c:
            applied = {int(r[0]) for r in c.execute("SELECT version FROM schema_migrations")}
        return pending(self.migrations_dir, applied)

    def close(self) -> None:
        """Close the connection."""
        with self._lock:
            self._conn.close()
