"""Fixtures the API tests share."""

from __future__ import annotations

import pytest

from app.config import Settings
from app.store import open_stores


@pytest.fixture
def pending_region(settings: Settings) -> str:
    """A region that exists but has not been ingested (requests about it get past the region's lookup and
    stop at its readiness, after their own fields are checked)."""
    stores = open_stores(settings)
    region_id = stores.regions.create_region("pending", {}).id
    stores.close()
    return region_id
