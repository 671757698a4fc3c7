"""Tests of what only the PostgreSQL backend has: `stores` and `settings` are on a fresh PostgreSQL database."""

from __future__ import annotations

import pytest


@pytest.fixture
def backend() -> str:
    """Always PostgreSQL here."""
    return "postgresql"
