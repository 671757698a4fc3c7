"""PostgreSQL migrations (numbered, once each, atomic, under an advisory lock), the pool and the vector types."""

from __future__ import annotations

import shutil
import threading
from pathlib import Path

import numpy as np
import psycopg
import pytest

from app.config import REPO_DIR, Settings
from app.errors import VNPSError
from app.store import Stores, open_stores
from app.store.postgres.database import POOL_SIZE, PgDatabase, connect, migrate, vector_types

MIGRATIONS = REPO_DIR / "migrations" / "postgres"
SHIPPED = sorted((int(p.name.split("_", 1)[0]), p.name) for p in MIGRATIONS.glob("*.sql"))


def copy_migrations(tmp_path: Path) -> Path:
    """A copy of the shipped PostgreSQL migrations to add files to."""
    mig = tmp_path / "migrations"
    shutil.copytree(MIGRATIONS, mig)
    return mig


def test_migrations_apply_in_numeric_order_once(pg_url: str, tmp_path: Path) -> None:
    mig = copy_migrations(tmp_path)
    (mig / "99_region_notes.sql").write_text("-- a column\nALTER TABLE regions ADD COLUMN notes text;\n")
    (mig / "100_notes_index.sql").write_text("CREATE INDEX regions_notes ON regions(notes);\n")
    with connect(pg_url) as conn:
        assert migrate(conn, mig) == [v for v, _ in SHIPPED] + [99, 100]
        rows = conn.execute("SELECT version, name FROM schema_migrations ORDER BY version").fetchall()
        assert rows == [*SHIPPED, (99, "99_region_notes.sql"), (100, "100_notes_index.sql")]
        assert migrate(conn, mig) == []
        assert conn.execute("SELECT to_regclass('regions_notes') IS NOT NULL").fetchone() == (True,)


def test_a_failed_migration_is_rolled_back_whole_and_bad_names_are_refused(pg_url: str, tmp_path: Path) -> None:
    mig = copy_migrations(tmp_path)
    (mig / "050_broken.sql").write_text("CREATE TABLE extra (id integer);\nINSERT INTO missing VALUES (1);\n")
    with connect(pg_url) as conn:
        with pytest.raises(psycopg.errors.UndefinedTable, match="missing"):
            migrate(conn, mig)
        assert conn.execute("SELECT to_regclass('regions') IS NOT NULL, to_regclass('extra') IS NULL").fetchone() == (
            True, True)
        assert [r[0] for r in conn.execute("SELECT version FROM schema_migrations")] == [v for v, _ in SHIPPED]
        (mig / "050_broken.sql").unlink()
        (mig / "notes.sql").write_text("SELECT 1;")
        with pytest.raises(VNPSError, match="notes.sql is not named NNN_name.sql"):
            migrate(conn, mig)
        # the advisory lock was released on every way out: another session takes it at once
        with connect(pg_url) as other:
            assert other.execute("SELECT pg_try_advisory_lock(%s)", (0x564E5053,)).fetchone() == (True,)


def test_processes_starting_together_migrate_once(pg_url: str, tmp_path: Path) -> None:
    mig = copy_migrations(tmp_path)
    (mig / "900_slow.sql").write_text("SELECT pg_sleep(0.4);\nCREATE TABLE slow_marker (id integer);\n")
    barrier = threading.Barrier(3)
    results: list[list[int]] = []
    errors: list[BaseException] = []

    def start() -> None:
        try:
            with connect(pg_url) as conn:
                barrier.wait(timeout=10)
                results.append(migrate(conn, mig))
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=start) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    assert not errors
    assert sorted(results, key=len) == [[], [], [v for v, _ in SHIPPED] + [900]]  # one applied all, the others none
    with connect(pg_url) as conn:
        assert conn.execute("SELECT COUNT(*) FROM schema_migrations WHERE version = 900").fetchone() == (1,)


def test_pending_migrations_asks_the_database(stores: Stores, tmp_path: Path) -> None:
    assert stores.db.backend == "postgresql" and stores.db.pending_migrations() == []
    mig = copy_migrations(tmp_path)
    (mig / "777_later.sql").write_text("SELECT 1;\n")
    db = stores.db
    assert isinstance(db, PgDatabase)
    db.migrations_dir = mig  # the same database, seen by a release that ships one more file
    assert db.pending_migrations() == [777]


def test_vector_types_of_this_server(pg_url: str) -> None:
    with connect(pg_url) as conn:
        migrate(conn, MIGRATIONS)
        oid, has_halfvec = vector_types(conn)
        version = conn.execute("SELECT extversion FROM pg_extension WHERE extname = 'vector'").fetchone()
    assert version is not None
    major, minor = (int(p) for p in version[0].split(".")[:2])
    assert has_halfvec == ((major, minor) >= (0, 7))  # the bundled pgvector is 0.6.2: no halfvec, plain vector
    assert oid > 0


def test_many_threads_share_a_bounded_pool(stores: Stores, settings: Settings, pg_url: str) -> None:
    region = stores.regions.create_region("r", {}).id
    errors: list[BaseException] = []

    def read() -> None:
        try:
            for _ in range(20):
                assert stores.regions.get_region(region).name == "r"
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=read) for _ in range(3 * POOL_SIZE)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not errors
    name = psycopg.conninfo.conninfo_to_dict(pg_url)["dbname"]
    with connect(pg_url) as conn:  # this one, plus the pool's (at most POOL_SIZE)
        count = conn.execute("SELECT COUNT(*) FROM pg_stat_activity WHERE datname = %s", (name,)).fetchone()
    assert count is not None and 2 <= count[0] <= POOL_SIZE + 1


def test_vectors_round_trip_exactly(stores: Stores) -> None:
    from app.store.models import VECTOR_DIM, Cell

    region = stores.regions.create_region("r", {}).id
    vec = np.random.default_rng(0).normal(size=(300, VECTOR_DIM)).astype(np.float32)
    stores.regions.write_cells(region, 1, [Cell(0, i, 0, float(i), 0.0, 1.0, 2.0, 0.5) for i in range(300)], vec)
    stores.regions.publish_generation(region, 1, "")
    cells = stores.regions.cells(region)
    order = [c.id for c in cells][::-1]
    np.testing.assert_array_equal(stores.regions.cell_vectors(region, order), vec[::-1])  # bit for bit, in order


def test_a_url_that_is_not_postgresql_is_refused(settings: Settings, tmp_path: Path) -> None:
    with pytest.raises(VNPSError, match="postgresql://"):
        open_stores(settings.model_copy(update={"database_url": "mysql://x@localhost/db"}))
    gone = settings.model_copy(update={"database_url": f"postgresql://postgres:@/db?host={tmp_path / 'nosuch'}"})
    with pytest.raises(psycopg.OperationalError):  # no silent fall-back to the SQLite file
        open_stores(gone)
    assert not settings.files.db.exists()
