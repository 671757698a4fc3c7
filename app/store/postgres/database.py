"""The PostgreSQL database: a small connection pool, per-thread transactions, and the numbered migrations of
`migrations/postgres/` applied under an advisory lock (several processes may start at once)."""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager, suppress
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import psycopg
from psycopg.pq import TransactionStatus

from app.errors import VNPSError
from app.store.dialect import Dialect
from app.store.interfaces import Backend
from app.store.migrations import migration_files, pending, split_statements
from app.store.postgres.dialect import POSTGRES
from app.store.postgres.vectors import register_vectors

POOL_SIZE = 8  # connections per process; more callers wait for one
CHECKOUT_TIMEOUT_S = 30.0
CONNECT_TIMEOUT_S = 10
MIGRATION_LOCK = 0x564E5053  # pg_advisory_lock key held while migrating ("VNPS")

Conn = psycopg.Connection[Any]


def connect(url: str) -> Conn:
    """An autocommit connection; statements are not prepared server-side, so every plan sees its values (the
    per-region partitions and per-generation indexes are chosen by the planner from them)."""
    return psycopg.connect(url, autocommit=True, prepare_threshold=None, connect_timeout=CONNECT_TIMEOUT_S)


def migrate(conn: Conn, migrations_dir: Path) -> list[int]:
    """Apply the numbered `NNN_name.sql` files not applied yet, each in its own transaction, while holding the
    migration advisory lock; returns what this call applied."""
    files = migration_files(migrations_dir)
    conn.execute("SELECT pg_advisory_lock(%s)", (MIGRATION_LOCK,))
    try:
        conn.execute(
            "CREATE TABLE IF NOT EXISTS schema_migrations (version integer PRIMARY KEY, name text NOT NULL,"
            " applied_at text NOT NULL)"
        )
        done = {int(r[0]) for r in conn.execute("SELECT version FROM schema_migrations").fetchall()}
        applied = []
        for version, path in files:
            if version in done:
                continue
            with conn.transaction():
                for statement in split_statements(path.read_text()):
                    conn.execute(statement)
                conn.execute("INSERT INTO schema_migrations VALUES (%s, %s, %s)",
                             (version, path.name, datetime.now(UTC).isoformat()))
            applied.append(version)
        return applied
    finally:
        if not conn.broken:
            conn.execute("SELECT pg_advisory_unlock(%s)", (MIGRATION_LOCK,))


def vector_types(conn: Conn) -> tuple[int, bool]:
    """The oid of pgvector's `vector` type and whether the server has `halfvec` (pgvector >= 0.7)."""
    row = conn.execute("SELECT 'vector'::regtype::oid, to_regtype('halfvec') IS NOT NULL").fetchone()
    if row is None:
        raise VNPSError("the pgvector extension is not installed in this database")
    return int(row[0]), bool(row[1])


class PgDatabase:
    """Connections to one PostgreSQL database, migrated on open, usable from several threads.

    A thread's `read()` and `tx()` inside its open transaction join that transaction (as the SQLite store's one
    shared connection does), so a snapshot read sees one state of the database throughout."""

    backend: Backend = "postgresql"
    dialect: Dialect = POSTGRES

    def __init__(self, url: str, migrations_dir: Path, pool_size: int = POOL_SIZE) -> None:
        self.url = url
        self.migrations_dir = migrations_dir
        self._idle: queue.LifoQueue[Conn] = queue.LifoQueue()
        self._slots = threading.BoundedSemaphore(pool_size)
        self._local = threading.local()
        self._closed = False
        conn = connect(url)
        try:
            migrate(conn, migrations_dir)
            self.vector_oid, self.has_halfvec = vector_types(conn)
        except BaseException:
            conn.close()
            raise
        register_vectors(conn, self.vector_oid)
        self._idle.put(conn)

    def _connect(self) -> Conn:
        conn = connect(self.url)
        register_vectors(conn, self.vector_oid)
        return conn

    @contextmanager
    def _borrow(self) -> Iterator[Conn]:
        if self._closed:
            raise VNPSError("the database is closed")
        if not self._slots.acquire(timeout=CHECKOUT_TIMEOUT_S):
            raise VNPSError(f"no database connection became free within {CHECKOUT_TIMEOUT_S:.0f} s")
        try:
            try:
                conn = self._idle.get_nowait()
            except queue.Empty:
                conn = self._connect()
            try:
                yield conn
            finally:
                healthy = not (conn.closed or conn.broken) and conn.info.transaction_status == TransactionStatus.IDLE
                if healthy and not self._closed:
                    self._idle.put(conn)
                else:
                    conn.close()
        finally:
            self._slots.release()

    @contextmanager
    def _transaction(self, begin: str) -> Iterator[Conn]:
        current: Conn | None = getattr(self._local, "conn", None)
        if current is not None:  # joins the thread's open transaction
            yield current
            return
        with self._borrow() as conn:
            conn.execute(begin)
            self._local.conn = conn
            try:
                yield conn
            except BaseException:
                self._local.conn = None
                if not conn.broken:
                    with suppress(psycopg.Error):
                        conn.execute("ROLLBACK")
                raise
            self._local.conn = None
            conn.execute("COMMIT")

    def tx(self) -> AbstractContextManager[Conn]:
        """A read-write transaction (READ COMMITTED)."""
        return self._transaction("BEGIN")

    def snapshot(self) -> AbstractContextManager[Conn]:
        """A read-only transaction that sees one state of the database throughout (REPEATABLE READ)."""
        return self._transaction("BEGIN ISOLATION LEVEL REPEATABLE READ READ ONLY")

    @contextmanager
    def read(self) -> Iterator[Conn]:
        """A connection for reads: the thread's open transaction, else an autocommit one."""
        current: Conn | None = getattr(self._local, "conn", None)
        if current is not None:
            yield current
            return
        with self._borrow() as conn:
            yield conn

    def pending_migrations(self) -> list[int]:
        """Versions of the shipped migrations not applied to the database."""
        with self.read() as c:
            applied = {int(r[0]) for r in c.execute("SELECT version FROM schema_migrations").fetchall()}
        return pending(self.migrations_dir, applied)

    def close(self) -> None:
        """Close the idle connections; those in use close when they are given back."""
        self._closed = True
        while True:
            try:
                conn = self._idle.get_nowait()
            except queue.Empty:
                return
            conn.close()
