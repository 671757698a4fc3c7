"""API keys: hashed at rest, verified, revoked."""

from __future__ import annotations

import pytest

from app.config import Settings
from app.errors import NotFound
from app.store import Stores
from store.backends import run_sql


def test_key_secret_is_not_stored_and_verifies(stores: Stores, settings: Settings) -> None:
    key, secret = stores.keys.create_key("gs-1", "station")
    assert secret.startswith("vnps_") and len(secret) > 40
    assert stores.keys.verify_key(secret) == key
    assert stores.keys.verify_key(secret + "x") is None
    [(stored,)] = run_sql(stores, "SELECT key_hash FROM api_keys WHERE id = ?", key.id)
    assert stored != secret and len(stored) == 64
    if stores.db.backend == "sqlite":  # not in the file's bytes either
        with stores.db.read() as c:  # outside a transaction
            c.execute("PRAGMA wal_checkpoint(FULL)")
        raw = settings.files.db.read_bytes() + settings.files.db.with_name("vnps.db-wal").read_bytes()
    else:  # nor in any column of any row
        raw = repr(run_sql(stores, "SELECT * FROM api_keys")).encode()
    assert secret.encode() not in raw
    assert secret[5:].encode() not in raw


def test_revoked_key_no_longer_verifies(stores: Stores) -> None:
    key, secret = stores.keys.create_key("op", "operator")
    other, other_secret = stores.keys.create_key("gs", "station")
    stores.keys.revoke_key(key.id)
    assert stores.keys.verify_key(secret) is None
    assert stores.keys.verify_key(other_secret) == other
    listed = {k.id: k for k in stores.keys.list_keys()}
    assert listed[key.id].revoked_at is not None and listed[other.id].revoked_at is None
    with pytest.raises(NotFound):
        stores.keys.revoke_key(key.id)


def test_unknown_role_is_refused(stores: Stores) -> None:
    with pytest.raises(ValueError, match="role"):
        stores.keys.create_key("x", "admin")  # type: ignore[arg-type]
