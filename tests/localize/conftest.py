"""Fixtures for the localize tests: the bundled NAIP rasters and one engine over the ingested 2012 map."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from support import NAIP_2012, NAIP_2020

from app.config import Settings
from app.localize.context import RegionContext
from app.localize.engine import Engine
from app.runtime.encoder import Encoders
from app.sim.flight import load_rgb
from app.store import Stores, open_stores
from app.store.models import Region

from .imagery import Raster


@pytest.fixture(scope="session")
def map_2012() -> Raster:
    """The map: NAIP 2012, 5 m/px, 934 x 723, EPSG:26914."""
    return Raster(*load_rgb(NAIP_2012))


@pytest.fixture(scope="session")
def map_2020() -> Raster:
    """The same tile eight years later (its origin sits 1 m west and 1 m north of 2012's)."""
    return Raster(*load_rgb(NAIP_2020))


@pytest.fixture(scope="session")
def naip_stores(naip_region: tuple[Settings, Region]) -> Iterator[Stores]:
    """Stores over the shared ingested NAIP data dir (read only), closed at the end."""
    opened = open_stores(naip_region[0])
    yield opened
    opened.close()


@pytest.fixture(scope="session")
def engine(naip_region: tuple[Settings, Region], naip_stores: Stores, encoders: Encoders) -> Engine:
    """One engine over the ingested region for the whole session."""
    return Engine(naip_region[0], naip_stores.regions, encoders)


@pytest.fixture(scope="session")
def region_id(naip_region: tuple[Settings, Region]) -> str:
    """Id of the ingested 2012 region."""
    return naip_region[1].id


@pytest.fixture(scope="session")
def ctx(engine: Engine, region_id: str) -> RegionContext:
    """The ready region's context (grid, working raster, PCA, whole-map orientation field)."""
    return engine.cache.get(region_id)
