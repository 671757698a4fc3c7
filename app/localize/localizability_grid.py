"""A region's localizability laid on its grid: look-ups at any point (route assessment, the engine's prior
expectation), and the colour scale the tile layer paints it with."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from rasterio.warp import transform as warp_transform

from app.geo.grid import Grid
from app.geo.tiles import TILE_SIZE, WEB_MERCATOR, tile_bounds_mercator
from app.store.models import ScoredCell

# The tile layer's colour scale: predicted 95 % error radius (m) -> RGB, interpolated in log10(error)
# between the stops; below the first stop its colour, above the last the last's.
COLOUR_STOPS: tuple[tuple[float, tuple[int, int, int]], ...] = (
    (10.0, (26, 152, 80)),
    (30.0, (145, 207, 96)),
    (100.0, (254, 224, 139)),
    (300.0, (252, 141, 89)),
    (1000.0, (215, 48, 39)),
)
OVERLAY_ALPHA = 170  # tile pixels over a cell; 0 elsewhere


def colour_scale() -> list[dict[str, object]]:
    """The colour scale as JSON: [{"predicted_error_m", "colour": "#rrggbb"}, ...]."""
    return [{"predicted_error_m": e, "colour": "#{:02x}{:02x}{:02x}".format(*rgb)} for e, rgb in COLOUR_STOPS]


def colourize(error_m: np.ndarray) -> np.ndarray:
    """H x W x 4 uint8 RGBA of predicted errors (NaN: transparent) on COLOUR_STOPS."""
    logs = np.log10([e for e, _ in COLOUR_STOPS])
    rgb = np.array([c for _, c in COLOUR_STOPS], np.float64)
    valid = np.isfinite(error_m)
    v = np.log10(np.clip(np.where(valid, error_m, COLOUR_STOPS[0][0]), COLOUR_STOPS[0][0], COLOUR_STOPS[-1][0]))
    out = np.zeros((*error_m.shape, 4), np.uint8)
    for channel in range(3):
        out[..., channel] = np.interp(v, logs, rgb[:, channel]).round().astype(np.uint8)
    out[..., 3] = np.where(valid, OVERLAY_ALPHA, 0)
    return out


@dataclass(frozen=True)
class ScoreGrid:
    """Predicted error and p_unique of every cell of one generation, as rows x cols arrays (NaN: no cell)."""

    grid: Grid
    error_m: np.ndarray
    p_unique: np.ndarray

    @classmethod
    def of(cls, grid: Grid, cells: Sequence[ScoredCell]) -> ScoreGrid:
        """The grid's arrays filled from the scored cells."""
        error = np.full((grid.rows, grid.cols), np.nan, np.float32)
        p = np.full((grid.rows, grid.cols), np.nan, np.float32)
        for s in cells:
            if 0 <= s.cell.row < grid.rows and 0 <= s.cell.col < grid.cols:
                error[s.cell.row, s.cell.col] = s.predicted_error_m
                p[s.cell.row, s.cell.col] = s.p_unique
        return cls(grid, error, p)

    def at(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(predicted error, p_unique) of the cell whose centre is nearest each working-CRS point; NaN where
        the point is outside every cell's footprint or the cell was not ingested."""
        g = self.grid
        px, py = g.crs_to_px(np.asarray(x, np.float64), np.asarray(y, np.float64))
        half = g.cell_px / 2.0
        fr, fc = (py - half) / g.stride_px, (px - half) / g.stride_px
        reach = half / g.stride_px  # how far (in strides) past the outer centres a cell still covers
        rows = np.clip(np.rint(np.nan_to_num(fr, nan=-1e9)), 0, max(g.rows - 1, 0)).astype(np.int64)
        cols = np.clip(np.rint(np.nan_to_num(fc, nan=-1e9)), 0, max(g.cols - 1, 0)).astype(np.int64)
        inside = (np.abs(fr - rows) <= reach) & (np.abs(fc - cols) <= reach) & (g.rows > 0) & (g.cols > 0)
        error = np.where(inside, self.error_m[rows, cols] if g.rows and g.cols else np.nan, np.nan)
        p = np.where(inside, self.p_unique[rows, cols] if g.rows and g.cols else np.nan, np.nan)
        return error.astype(np.float64), p.astype(np.float64)

    def tile(self, z: int, x: int, y: int, size: int = TILE_SIZE) -> np.ndarray:
        """Tile z/x/y (Web Mercator) of the predicted error on the colour scale, size x size x 4 RGBA."""
        left, bottom, right, top = tile_bounds_mercator(z, x, y)
        step = (right - left) / size
        centres = left + (np.arange(size) + 0.5) * step
        mx, my = np.meshgrid(centres, top - (np.arange(size) + 0.5) * step)
        xs, ys = warp_transform(WEB_MERCATOR, self.grid.crs, mx.ravel().tolist(), my.ravel().tolist())
        error, _ = self.at(np.asarray(xs), np.asarray(ys))
        return colourize(error.reshape(size, size))


def finite_or_none(value: float) -> float | None:
    """JSON-safe: the value, or None where it is NaN or infinite."""
    return float(value) if math.isfinite(value) else None
