"""Working-raster locations: the data directory, or an object-storage prefix named only by the settings."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rasterio.shutil
from pydantic import ValidationError
from support import NAIP_2012

from app.config import Settings
from app.geo.raster import build_working_raster, read_working_raster
from app.geo.raster_store import RasterStore, gdal_prefix
from app.geo.window_reader import WindowReader
from app.store.models import Region


@pytest.mark.parametrize("url", ["s3://vnps-rasters", "s3://my.bucket-1/rasters/prod", "s3://abc/a_b/c.d/"])
def test_an_s3_prefix_is_accepted(url: str, tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path, raster_url=url)
    assert settings.raster_url == url.rstrip("/")
    assert RasterStore.of(settings).remote("r1", 3) == gdal_prefix(url) + "/r1/g3.tif"
    assert gdal_prefix(url).startswith("/vsis3/") and "//" not in gdal_prefix(url)


@pytest.mark.parametrize("url", [
    "/vsis3/bucket/p", "http://example.com/x", "s3://", "s3://Upper/p", "s3://b/../etc", "s3://bucket/./p",
    "s3://bucket/p?x=1", "s3://bucket/p q", "file:///etc", "s3://ab", "/tmp/rasters", "s3://bucket//p",
])
def test_anything_else_is_refused(url: str, tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match="VNPS_RASTER_URL"):
        Settings(data_dir=tmp_path, raster_url=url)


def test_without_a_prefix_the_published_path_is_read(tmp_path: Path) -> None:
    store = RasterStore.of(Settings(data_dir=tmp_path))
    region = Region(id="r1", name="n", state="ready", created_at="", updated_at="", generation=2,
                    raster_path=str(tmp_path / "g2.tif"))
    assert store.remote("r1", 2) is None and store.location(region) == str(tmp_path / "g2.tif")
    store.upload(tmp_path / "missing.tif", "r1", 2)  # nothing to do
    store.remove("r1", range(1, 3))


def test_an_uploaded_raster_is_read_back_window_for_window_and_removed(tmp_path: Path) -> None:
    local = tmp_path / "g1.tif"
    build_working_raster(NAIP_2012, local, 10.0, 10**8)
    store = RasterStore("/vsimem/vnps-test-rasters")  # GDAL's in-memory file system stands in for /vsis3/
    store.upload(local, "r1", 1)
    region = Region(id="r1", name="n", state="ready", created_at="", updated_at="", generation=1,
                    raster_path=str(local))
    remote = store.location(region)
    assert remote == "/vsimem/vnps-test-rasters/r1/g1.tif" and rasterio.shutil.exists(remote)
    rgb, valid, _, _ = read_working_raster(local)
    reader = WindowReader(remote, 2**20)
    np.testing.assert_array_equal(reader.rgb(0, 0, reader.width, reader.height), rgb)
    np.testing.assert_array_equal(reader.valid(30, 40, 200, 90), valid[40:90, 30:200])
    reader.close()
    store.remove("r1", range(1, 2))
    assert not rasterio.shutil.exists(remote)
