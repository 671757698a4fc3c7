"""Two neighbouring regions cut from the bundled 2012 NAIP tile: a western part in the tile's own CRS (UTM 14N,
NAD83) and an eastern part, overlapping it by 1.2 km, reprojected into the next UTM zone west (13N, WGS84: its
grid is turned some 4.4 degrees), so that a flight from one into the other crosses working CRSs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rasterio
from affine import Affine
from rasterio.crs import CRS
from rasterio.warp import Resampling, calculate_default_transform, reproject
from support import NAIP_2012, naip_rgb, write_geotiff

TILE_CRS = CRS.from_epsg(26914)
EAST_CRS = CRS.from_epsg(32613)
WEST_COLS = (0, 480)  # tile columns (5 m px) of the western region: 2.4 km
EAST_COLS = (240, 934)  # ... of the eastern one: 3.5 km, the first 1.2 km shared with the western


def tile_transform() -> tuple[Affine, int, int]:
    """The 2012 tile's transform, width and height."""
    with rasterio.open(NAIP_2012) as src:
        return src.transform, src.width, src.height


def west_tif(out: Path) -> Path:
    """The western region's GeoTIFF (tile CRS, 5 m/px)."""
    transform, _, height = tile_transform()
    c0, c1 = WEST_COLS
    return write_geotiff(out, naip_rgb((c0, 0, c1 - c0, height)), TILE_CRS, transform @ Affine.translation(c0, 0))


def east_tif(out: Path) -> Path:
    """The eastern region's GeoTIFF, warped into UTM 13N at 5 m/px (nodata 0 around the turned tile)."""
    transform, _, height = tile_transform()
    c0, c1 = EAST_COLS
    data = naip_rgb((c0, 0, c1 - c0, height))
    src_transform = transform @ Affine.translation(c0, 0)
    left, top = src_transform.c, src_transform.f
    right, bottom = left + (c1 - c0) * src_transform.a, top + height * src_transform.e
    dst_transform, width, rows = calculate_default_transform(TILE_CRS, EAST_CRS, c1 - c0, height, left, bottom, right,
                                                             top, resolution=5.0)
    warped = np.zeros((3, rows, width), np.uint8)
    reproject(data, warped, src_transform=src_transform, src_crs=TILE_CRS, dst_transform=dst_transform,
              dst_crs=EAST_CRS, resampling=Resampling.bilinear, src_nodata=None, dst_nodata=0)
    return write_geotiff(out, warped, EAST_CRS, dst_transform, nodata=0)


def tile_x(col: float) -> float:
    """The tile-CRS easting of a tile column."""
    transform, _, _ = tile_transform()
    return float(transform.c + col * transform.a)
