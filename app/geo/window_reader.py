"""Pixel windows of a working raster (a tiled RGBA COG), read block by block through a byte-bounded cache.

The engine never holds a region's working raster whole: a window is assembled from the file's own
internal blocks, each decoded once and kept in a least-recently-used cache of at most `cache_bytes`.
A window's pixels are exactly those of the same slice of the whole raster (`read_working_raster`).
GDAL's own block cache is held to `GDAL_CACHE_MB` while these reads run, so that decoded blocks are not
kept twice. The location is a local path or a GDAL virtual path (`/vsis3/...`) chosen by the service's
settings, never by a submitted file.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

import numpy as np
import rasterio
from rasterio.crs import CRS
from rasterio.transform import Affine
from rasterio.windows import Window

GDAL_CACHE_MB = 16  # GDAL's block cache while a block is decoded (the reader's own cache is the real one)
_GDAL_READS = threading.Lock()  # GDAL's cache limit is process-wide: one block decode at a time


class WindowReader:
    """Windows of one working raster; thread-safe, memory bounded by `cache_bytes` plus one window."""

    def __init__(self, location: str, cache_bytes: int) -> None:
        self.location = location
        self.cache_bytes = max(0, int(cache_bytes))
        with _GDAL_READS, rasterio.Env(GDAL_CACHEMAX=GDAL_CACHE_MB):
            self._ds = rasterio.open(location)
        ds = self._ds
        if ds.count < 4 or any(dtype != "uint8" for dtype in ds.dtypes[:4]):
            ds.close()
            raise ValueError("a working raster is 4 uint8 bands (RGB + alpha)")
        self.width, self.height = int(ds.width), int(ds.height)
        self.transform: Affine = ds.transform
        self.crs: CRS = ds.crs
        bh, bw = ds.block_shapes[0]
        self.block_h, self.block_w = int(bh), int(bw)
        self._blocks: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()
        self._held = 0
        self._lock = threading.Lock()
        self.hits = self.misses = 0

    def close(self) -> None:
        """Close the file and drop the cached blocks."""
        with self._lock:
            self._blocks.clear()
            self._held = 0
        with _GDAL_READS:
            self._ds.close()

    @property
    def cached_bytes(self) -> int:
        """Bytes of decoded blocks held now (at most `cache_bytes`)."""
        return self._held

    def rgba(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """The window [y0:y1, x0:x1] clipped to the raster, as 4 x h x w uint8 (bands R, G, B, alpha)."""
        x0, y0 = max(0, int(x0)), max(0, int(y0))
        x1, y1 = min(self.width, int(x1)), min(self.height, int(y1))
        out = np.zeros((4, max(0, y1 - y0), max(0, x1 - x0)), np.uint8)
        if x1 <= x0 or y1 <= y0:
            return out
        for by in range(y0 // self.block_h, (y1 - 1) // self.block_h + 1):
            for bx in range(x0 // self.block_w, (x1 - 1) // self.block_w + 1):
                block = self._block(bx, by)
                ox, oy = bx * self.block_w, by * self.block_h
                sx0, sy0 = max(x0, ox), max(y0, oy)
                sx1, sy1 = min(x1, ox + block.shape[2]), min(y1, oy + block.shape[1])
                out[:, sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = block[:, sy0 - oy : sy1 - oy, sx0 - ox : sx1 - ox]
        return out

    def rgb(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """The window clipped to the raster as h x w x 3 uint8 RGB (what slicing the whole raster gives)."""
        return np.ascontiguousarray(self.rgba(x0, y0, x1, y1)[:3].transpose(1, 2, 0))

    def valid(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """The window clipped to the raster as h x w bool: pixels holding map data."""
        return self.rgba(x0, y0, x1, y1)[3] > 0

    def valid_at(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Whether each pixel (rows[i], cols[i]), all inside the raster, holds map data; reads only the blocks
        the pixels fall in."""
        rows, cols = np.asarray(rows, np.int64), np.asarray(cols, np.int64)
        out = np.zeros(rows.shape, bool)
        per_row = -(-self.width // self.block_w)
        keys = (rows // self.block_h) * per_row + cols // self.block_w
        for key in np.unique(keys):
            by, bx = divmod(int(key), per_row)
            sel = keys == key
            block = self._block(bx, by)
            out[sel] = block[3, rows[sel] - by * self.block_h, cols[sel] - bx * self.block_w] > 0
        return out

    def _block(self, bx: int, by: int) -> np.ndarray:
        key = (bx, by)
        with self._lock:
            block = self._blocks.get(key)
            if block is not None:
                self._blocks.move_to_end(key)
                self.hits += 1
                return block
            self.misses += 1
        ox, oy = bx * self.block_w, by * self.block_h
        window = Window(ox, oy, min(self.block_w, self.width - ox), min(self.block_h, self.height - oy))
        with _GDAL_READS, rasterio.Env(GDAL_CACHEMAX=GDAL_CACHE_MB):
            block = self._ds.read([1, 2, 3, 4], window=window)
        block.setflags(write=False)
        with self._lock:
            if key not in self._blocks and block.nbytes <= self.cache_bytes:
                self._blocks[key] = block
                self._held += block.nbytes
                while self._held > self.cache_bytes:
                    _, old = self._blocks.popitem(last=False)
                    self._held -= old.nbytes
        return block
