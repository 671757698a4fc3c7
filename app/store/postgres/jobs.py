"""The job queue on PostgreSQL: the shared queue (`app.store.sql_jobs`) whose claims use
`FOR UPDATE SKIP LOCKED`, so any number of workers on any hosts share it."""

from __future__ import annotations

from app.store.sql_jobs import SqlJobQueue

__all__ = ["PgJobQueue"]


class PgJobQueue(SqlJobQueue):
    """Jobs in the `jobs` table of a PostgreSQL database."""
