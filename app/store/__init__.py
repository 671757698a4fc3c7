"""The vector store and its companions (job queue, API keys), behind small interfaces."""

from __future__ import annotations

from dataclasses import dataclass

from app.config import Settings
from app.store.database import Database
from app.store.jobs import SqliteJobQueue
from app.store.keys import SqliteKeyStore
from app.store.regions import SqliteRegionStore


@dataclass
class Stores:
    """The three stores over one database."""

    db: Database
    regions: SqliteRegionStore
    jobs: SqliteJobQueue
    keys: SqliteKeyStore

    def close(self) -> None:
        self.db.close()


def open_stores(settings: Settings) -> Stores:
    """Open (and migrate) the database named by the settings."""
    db = Database(settings.files.db, settings.migrations_dir)
    return Stores(
        db=db,
        regions=SqliteRegionStore(db),
        jobs=SqliteJobQueue(db, settings.job_timeout_s, settings.job_max_attempts),
        keys=SqliteKeyStore(db),
    )
