"""The store tests run against both backends: `settings` (and so `stores`) is parametrized by backend."""

from __future__ import annotations

from pathlib import Path

import pytest
from support import make_settings

from app.config import Settings

BACKENDS = ("sqlite", "postgresql")


@pytest.fixture(params=BACKENDS)
def backend(request: pytest.FixtureRequest) -> str:
    """The store backend under test."""
    return str(request.param)


@pytest.fixture
def settings(tmp_path: Path, model_dir: Path, backend: str, request: pytest.FixtureRequest) -> Settings:
    """Settings over a fresh tmp data dir, and for PostgreSQL a fresh database of the session's server."""
    base = make_settings(tmp_path / "data", model_dir)
    if backend == "postgresql":
        return base.model_copy(update={"database_url": request.getfixturevalue("pg_url")})
    return base
