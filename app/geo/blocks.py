"""Rasters processed block by block, so that ingestion memory is bounded by a block, not by the raster.

- `write_rgba_blocks`: a warped RGBA raster written window by window into a tiled GeoTIFF;
- `sampled_stretch`: the uint8 stretch of a non-uint8 map from a decimated read (at most `SAMPLE_PX`);
- `CellWindows` and `valid_counts`: cell crops and per-cell valid-pixel counts of a working raster read
  by bands of grid rows.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import cv2
import numpy as np
import rasterio
from rasterio.crs import CRS
from rasterio.enums import ColorInterp, Resampling
from rasterio.transform import Affine
from rasterio.vrt import WarpedVRT
from rasterio.windows import Window

from app.geo.grid import Grid

BLOCK_PX = 1024  # side of the square windows ingestion warps and writes at a time
SAMPLE_PX = 4_000_000  # pixels read (decimated) to estimate a non-uint8 map's stretch
Stretch = list[tuple[float, float] | None]  # (lo, hi) per band; None: no valid pixel in that band

BlockReader = Callable[[Window], tuple[np.ndarray, np.ndarray]]  # window -> (3 x h x w uint8 RGB, h x w valid)


def windows(width: int, height: int, block: int = BLOCK_PX) -> Iterator[Window]:
    """Row-major windows of at most `block` x `block` pixels covering a raster."""
    for row in range(0, height, block):
        for col in range(0, width, block):
            yield Window(col, row, min(block, width - col), min(block, height - row))


def band_stretch(data: np.ndarray, valid: np.ndarray) -> Stretch:
    """The 2-98 percentiles of the valid, finite pixels of each band."""
    out: Stretch = []
    for band in data:
        values = band[valid & np.isfinite(band)]
        if values.size == 0:
            out.append(None)
            continue
        lo, hi = np.percentile(values, [2, 98])
        out.append((float(lo), float(hi)))
    return out


def sampled_stretch(vrt: WarpedVRT, bands: list[int], floats: bool) -> Stretch:
    """`band_stretch` of a warped map read at most `SAMPLE_PX` pixels large (the whole map when smaller)."""
    factor = max(1.0, math.sqrt(vrt.width * vrt.height / SAMPLE_PX))
    shape = (max(1, round(vrt.height / factor)), max(1, round(vrt.width / factor)))
    data = vrt.read(bands, out_shape=(len(bands), *shape), resampling=Resampling.nearest)
    valid = vrt.dataset_mask(out_shape=shape, resampling=Resampling.nearest) > 0
    if floats:
        valid &= np.isfinite(data).all(axis=0)
    return band_stretch(data, valid)


def write_rgba_blocks(
    path: rasterio.PathLike | str, read: BlockReader, crs: CRS, transform: Affine, width: int, height: int,
) -> float:
    """Write a tiled RGBA GeoTIFF block by block from `read`; returns the share of valid pixels."""
    profile = dict(driver="GTiff", dtype="uint8", count=4, width=width, height=height, crs=crs, transform=transform,
                   tiled=True, blockxsize=256, blockysize=256, BIGTIFF="IF_SAFER")
    valid_pixels = 0
    with rasterio.open(path, "w", **profile) as dst:
        dst.colorinterp = [ColorInterp.red, ColorInterp.green, ColorInterp.blue, ColorInterp.alpha]
        for window in windows(width, height):
            rgb, valid = read(window)
            dst.write(rgb, [1, 2, 3], window=window)
            dst.write((valid * 255).astype(np.uint8), 4, window=window)
            valid_pixels += int(valid.sum())
    return valid_pixels / max(1, width * height)


SHRUNK_STRIP_PX = 512  # raster rows per read of a shrunk crop


def shrink_blocks(rgb: np.ndarray, shrink: int) -> np.ndarray:
    """An H x W x 3 image averaged over shrink x shrink blocks (its last partial blocks dropped)."""
    h, w = rgb.shape[0] // shrink, rgb.shape[1] // shrink
    if shrink == 1:
        return rgb[:h, :w]
    return np.asarray(cv2.resize(np.ascontiguousarray(rgb[: h * shrink, : w * shrink, :3]), (w, h),
                                 interpolation=cv2.INTER_AREA))


class CellWindows:
    """Cell crops of a working raster, read a band of rows at a time (memory: one band, not the raster)."""

    def __init__(self, path: str, band_rows: int = 0) -> None:
        self._ds = rasterio.open(path)
        self.band_rows = band_rows
        self._band: tuple[int, int, np.ndarray] | None = None  # first row, end row, rows x W x 3

    def crop(self, x0: int, y0: int, n: int) -> np.ndarray:
        """The n x n x 3 RGB crop with its top-left corner at (x0, y0)."""
        if self._band is None or not (self._band[0] <= y0 and y0 + n <= self._band[1]):
            y1 = min(self._ds.height, y0 + max(n, self.band_rows))
            data = self._ds.read([1, 2, 3], window=Window(0, y0, self._ds.width, y1 - y0))
            self._band = (y0, y1, np.ascontiguousarray(data.transpose(1, 2, 0)))
        first, _, rgb = self._band
        return rgb[y0 - first : y0 - first + n, x0 : x0 + n]

    def shrunk(self, x0: int, y0: int, n: int, shrink: int) -> np.ndarray:
        """The n x n crop at (x0, y0) (clipped to the raster) averaged over shrink x shrink blocks, read from the
        file a few block rows at a time (memory: a strip of the crop, not of the raster)."""
        w, h = min(n, self._ds.width - x0) // shrink, min(n, self._ds.height - y0) // shrink
        out = np.empty((max(h, 0), max(w, 0), 3), np.uint8)
        step = max(1, SHRUNK_STRIP_PX // shrink)  # output rows per read
        for r in range(0, h, step):
            rows = min(step, h - r)
            data = self._ds.read([1, 2, 3], window=Window(x0, y0 + r * shrink, w * shrink, rows * shrink))
            out[r : r + rows] = shrink_blocks(np.ascontiguousarray(data.transpose(1, 2, 0)), shrink)
        return out

    def close(self) -> None:
        self._band = None
        self._ds.close()

    def __enter__(self) -> CellWindows:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def valid_counts(path: str, grid: Grid) -> np.ndarray:
    """rows x cols: valid (alpha > 0) pixels inside each grid cell, read one band of cell rows at a time."""
    n = grid.cell_px
    counts = np.zeros((grid.rows, grid.cols), np.int64)
    with rasterio.open(path) as ds:
        for row in range(grid.rows):
            _, y0 = grid.cell_origin_px(row, 0)
            alpha = ds.read(4, window=Window(0, y0, ds.width, min(n, ds.height - y0))) > 0
            column_sums = np.concatenate([[0], alpha.sum(axis=0, dtype=np.int64).cumsum()])
            for col in range(grid.cols):
                x0, _ = grid.cell_origin_px(row, col)
                counts[row, col] = column_sums[min(x0 + n, ds.width)] - column_sums[x0]
    return counts
