"""The grid of overlapping cells laid over a working raster, and its georeferencing."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from affine import Affine
from rasterio.crs import CRS
from rasterio.warp import transform as warp_transform

WGS84 = CRS.from_epsg(4326)
WGS84_A = 6378137.0  # semi-major axis, metres
WGS84_E2 = 6.69437999014e-3  # first eccentricity squared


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


class FastWgs84:
    """Working CRS -> (lon, lat) over one region, as a fitted cubic polynomial.

    Exact transforms cost a PROJ pipeline per call (milliseconds for custom CRSs); over a few
    kilometres a map projection is smooth enough for a cubic to agree to well under a millimetre.
    The fit is checked on held-out points and `exact` is used when it is not good enough.
    """

    MAX_ERROR_DEG = 1e-8  # ~1 mm

    def __init__(self, crs: CRS, x_range: tuple[float, float], y_range: tuple[float, float]) -> None:
        self.crs = crs
        self.x0, self.sx = (x_range[0] + x_range[1]) / 2, max((x_range[1] - x_range[0]) / 2, 1.0)
        self.y0, self.sy = (y_range[0] + y_range[1]) / 2, max((y_range[1] - y_range[0]) / 2, 1.0)
        u = np.linspace(-1, 1, 9)
        gx, gy = np.meshgrid(u, u)
        lon, lat = to_wgs84(crs, self.x0 + gx.ravel() * self.sx, self.y0 + gy.ravel() * self.sy)
        basis = self._basis(gx.ravel(), gy.ravel())
        self.coef_lon = np.linalg.lstsq(basis, lon, rcond=None)[0]
        self.coef_lat = np.linalg.lstsq(basis, lat, rcond=None)[0]
        self._lon, self._lat = [float(c) for c in self.coef_lon], [float(c) for c in self.coef_lat]
        v = np.array([-0.77, -0.31, 0.13, 0.58, 0.93])
        tx, ty = np.meshgrid(v, v[::-1])
        want_lon, want_lat = to_wgs84(crs, self.x0 + tx.ravel() * self.sx, self.y0 + ty.ravel() * self.sy)
        got = self._basis(tx.ravel(), ty.ravel())
        error = max(np.abs(got @ self.coef_lon - want_lon).max(), np.abs(got @ self.coef_lat - want_lat).max())
        self.exact = bool(error > self.MAX_ERROR_DEG)

    @staticmethod
    def _basis(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.stack([u**i * v**j for i in range(4) for j in range(4 - i)], axis=1)

    def __call__(self, x: float, y: float) -> tuple[float, float]:
        """(lon, lat) of one working-CRS point."""
        if self.exact:
            lon, lat = to_wgs84(self.crs, [x], [y])
            return float(lon[0]), float(lat[0])
        u, v = (x - self.x0) / self.sx, (y - self.y0) / self.sy
        terms = [u**i * v**j for i in range(4) for j in range(4 - i)]  # `_basis` of one point, in plain floats
        return (math.fsum(c * t for c, t in zip(self._lon, terms, strict=True)),
                math.fsum(c * t for c, t in zip(self._lat, terms, strict=True)))

    def convergence_deg(self, x: float, y: float, step_m: float = 100.0) -> float:
        """Grid convergence at working-CRS (x, y): the bearing of grid north, clockwise from true north, degrees.

        A bearing measured from grid north (the working raster's up) becomes one from true north by adding it:
        true = grid + convergence. Measured on the ellipsoid from the direction in which one step towards
        grid north moves the point (zero for a CRS whose grid north is true north).
        """
        lon0, lat0 = self(x, y)
        lon1, lat1 = self(x, y + step_m)
        phi = math.radians(lat0)
        w = math.sqrt(1.0 - WGS84_E2 * math.sin(phi) ** 2)
        east = math.radians(lon1 - lon0) * (WGS84_A / w) * math.cos(phi)  # prime-vertical radius
        north = math.radians(lat1 - lat0) * WGS84_A * (1.0 - WGS84_E2) / w**3  # meridian radius
        return math.degrees(math.atan2(east, north))
