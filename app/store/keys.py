"""API keys on SQLite: the shared key store (`app.store.sql_keys`) over the SQLite file."""

from __future__ import annotations

from app.store.sql_keys import KEY_PREFIX, SqlKeyStore, hash_secret

__all__ = ["KEY_PREFIX", "SqliteKeyStore", "hash_secret"]


class SqliteKeyStore(SqlKeyStore):
    """The `api_keys` table of the SQLite file."""
