"""The grid of overlapping cells laid over a working raster, and its georeferencing."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from affine import Affine
from rasterio.crs import CRS
from rasterio.warp import transform as warp_transform

WGS84 = CRS.from_epsg(4326)


@dataclass(frozen=True)
class Grid:
    """Cells `cell_px` square every `stride_px` pixels from the raster's top-left corner."""

    transform: Affine  # working raster pixel -> working CRS (north-up, square pixels)
    crs: CRS
    width: int
    height: int
    cell_px: int
    stride_px: int

    @property
    def gsd_m(self) -> float:
        return float(self.transform.a)

    @property
    def rows(self) -> int:
        return max(0, (self.height - self.cell_px) // self.stride_px + 1)

    @property
    def cols(self) -> int:
        return max(0, (self.width - self.cell_px) // self.stride_px + 1)

    def cell_origin_px(self, row: int, col: int) -> tuple[int, int]:
        """Top-left pixel (x, y) of a cell."""
        return col * self.stride_px, row * self.stride_px

    def cell_center_px(self, row: int, col: int) -> tuple[float, float]:
        """Centre of a cell in pixel coordinates (x, y), pixel corners at integers."""
        x0, y0 = self.cell_origin_px(row, col)
        return x0 + self.cell_px / 2.0, y0 + self.cell_px / 2.0

    def px_to_crs(self, px: np.ndarray | float, py: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Pixel (x, y) to working-CRS metres."""
        t = self.transform
        return t.c + np.asarray(px) * t.a, t.f + np.asarray(py) * t.e

    def crs_to_px(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Working-CRS metres to pixel (x, y)."""
        t = self.transform
        return (np.asarray(x) - t.c) / t.a, (np.asarray(y) - t.f) / t.e

    def crs_to_cell(self, x: float, y: float) -> tuple[float, float]:
        """Fractional (row, col) of the cell whose centre is at working-CRS (x, y)."""
        px, py = self.crs_to_px(x, y)
        half = self.cell_px / 2.0
        return (float(py) - half) / self.stride_px, (float(px) - half) / self.stride_px


def to_wgs84(crs: CRS, x: np.ndarray | list[float], y: np.ndarray | list[float]) -> tuple[np.ndarray, np.ndarray]:
    """Working-CRS coordinates to (lon, lat) arrays."""
    lon, lat = warp_transform(crs, WGS84, list(np.atleast_1d(x)), list(np.atleast_1d(y)))
    return np.asarray(lon), np.asarray(lat)


def from_wgs84(crs: CRS, lon: np.ndarray | list[float], lat: np.ndarray | list[float]) -> tuple[np.ndarray, np.ndarray]:
    """(lon, lat) to working-CRS coordinates."""
    x, y = warp_transform(WGS84, crs, list(np.atleast_1d(lon)), list(np.atleast_1d(lat)))
    return np.asarray(x), np.asarray(y)


def utm_crs(lon: float, lat: float) -> CRS:
    """The WGS84 UTM zone CRS containing (lon, lat)."""
    zone = int((lon + 180.0) // 6.0) % 60 + 1
    return CRS.from_epsg((32600 if lat >= 0 else 32700) + zone)
