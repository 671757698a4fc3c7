"""API keys, written once for both backends: random secrets shown once, stored as SHA-256 hashes."""

from __future__ import annotations

import hashlib
import secrets
import uuid

from app.errors import NotFound
from app.store.database import utcnow
from app.store.dialect import SqlDatabase
from app.store.models import ApiKey, Role

KEY_PREFIX = "vnps_"
MAX_IDS = 500  # ids one `revoked` call checks


def hash_secret(secret: str) -> str:
    """Hex SHA-256 of the key (keys are 256-bit random, so no salt or slow hash is needed)."""
    return hashlib.sha256(secret.encode()).hexdigest()


class SqlKeyStore:
    """The `api_keys` table."""

    def __init__(self, db: SqlDatabase) -> None:
        self.db = db
        self.dialect = db.dialect

    def create_key(self, name: str, role: Role) -> tuple[ApiKey, str]:
        """A new key; the secret is returned once and never stored."""
        if role not in ("operator", "station"):
            raise ValueError(f"role must be operator or station, not {role!r}")
        secret = KEY_PREFIX + secrets.token_urlsafe(32)
        key = ApiKey(id=uuid.uuid4().hex[:12], name=name, role=role, created_at=utcnow())
        with self.db.tx() as c:
            c.execute(
                self.dialect.sql("INSERT INTO api_keys (id, name, role, key_hash, created_at) VALUES (?, ?, ?, ?, ?)"),
                (key.id, key.name, key.role, hash_secret(secret), key.created_at),
            )
        return key, secret

    def verify_key(self, secret: str) -> ApiKey | None:
        """The live key with this secret, or None."""
        with self.db.read() as c:
            row = c.execute(
                self.dialect.sql("SELECT id, name, role, created_at, revoked_at FROM api_keys WHERE key_hash = ?"),
                (hash_secret(secret),),
            ).fetchone()
        if row is None or row[4] is not None:
            return None
        return ApiKey(row[0], row[1], row[2], row[3], row[4])

    def revoked(self, key_ids: set[str]) -> set[str]:
        """Those of `key_ids` that are revoked (or no longer exist)."""
        if not key_ids:
            return set()
        ids = sorted(key_ids)[:MAX_IDS]
        among, args = self.dialect.any_of("id", ids)
        with self.db.read() as c:
            live = {r[0] for r in c.execute(
                self.dialect.sql(f"SELECT id FROM api_keys WHERE {among} AND revoked_at IS NULL"), args).fetchall()}
        return set(ids) - live

    def list_keys(self) -> list[ApiKey]:
        """All keys (without secrets)."""
        with self.db.read() as c:
            rows = c.execute("SELECT id, name, role, created_at, revoked_at FROM api_keys ORDER BY created_at").fetchall()
        return [ApiKey(*r) for r in rows]

    def revoke_key(self, key_id: str) -> None:
        """Stop accepting a key."""
        with self.db.tx() as c:
            cur = c.execute(
                self.dialect.sql("UPDATE api_keys SET revoked_at = ? WHERE id = ? AND revoked_at IS NULL"),
                (utcnow(), key_id),
            )
        if cur.rowcount == 0:
            raise NotFound(f"key {key_id!r} does not exist or is already revoked")
