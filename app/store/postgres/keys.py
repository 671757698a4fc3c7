"""API keys in PostgreSQL: the shared key store (`app.store.sql_keys`), as in the SQLite store."""

from __future__ import annotations

from app.store.sql_keys import MAX_IDS, SqlKeyStore

__all__ = ["MAX_IDS", "PgKeyStore"]


class PgKeyStore(SqlKeyStore):
    """The `api_keys` table of a PostgreSQL database."""
