"""Migrations and connection settings of the SQLite database."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from app.config import REPO_DIR
from app.errors import VNPSError
from app.store.database import Database, connect, migrate

MIGRATIONS = REPO_DIR / "migrations"
SHIPPED = sorted((int(p.name.split("_", 1)[0]), p.name) for p in MIGRATIONS.glob("*.sql"))


def test_migrations_apply_in_order_are_recorded_and_rerun_is_a_noop(tmp_path: Path) -> None:
    mig = tmp_path / "migrations"
    shutil.copytree(MIGRATIONS, mig)
    # each later migration only works after the one before; "100_" sorts before "99_" as text, not as a number
    (mig / "99_region_notes.sql").write_text("-- a column\nALTER TABLE regions ADD COLUMN notes TEXT;\n")
    (mig / "100_notes_index.sql").write_text("CREATE INDEX regions_notes ON regions(notes);\n")
    conn = connect(tmp_path / "a.db")
    assert migrate(conn, mig) == [v for v, _ in SHIPPED] + [99, 100]
    rows = conn.execute("SELECT version, name FROM schema_migrations ORDER BY version").fetchall()
    assert [tuple(r) for r in rows] == [*SHIPPED, (99, "99_region_notes.sql"), (100, "100_notes_index.sql")]
    assert migrate(conn, mig) == []
    assert conn.execute("SELECT COUNT(*) FROM schema_migrations").fetchone()[0] == len(SHIPPED) + 2
    columns = {r[1] for r in conn.execute("PRAGMA table_info(regions)")}
    assert "notes" in columns
    conn.close()


def test_failed_migration_is_rolled_back_and_badly_named_files_refused(tmp_path: Path) -> None:
    mig = tmp_path / "migrations"
    shutil.copytree(MIGRATIONS, mig)
    (mig / "050_broken.sql").write_text("CREATE TABLE extra (id INTEGER);\nINSERT INTO missing VALUES (1);\n")
    conn = connect(tmp_path / "a.db")
    with pytest.raises(Exception, match="no such table: missing"):
        migrate(conn, mig)
    tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    assert "regions" in tables and "extra" not in tables  # the shipped ones applied, 050 rolled back as a whole
    assert [r[0] for r in conn.execute("SELECT version FROM schema_migrations")] == [v for v, _ in SHIPPED]
    (mig / "050_broken.sql").unlink()
    (mig / "notes.sql").write_text("SELECT 1;")
    with pytest.raises(VNPSError, match="notes.sql is not named NNN_name.sql"):
        migrate(conn, mig)
    conn.close()


def test_database_reopen_does_not_reapply(tmp_path: Path) -> None:
    db = Database(tmp_path / "vnps.db", MIGRATIONS)
    with db.tx() as c:
        c.execute("INSERT INTO regions (id, name, state, created_at, updated_at) VALUES ('r1', 'x', 'pending', 't', 't')")
    db.close()
    db = Database(tmp_path / "vnps.db", MIGRATIONS)
    with db.read() as c:
        assert c.execute("SELECT COUNT(*) FROM regions").fetchone()[0] == 1
        assert c.execute("SELECT COUNT(*) FROM schema_migrations").fetchone()[0] == len(SHIPPED)
    db.close()


def test_file_database_uses_wal_and_foreign_keys(tmp_path: Path) -> None:
    db = Database(tmp_path / "sub" / "vnps.db", MIGRATIONS)
    with db.read() as c:
        assert c.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert c.execute("PRAGMA foreign_keys").fetchone()[0] == 1
        assert c.execute("PRAGMA busy_timeout").fetchone()[0] == 30000
        assert c.execute("SELECT vec_version()").fetchone()[0].startswith("v")
    db.close()
