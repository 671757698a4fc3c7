"""Shared fixtures: encoder model dirs, settings over tmp data dirs, small real GeoTIFFs, a shared NAIP region."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from affine import Affine
from postgres_server import TestServer
from support import (
    DEMO_ALTITUDES,
    NAIP_2012,
    SHIPPED_MODELS,
    build_tiny_encoders,
    ingest,
    make_settings,
    naip_rgb,
    shipped_models_present,
    write_geotiff,
)

from app.config import Settings
from app.runtime.encoder import Encoders
from app.store import Stores, open_stores
from app.store.models import Region


@pytest.fixture(scope="session")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shipped encoders when present, else a tiny random ONNX pair in a tmp dir."""
    if shipped_models_present():
        return SHIPPED_MODELS
    return build_tiny_encoders(tmp_path_factory.mktemp("models"))


@pytest.fixture(scope="session")
def shipped_model_dir() -> Path:
    """The trained encoders; skips the test when they have not been exported yet."""
    if not shipped_models_present():
        pytest.skip(f"shipped models missing ({SHIPPED_MODELS}/manifest.json): accuracy needs the trained encoders")
    return SHIPPED_MODELS


@pytest.fixture(scope="session")
def encoders(model_dir: Path) -> Encoders:
    """One encoder pair for the whole session (loaded lazily)."""
    return Encoders(model_dir, threads=1)


@pytest.fixture
def settings(tmp_path: Path, model_dir: Path) -> Settings:
    """Settings over a fresh tmp data dir."""
    return make_settings(tmp_path / "data", model_dir)


@pytest.fixture(scope="session")
def pg_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestServer]:
    """A PostgreSQL + pgvector server for the session, started on first use (a failure to start fails the test)."""
    server = TestServer(tmp_path_factory.mktemp("pg"))
    yield server
    server.stop()


@pytest.fixture
def pg_url(pg_server: TestServer) -> Iterator[str]:
    """The URL of a fresh database of the test server, dropped afterwards."""
    url = pg_server.create_database()
    yield url
    pg_server.drop_database(url)


@pytest.fixture
def stores(settings: Settings) -> Iterator[Stores]:
    """The migrated stores of `settings`, closed afterwards."""
    opened = open_stores(settings)
    yield opened
    opened.close()


@pytest.fixture(scope="session")
def small_geotiff(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 256 x 256 px, 1 m/px UTM 14N GeoTIFF of real NAIP imagery (a map a few cells wide)."""
    out = tmp_path_factory.mktemp("small") / "small.tif"
    return write_geotiff(out, naip_rgb(), "EPSG:32614", Affine(1.0, 0, 487400.0, 0, -1.0, 5208000.0))


NAIP_CROP = (200, 150, 520, 420)  # col, row, width, height of the 2012 NAIP tile (5 m/px)


def _naip_crop(out: Path, source: Path) -> Path:
    """NAIP_CROP of one bundled NAIP date, georeferenced (the tile is EPSG:26914 at 5 m/px)."""
    col, row = NAIP_CROP[0], NAIP_CROP[1]
    transform = Affine(5.0, 0, 485900.0 + 5.0 * col, 0, -5.0, 5209245.0 - 5.0 * row)
    return write_geotiff(out, naip_rgb(NAIP_CROP, source), "EPSG:26914", transform)


@pytest.fixture(scope="session")
def crop_tif(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 2.6 x 2.1 km crop of the bundled 2012 NAIP map (big enough to adapt on, quick to ingest)."""
    return _naip_crop(tmp_path_factory.mktemp("crop") / "crop.tif", NAIP_2012)


@pytest.fixture(scope="session")
def crop_2016_tif(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same crop from the 2016 NAIP date: another map of that region."""
    return _naip_crop(tmp_path_factory.mktemp("crop16") / "crop16.tif", next(NAIP_2012.parent.glob("*_20160816.tif")))


@pytest.fixture(scope="session")
def naip_region(tmp_path_factory: pytest.TempPathFactory, model_dir: Path, encoders: Encoders) -> tuple[Settings, Region]:
    """The bundled 2012 NAIP map ingested once per session (default layout plus altitudes 380-480 m).

    Tests must not change its regions (they open their own stores, apps or servers on it; adding API keys is fine).
    """
    settings = make_settings(tmp_path_factory.mktemp("naip-data"), model_dir)
    opened = open_stores(settings)
    try:
        region, job = ingest(opened, settings, encoders, NAIP_2012, "naip-2012",
                             altitude_m_min=DEMO_ALTITUDES[0], altitude_m_max=DEMO_ALTITUDES[1])
    finally:
        opened.close()
    assert job.state == "succeeded", job.error
    return settings, region


@pytest.fixture(scope="session")
def neighbour_regions(tmp_path_factory: pytest.TempPathFactory, model_dir: Path,
                      encoders: Encoders) -> tuple[Settings, Region, Region]:
    """Two neighbouring regions of the 2012 NAIP tile (tests/neighbours.py: west in UTM 14N, east in 13N, 1.2 km
    shared), ingested once per session in a data dir of their own: (settings, west, east)."""
    from neighbours import east_tif, west_tif

    out = tmp_path_factory.mktemp("neighbours")
    settings = make_settings(out / "data", model_dir)
    opened = open_stores(settings)
    try:
        regions = []
        for name, tif in (("west", west_tif(out / "west.tif")), ("east", east_tif(out / "east.tif"))):
            region, job = ingest(opened, settings, encoders, tif, name,
                                 altitude_m_min=DEMO_ALTITUDES[0], altitude_m_max=DEMO_ALTITUDES[1])
            assert job.state == "succeeded", job.error
            regions.append(region)
    finally:
        opened.close()
    return settings, regions[0], regions[1]
