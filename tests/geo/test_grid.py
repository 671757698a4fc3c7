"""Grid georeferencing: cell centres in WGS84 land on the right pixels of the working raster."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from affine import Affine
from rasterio.crs import CRS
from support import ingest, naip_rgb, write_geotiff

from app.config import Settings
from app.geo.grid import Grid, from_wgs84, to_wgs84, utm_crs
from app.geo.raster import read_working_raster
from app.runtime.encoder import Encoders
from app.store import Stores

SRC = Affine(1.3e-5, 0, -99.16, 0, -9e-6, 47.03)  # EPSG:4326, about 1 m/px: ingestion warps it to UTM
MARKER = (170, 90)  # source pixel (col, row) of the top-left of a 3 x 3 white marker


def test_utm_zone() -> None:
    assert utm_crs(-99.15, 47.0) == CRS.from_epsg(32614)
    assert utm_crs(24.9, 60.2) == CRS.from_epsg(32635)
    assert utm_crs(151.2, -33.9) == CRS.from_epsg(32756)


def test_grid_counts_and_pixel_crs_round_trip() -> None:
    grid = Grid(Affine(5.0, 0, 485900.0, 0, -5.0, 5209245.0), CRS.from_epsg(26914), 934, 723, 64, 16)
    assert (grid.rows, grid.cols) == ((723 - 64) // 16 + 1, (934 - 64) // 16 + 1) == (42, 55)
    assert grid.cell_center_px(2, 3) == (3 * 16 + 32, 2 * 16 + 32)
    x, y = grid.px_to_crs(80.0, 64.0)
    assert (float(x), float(y)) == (485900.0 + 400.0, 5209245.0 - 320.0)
    assert grid.crs_to_cell(float(x), float(y)) == pytest.approx((2.0, 3.0))
    lon, lat = to_wgs84(grid.crs, [float(x)], [float(y)])
    bx, by = from_wgs84(grid.crs, lon, lat)
    assert float(bx[0]) == pytest.approx(float(x), abs=1e-6) and float(by[0]) == pytest.approx(float(y), abs=1e-6)


def marked_raster(path: Path) -> Path:
    """Darkened real imagery in EPSG:4326 with one bright 3 x 3 px marker."""
    data = (naip_rgb((300, 250, 256, 256)) // 2).astype(np.uint8)
    col, row = MARKER
    data[:, row : row + 3, col : col + 3] = 255
    return write_geotiff(path, data, "EPSG:4326", SRC)


def test_cell_centres_and_marker_land_on_the_working_raster(tmp_path: Path, stores: Stores, settings: Settings,
                                                            encoders: Encoders) -> None:
    region, job = ingest(stores, settings, encoders, marked_raster(tmp_path / "marked.tif"))
    assert job.state == "succeeded", job.error
    rgb, valid, transform, crs = read_working_raster(Path(region.raster_path or ""))
    assert crs == CRS.from_epsg(32614)
    grid = Grid(transform, crs, rgb.shape[1], rgb.shape[0], round(region.cell_size_m / region.gsd_m),
                round(region.stride_m / region.gsd_m))
    cells = stores.regions.cells(region.id)
    assert len(cells) == region.cells > 0
    # every cell's stored WGS84 centre maps back onto its grid centre pixel
    xs, ys = from_wgs84(crs, [c.lon for c in cells], [c.lat for c in cells])
    px, py = grid.crs_to_px(xs, ys)
    centres = np.array([grid.cell_center_px(c.row, c.col) for c in cells])
    assert np.abs(px - centres[:, 0]).max() < 0.5 and np.abs(py - centres[:, 1]).max() < 0.5
    np.testing.assert_allclose(xs, [c.x for c in cells], atol=0.01)
    # the marker's known WGS84 position lands where the marker is in the working raster
    lon, lat = SRC @ (MARKER[0] + 1.5, MARKER[1] + 1.5)
    mx, my = from_wgs84(crs, [lon], [lat])
    expect_px, expect_py = (float(v[0]) for v in grid.crs_to_px(mx, my))
    bright = np.clip(rgb.astype(float).mean(axis=2) - 140.0, 0, None)
    yy, xx = np.mgrid[: rgb.shape[0], : rgb.shape[1]]
    found = ((bright * (xx + 0.5)).sum() / bright.sum(), (bright * (yy + 0.5)).sum() / bright.sum())
    assert abs(found[0] - expect_px) < 0.5 and abs(found[1] - expect_py) < 0.5, (found, (expect_px, expect_py))
    # the cell whose stored centre is nearest the marker holds it at the offset the coordinates predict
    nearest = min(cells, key=lambda c: (c.lon - lon) ** 2 + (c.lat - lat) ** 2)
    x0, y0 = grid.cell_origin_px(nearest.row, nearest.col)
    crop = rgb[y0 : y0 + grid.cell_px, x0 : x0 + grid.cell_px].mean(axis=2)
    iy, ix = np.unravel_index(np.argmax(crop), crop.shape)
    cx, cy = grid.crs_to_px(nearest.x, nearest.y)
    offset = (expect_px - float(cx) + grid.cell_px / 2, expect_py - float(cy) + grid.cell_px / 2)
    assert abs(ix + 0.5 - offset[0]) <= 1.5 and abs(iy + 0.5 - offset[1]) <= 1.5
