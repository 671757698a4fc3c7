"""The job queue on SQLite: the shared queue (`app.store.sql_jobs`) over the SQLite file."""

from __future__ import annotations

from app.store.interfaces import LeaseLost
from app.store.sql_jobs import SqlJobQueue

__all__ = ["LeaseLost", "SqliteJobQueue"]


class SqliteJobQueue(SqlJobQueue):
    """Jobs in the `jobs` table of the SQLite file; several workers (threads or processes) may share it."""
