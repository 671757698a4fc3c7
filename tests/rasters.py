"""Small GeoTIFFs, good and bad, that the ingestion and API tests feed to the service."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
from affine import Affine
from support import naip_rgb, write_geotiff

UTM_1M = Affine(1.0, 0, 487400.0, 0, -1.0, 5208000.0)


def good_tiff(path: Path) -> Path:
    """A valid 256 x 256 px UTM GeoTIFF."""
    return write_geotiff(path, naip_rgb(), "EPSG:32614", UTM_1M)


def text_file(path: Path) -> Path:
    """A CSV file named like a GeoTIFF."""
    path.write_text("id,lat,lon\n1,47.0,-99.1\n")
    return path


def zero_bytes(path: Path) -> Path:
    """An empty file."""
    path.write_bytes(b"")
    return path


def no_crs(path: Path) -> Path:
    """A GeoTIFF with a geotransform but no CRS."""
    return write_geotiff(path, naip_rgb(), None, UTM_1M)


def no_geotransform(path: Path) -> Path:
    """A GeoTIFF with a CRS but no geotransform."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # rasterio warns that the file is not georeferenced: that is the point
        return write_geotiff(path, naip_rgb(), "EPSG:32614", None)


def truncated(path: Path) -> Path:
    """The first half of a valid GeoTIFF."""
    good = good_tiff(path.with_name("whole.tif"))
    data = good.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


def all_nodata(path: Path) -> Path:
    """A GeoTIFF whose every pixel is nodata."""
    return write_geotiff(path, np.zeros((3, 256, 256), np.uint8), "EPSG:32614", UTM_1M, nodata=0)


def smaller_than_a_cell(path: Path) -> Path:
    """A valid 40 x 40 m map, smaller than one grid cell."""
    return write_geotiff(path, naip_rgb((300, 250, 40, 40)), "EPSG:32614", UTM_1M)


# (maker, words the error must contain, max_raster_pixels)
BAD_RASTERS: dict[str, tuple[Callable[[Path], Path], str, int]] = {
    "text": (text_file, "not a readable raster", 400_000_000),
    "zero-bytes": (zero_bytes, "not a readable raster", 400_000_000),
    "no-crs": (no_crs, "has no CRS", 400_000_000),
    "no-geotransform": (no_geotransform, "has no geotransform", 400_000_000),
    "truncated": (truncated, "corrupt or truncated", 400_000_000),
    "too-many-pixels": (good_tiff, "over the limit of 10000 px", 10_000),
    "all-nodata": (all_nodata, "no valid pixels", 400_000_000),
    "smaller-than-a-cell": (smaller_than_a_cell, "smaller than one cell", 400_000_000),
}
