"""The PostgreSQL + pgvector backend of the stores (`VNPS_DATABASE_URL=postgresql://...`)."""

from __future__ import annotations

from pathlib import Path

from app.store import Stores
from app.store.postgres.database import PgDatabase
from app.store.postgres.jobs import PgJobQueue
from app.store.postgres.keys import PgKeyStore
from app.store.postgres.notify import PgEventChannel
from app.store.postgres.regions import PgRegionStore
from app.store.sql_chunks import SqlChunkQueue
from app.store.sql_sessions import SqlSessionRegistry


def open_postgres(
    url: str, migrations_dir: Path, job_timeout_s: float, job_max_attempts: int, session_lease_s: float = 30.0,
    index_memory_mb: int = 512,
) -> Stores:
    """Connect to (and migrate) the database at `url`; the stores over it and its event channel (whose
    threads start on first use)."""
    db = PgDatabase(url, migrations_dir)
    regions = PgRegionStore(db, f"{int(index_memory_mb)}MB")
    return Stores(db=db, regions=regions, jobs=PgJobQueue(db, job_timeout_s, job_max_attempts),
                  keys=PgKeyStore(db), sessions=SqlSessionRegistry(db, session_lease_s),
                  chunks=SqlChunkQueue(db, job_timeout_s, job_max_attempts),
                  events=PgEventChannel(url))
