"""Web Mercator XYZ tiles rendered from a working raster (no HTTP here; the API wraps it).

Tiles are 256 px squares of EPSG:3857 in the usual XYZ scheme (y grows southwards). A tile is warped
from the working raster with GDAL (WarpedVRT), reading the COG overview whose resolution is just finer
than the tile's, so zoomed-out tiles cost about as much as zoomed-in ones. Pixels outside the data are
transparent (the working raster's alpha band, warped with the colours).
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from pathlib import Path

import cv2
import numpy as np
import rasterio
from affine import Affine
from rasterio.crs import CRS
from rasterio.enums import Resampling
from rasterio.errors import RasterioIOError
from rasterio.vrt import WarpedVRT
from rasterio.warp import transform_bounds

from app.errors import NotFound
from app.store.models import Bounds

TILE_SIZE = 256
WEB_MERCATOR = CRS.from_epsg(3857)
ORIGIN_M = math.pi * 6378137.0  # half the width of the Web Mercator square
MAX_LAT = 85.0511287798066
OVERZOOM = 2  # zoom levels served past the raster's native resolution
UNDERZOOM = 8  # zoom levels served below it (a 1000 px map is a few pixels by then)


def tile_bounds_mercator(z: int, x: int, y: int) -> tuple[float, float, float, float]:
    """(left, bottom, right, top) of tile z/x/y in EPSG:3857 metres."""
    size = 2 * ORIGIN_M / 2**z
    left, top = -ORIGIN_M + x * size, ORIGIN_M - y * size
    return left, top - size, left + size, top


def tile_bounds_wgs84(z: int, x: int, y: int) -> Bounds:
    """The WGS84 box of tile z/x/y."""
    n = 2**z

    def lat(row: int) -> float:
        return math.degrees(math.atan(math.sinh(math.pi * (1 - 2 * row / n))))

    return Bounds(west=x / n * 360 - 180, south=lat(y + 1), east=(x + 1) / n * 360 - 180, north=lat(y))


def lonlat_to_pixel(lon: float, lat: float, z: int) -> tuple[float, float]:
    """Global pixel coordinates (x, y) of a WGS84 point at zoom z; the tile is (x // 256, y // 256)."""
    lat = max(-MAX_LAT, min(MAX_LAT, lat))
    n = 2**z * TILE_SIZE
    s = math.sin(math.radians(lat))
    return (lon + 180) / 360 * n, (0.5 - math.log((1 + s) / (1 - s)) / (4 * math.pi)) * n


def native_zoom(gsd_m: float, lat: float) -> float:
    """The (fractional) zoom whose ground resolution at `lat` equals `gsd_m` metres per pixel."""
    ground_width = 2 * ORIGIN_M * math.cos(math.radians(lat))
    return math.log2(ground_width / (TILE_SIZE * gsd_m))


def zoom_range(gsd_m: float, bounds: Bounds) -> tuple[int, int]:
    """(min, max) zoom served for a raster of `gsd_m` over `bounds`."""
    nz = native_zoom(gsd_m, (bounds.south + bounds.north) / 2)
    return max(0, math.floor(nz) - UNDERZOOM), max(0, math.ceil(nz) + OVERZOOM)


def valid_tile(z: int, x: int, y: int) -> bool:
    """Whether z/x/y names a tile of the XYZ pyramid at all."""
    return z >= 0 and 0 <= x < 2**z and 0 <= y < 2**z


def tile_overlaps(bounds: Bounds, z: int, x: int, y: int) -> bool:
    """Whether tile z/x/y and `bounds` share an area (touching edges do not count, as in Leaflet)."""
    t = tile_bounds_wgs84(z, x, y)
    return t.west < bounds.east and bounds.west < t.east and t.south < bounds.north and bounds.south < t.north


def _overview_level(ds: rasterio.DatasetReader, tile_bounds: tuple[float, float, float, float]) -> int | None:
    """The coarsest overview still at least as fine as the tile (None: full resolution)."""
    left, bottom, right, top = transform_bounds(WEB_MERCATOR, ds.crs, *tile_bounds)
    ratio = min(right - left, top - bottom) / TILE_SIZE / abs(ds.transform.a)
    level = None
    for i, factor in enumerate(ds.overviews(1)):
        if factor <= ratio:
            level = i
    return level


def render_tile(path: Path | str, z: int, x: int, y: int, size: int = TILE_SIZE) -> np.ndarray:
    """Tile z/x/y of an RGBA working raster as a size x size x 4 uint8 array (alpha 0 outside data)."""
    tile_bounds = tile_bounds_mercator(z, x, y)
    try:
        with rasterio.open(path) as ds:
            level = _overview_level(ds, tile_bounds)
        opened = rasterio.open(path) if level is None else rasterio.open(path, overview_level=level)
    except RasterioIOError as exc:  # the region was deleted or re-ingested meanwhile
        raise NotFound(f"the imagery at {path} is gone: {exc}") from exc
    with opened as src:
        left, bottom, right, top = transform_bounds(WEB_MERCATOR, src.crs, *tile_bounds)
        shrink = min(right - left, top - bottom) / size / abs(src.transform.a)
        res = (tile_bounds[2] - tile_bounds[0]) / size
        with WarpedVRT(
            src, crs=WEB_MERCATOR, transform=Affine(res, 0, tile_bounds[0], 0, -res, tile_bounds[3]),
            width=size, height=size, add_alpha=src.count != 4,  # RGBA working rasters bring their own alpha
            resampling=Resampling.average if shrink > 1.25 else Resampling.bilinear,
        ) as vrt:
            data = vrt.read()
    colour = data[:3] if data.shape[0] >= 4 else np.repeat(data[:1], 3, axis=0)
    return np.ascontiguousarray(np.concatenate([colour, data[-1:]]).transpose(1, 2, 0))


def encode_png(rgba: np.ndarray) -> bytes:
    """PNG bytes of an H x W x 4 RGBA array."""
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA), [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


class TileRenderer:
    """Renders PNG tiles, keeps the most recent in an LRU cache (bounded in bytes), caps concurrent renders."""

    def __init__(self, max_bytes: int = 64 * 2**20, max_parallel: int = 2) -> None:
        self.max_bytes = max_bytes
        self._cache: OrderedDict[Hashable, bytes] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()
        self._slots = threading.BoundedSemaphore(max_parallel)
        self.hits = 0
        self.misses = 0

    def png(self, key: Hashable, path: Path | str, z: int, x: int, y: int) -> bytes:
        """The tile's PNG, from the cache when `key` was rendered before (key it by raster generation)."""
        return self.cached(key, lambda: render_tile(path, z, x, y))

    def cached(self, key: Hashable, render: Callable[[], np.ndarray]) -> bytes:
        """The PNG of `render()`'s RGBA array, from the cache when `key` was rendered before."""
        with self._lock:
            if key in self._cache:
                self._cache.move_to_end(key)
                self.hits += 1
                return self._cache[key]
            self.misses += 1
        with self._slots:
            data = encode_png(render())
        with self._lock:
            if key not in self._cache:
                self._cache[key] = data
                self._bytes += len(data)
            while self._bytes > self.max_bytes and self._cache:
                _, dropped = self._cache.popitem(last=False)
                self._bytes -= len(dropped)
        return data

    def __len__(self) -> int:
        return len(self._cache)

    @property
    def bytes(self) -> int:
        """Size of the cached PNGs."""
        return self._bytes
