"""Ingestion of real small GeoTIFFs in several CRSs, band counts, dtypes, nodata/mask and layouts."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rasterio
from affine import Affine
from rasterio.warp import transform_bounds
from support import NAIP_2012, ingest, write_geotiff

from app.config import Settings
from app.geo.grid import Grid, from_wgs84
from app.geo.raster import read_working_raster
from app.runtime.encoder import Encoders
from app.store import Stores
from workers.ingest import plan_cells

LON0, LAT0 = -99.16, 47.03  # top-left corner, inside the NAIP area (UTM zone 14)


@dataclass(frozen=True)
class Case:
    """One kind of GeoTIFF to write and ingest."""

    name: str
    crs: str
    bands: int
    dtype: str
    working_crs: str
    profile: dict[str, Any] = field(default_factory=dict)
    nodata_strip: bool = False  # the left quarter holds the nodata value
    mask_strip: bool = False  # the left quarter is masked out by an internal mask
    overviews: bool = False


def transform_for(crs: str) -> Affine:
    """A ~1 m/px north-up transform at the test location in `crs`."""
    if crs == "EPSG:4326":
        return Affine(1.3e-5, 0, LON0, 0, -9e-6, LAT0)
    x, y = from_wgs84(rasterio.crs.CRS.from_string(crs), [LON0], [LAT0])
    size = 1.5 if crs == "EPSG:3857" else 1.0  # 3857 metres are 1 / cos(47 deg) ground metres here
    return Affine(size, 0, float(x[0]), 0, -size, float(y[0]))


def pixels(case: Case) -> np.ndarray:
    """Real NAIP pixels in the case's band count and dtype (bands x 256 x 256)."""
    with rasterio.open(NAIP_2012) as src:
        data = src.read([1, 2, 3, 4][: case.bands] if case.bands != 1 else [2],
                        window=rasterio.windows.Window(300, 250, 256, 256))
    if case.dtype == "uint16":
        return data.astype(np.uint16) * 40 + 500
    if case.dtype == "float32":
        return data.astype(np.float32) / 255.0 * 0.4
    return data


CASES = [
    Case("4326-rgb-u8-striped", "EPSG:4326", 3, "uint8", "EPSG:32614"),
    Case("3857-gray-u16-tiled-ovr", "EPSG:3857", 1, "uint16", "EPSG:32614",  # Mercator metres are not ground metres
         dict(tiled=True, blockxsize=128, blockysize=128), overviews=True),
    Case("utm-4band-f32-nodata", "EPSG:32614", 4, "float32", "EPSG:32614", dict(nodata=-9999.0), nodata_strip=True),
    Case("utm-rgb-u8-mask-tiled", "EPSG:32614", 3, "uint8", "EPSG:32614",
         dict(tiled=True, blockxsize=64, blockysize=64, compress="deflate"), mask_strip=True),
    Case("4326-4band-u16-ovr", "EPSG:4326", 4, "uint16", "EPSG:32614", overviews=True),
    Case("3857-rgb-f32-nan-nodata", "EPSG:3857", 3, "float32", "EPSG:32614", dict(nodata=float("nan")),
         nodata_strip=True),
]


def write_case(case: Case, folder: Path) -> Path:
    """Write the case's GeoTIFF (with its nodata, mask and overviews)."""
    data = pixels(case)
    if case.nodata_strip:
        data[:, :, :64] = case.profile["nodata"]
    path = folder / f"{case.name}.tif"
    with rasterio.Env(GDAL_TIFF_INTERNAL_MASK=True):
        write_geotiff(path, data, case.crs, transform_for(case.crs), **case.profile)
        if case.mask_strip or case.overviews:
            with rasterio.open(path, "r+") as ds:
                if case.mask_strip:
                    mask = np.full((256, 256), 255, np.uint8)
                    mask[:, :64] = 0
                    ds.write_mask(mask)
                if case.overviews:
                    ds.build_overviews([2, 4])
    with rasterio.open(path) as ds:  # the file is what the case says
        assert ds.count == case.bands and ds.dtypes[0] == case.dtype
        assert (ds.block_shapes[0][0] == ds.block_shapes[0][1]) == bool(case.profile.get("tiled"))
        assert bool(ds.overviews(1)) == case.overviews
        if case.mask_strip:
            assert ds.mask_flag_enums[0] == [rasterio.enums.MaskFlags.per_dataset]
    return path


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_ingest_geotiff_variant(case: Case, tmp_path: Path, stores: Stores, settings: Settings,
                                encoders: Encoders) -> None:
    path = write_case(case, tmp_path)
    region, job = ingest(stores, settings, encoders, path, case.name)
    assert job.state == "succeeded", job.error
    assert region.state == "ready" and region.error is None
    assert region.crs == case.working_crs
    assert region.cells > 0
    with rasterio.open(path) as ds:
        west, south, east, north = transform_bounds(ds.crs, "EPSG:4326", *ds.bounds)
    assert region.bounds is not None
    b = region.bounds
    for got, want in ((b.west, west), (b.south, south), (b.east, east), (b.north, north)):
        assert got == pytest.approx(want, abs=6e-5)  # ~5 m: a pixel or two of the warp
    rgb, valid, transform, crs = read_working_raster(Path(region.raster_path or ""))
    assert crs.to_string() == case.working_crs and rgb.dtype == np.uint8 and rgb.shape[2] == 3
    assert transform.a == pytest.approx(region.gsd_m) and transform.e == pytest.approx(-region.gsd_m)
    grid = Grid(transform, crs, rgb.shape[1], rgb.shape[0], round(region.cell_size_m / region.gsd_m),
                round(region.stride_m / region.gsd_m))
    assert region.cells == len(plan_cells(grid, valid).positions)
    lo, hi = np.percentile(rgb[valid], [2, 98])
    assert hi - lo > 100, "the working raster lost the image's contrast"  # uint16/float32 stretched to 8 bit
    if case.crs != "EPSG:4326":  # same grid orientation: the valid share is the source's
        expected = 0.75 if (case.nodata_strip or case.mask_strip) else 1.0
        assert valid.mean() == pytest.approx(expected, abs=0.03)
    if case.nodata_strip or case.mask_strip:  # a point in the left strip is transparent, one right of it is not
        src_t = transform_for(case.crs)
        for col, want in ((20, False), (200, True)):
            sx, sy = src_t @ (col, 128)
            wx, wy = rasterio.warp.transform(case.crs, crs, [sx], [sy])
            px, py = ~transform @ (wx[0], wy[0])
            assert bool(valid[int(py), int(px)]) is want
        assert np.all(rgb[~valid] == 0)

