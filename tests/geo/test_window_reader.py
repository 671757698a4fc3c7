"""Windows of a working raster read block by block: bit-identical to slicing the whole raster, memory bounded."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rasterio
from affine import Affine
from support import NAIP_2012, write_geotiff

from app.geo.raster import build_working_raster, read_working_raster
from app.geo.window_reader import WindowReader


@pytest.fixture(scope="module")
def working(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The 2012 NAIP map's working raster at 4 m/px (1168 x 904 px: several 512 px blocks, ragged edges)."""
    out = tmp_path_factory.mktemp("window") / "g1.tif"
    build_working_raster(NAIP_2012, out, 4.0, 10**8)
    return out


def test_the_working_raster_is_a_tiled_overviewed_cog(working: Path) -> None:
    with rasterio.open(working) as ds:
        assert ds.block_shapes[0] == (512, 512) and ds.overviews(1) and ds.count == 4
        assert ds.profile["tiled"] and ds.width > 1024 and ds.height > 512


def test_windows_are_bit_identical_to_slices_of_the_whole_raster(working: Path) -> None:
    rgb, valid, transform, crs = read_working_raster(working)
    h, w = valid.shape
    reader = WindowReader(str(working), 3 * 2**20)  # three blocks: windows evict and re-read blocks
    assert (reader.width, reader.height, reader.transform, reader.crs) == (w, h, transform, crs)
    rng = np.random.default_rng(11)
    boxes = [(0, 0, w, h), (w - 7, h - 5, w + 40, h + 40), (-30, -20, 9, 13), (511, 511, 513, 513),
             (100, 600, 100, 700), (w + 5, 0, w + 50, 10)]
    boxes += [(int(x), int(y), int(x + rng.integers(1, 700)), int(y + rng.integers(1, 700)))
              for x, y in zip(rng.integers(-100, w, 40), rng.integers(-100, h, 40), strict=True)]
    for x0, y0, x1, y1 in boxes:
        cx0, cy0 = max(0, x0), max(0, y0)
        window = reader.rgb(x0, y0, x1, y1)
        expected = rgb[cy0:y1, cx0:x1]
        assert window.shape == expected.shape and window.dtype == np.uint8 and window.flags.c_contiguous
        np.testing.assert_array_equal(window, expected)
        np.testing.assert_array_equal(reader.valid(x0, y0, x1, y1), valid[cy0:y1, cx0:x1])
        assert reader.cached_bytes <= reader.cache_bytes
    assert reader.misses > 6 and reader.hits > 0
    rows, cols = rng.integers(0, h, 500), rng.integers(0, w, 500)
    np.testing.assert_array_equal(reader.valid_at(rows, cols), valid[rows, cols])
    assert not valid.all() and valid.any()  # the NAIP map warped to UTM has nodata corners to tell apart
    reader.close()


def test_the_cache_holds_at_most_its_bytes_and_serves_repeats(working: Path) -> None:
    block = 4 * 512 * 512
    reader = WindowReader(str(working), 2 * block)
    reader.rgb(0, 0, 1100, 600)  # six blocks touched, row by row
    assert 0 < reader.cached_bytes <= 2 * block and reader.misses == 6
    reader.rgb(1000, 520, 1100, 600)  # the last two blocks read are still there
    assert reader.misses == 6 and reader.hits == 2
    reader.rgb(0, 0, 10, 10)  # the first one is not
    assert reader.misses == 7
    none = WindowReader(str(working), 0)
    np.testing.assert_array_equal(none.rgb(0, 0, 50, 50), reader.rgb(0, 0, 50, 50))
    assert none.cached_bytes == 0


def test_a_file_that_is_not_a_working_raster_is_refused(tmp_path: Path) -> None:
    path = write_geotiff(tmp_path / "rgb.tif", np.zeros((3, 16, 16), np.uint8), "EPSG:32614",
                         Affine(1.0, 0, 487400.0, 0, -1.0, 5208000.0))
    with pytest.raises(ValueError, match="4 uint8 bands"):
        WindowReader(str(path), 2**20)


def test_shrunk_crops_read_in_strips_equal_the_shrunk_whole_crop(working: Path) -> None:
    """The localizability's look-alike windows (5 x 5 cells, read shrunk a strip at a time) are the crops of
    the whole raster shrunk at once, also where they are clipped by the raster's edges."""
    from app.geo.blocks import CellWindows
    from workers.generation import ArrayCrops

    rgb = read_working_raster(working)[0]
    whole = ArrayCrops(rgb)
    with CellWindows(str(working)) as windows:
        for x0, y0, n, shrink in [(0, 0, 700, 7), (900, 300, 600, 31), (13, 600, 1000, 3), (0, 0, 40, 1)]:
            got, want = windows.shrunk(x0, y0, n, shrink), whole.shrunk(x0, y0, n, shrink)
            assert got.shape == want.shape and got.size > 0
            assert np.array_equal(got, want)
