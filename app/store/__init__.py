"""The vector store and its companions (job queue, API keys), behind small interfaces (`app.store.interfaces`).

Two backends: SQLite + sqlite-vec in one file under the data directory (the default, nothing to set up), and
PostgreSQL + pgvector when `VNPS_DATABASE_URL` names a `postgresql://` server (many processes and hosts).
"""

from __future__ import annotations

from dataclasses import dataclass

from app.config import Settings
from app.errors import VNPSError
from app.store.database import Database
from app.store.interfaces import ChunkQueue, JobQueue, KeyStore, RegionStore, SessionRegistry, SharedEvents, StoreDatabase
from app.store.jobs import SqliteJobQueue
from app.store.keys import SqliteKeyStore
from app.store.regions import SqliteRegionStore
from app.store.sql_chunks import SqlChunkQueue
from app.store.sql_sessions import SqlSessionRegistry

POSTGRES_SCHEMES = ("postgresql://", "postgres://")


@dataclass
class Stores:
    """The stores over one database, and its event channel when processes share it (PostgreSQL)."""

    db: StoreDatabase
    regions: RegionStore
    jobs: JobQueue
    keys: KeyStore
    sessions: SessionRegistry
    chunks: ChunkQueue
    events: SharedEvents | None = None

    def close(self) -> None:
        """Close the database connection(s) and the event channel."""
        if self.events is not None:
            self.events.close()
        self.db.close()


def open_stores(settings: Settings) -> Stores:
    """Open (and migrate) the database named by the settings: PostgreSQL for a `postgresql://` URL, else the
    SQLite file of the data directory."""
    url = settings.database_url
    if url:
        if not url.startswith(POSTGRES_SCHEMES):
            raise VNPSError("VNPS_DATABASE_URL must be a postgresql:// URL (or empty for the SQLite file)")
        from app.store.postgres import open_postgres  # psycopg is only loaded when a server is configured

        return open_postgres(url, settings.migrations_dir / "postgres", settings.job_timeout_s, settings.job_max_attempts,
                             settings.session_lease_s, settings.pg_index_memory_mb)
    db = Database(settings.files.db, settings.migrations_dir)
    return Stores(
        db=db,
        regions=SqliteRegionStore(db),
        jobs=SqliteJobQueue(db, settings.job_timeout_s, settings.job_max_attempts),
        keys=SqliteKeyStore(db),
        sessions=SqlSessionRegistry(db, settings.session_lease_s),
        chunks=SqlChunkQueue(db, settings.job_timeout_s, settings.job_max_attempts),
    )
