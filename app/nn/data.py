"""Training data: NAIP dates, the held-out validation area and the self-supervised triplet sampler."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rasterio

from app.sim.render import perturb_photometric, render_view

# the 2012 map / 2020 frames pair is the service's acceptance test: never train on it
EXCLUDED_DATES = ("20120731", "20200831")


def is_excluded(path: str | Path) -> bool:
    """True for the rasters reserved for the acceptance test."""
    return any(d in Path(path).name for d in EXCLUDED_DATES)


def load_rgb(path: str | Path, window: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """Bands 1-3 of a GeoTIFF as an H x W x 3 uint8 array; ``window`` = (col, row, width, height)."""
    with rasterio.open(path) as ds:
        win = rasterio.windows.Window(*window) if window is not None else None
        data = ds.read([1, 2, 3], window=win)
    return np.ascontiguousarray(np.moveaxis(data, 0, -1)).astype(np.uint8)


def normalise(images: np.ndarray, mean: tuple[float, ...], std: tuple[float, ...]) -> np.ndarray:
    """(N, S, S, 3) uint8 RGB -> (N, 3, S, S) float32, exactly what the runtime feeds the encoders."""
    x: np.ndarray = images.astype(np.float32) / 255.0
    x = (x - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)
    return np.ascontiguousarray(x.transpose(0, 3, 1, 2))


@dataclass(frozen=True)
class FrameJitter:
    """How far a simulated frame departs from a perfect north-up, scaled, nadir crop."""

    heading_deg: float = 10.0
    scale: float = 0.15
    tilt_deg: float = 4.0
    photometric: tuple[float, float] = (0.3, 1.0)


def render_frame(
    image: np.ndarray,
    center: tuple[float, float],
    cell_px: float,
    size: int,
    rng: np.random.Generator,
    jitter: FrameJitter,
) -> np.ndarray:
    """A simulated, de-rotated and re-scaled drone frame covering one cell footprint at ``center``."""
    heading = float(np.clip(rng.normal(0.0, jitter.heading_deg / 2), -jitter.heading_deg, jitter.heading_deg))
    ratio = cell_px / size * math.exp(rng.uniform(-jitter.scale, jitter.scale))
    tilt = tuple(float(t) for t in np.clip(rng.normal(0, jitter.tilt_deg / 2, 2), -jitter.tilt_deg, jitter.tilt_deg))
    view = render_view(image, center, heading, ratio, size, tilt_deg=tilt, rng=rng)  # type: ignore[arg-type]
    return perturb_photometric(view, rng, rng.uniform(*jitter.photometric))


def render_cell(image: np.ndarray, center: tuple[float, float], cell_px: float, size: int) -> np.ndarray:
    """A north-up map cell of ``cell_px`` source pixels centred on ``center``, resized to ``size``."""
    return render_view(image, center, 0.0, cell_px / size, size)


# offset of the three positives from the anchor centre, as a fraction of the cell size
POSITIVE_OFFSETS = ((0.0, 0.1), (0.15, 0.3), (0.35, 0.5))


class TripletSampler:
    """Self-supervised samples: anchor frame (date a) + 3 positive cells (date b != a) at high,
    medium and low overlap. Negatives are mined later among the batch and a bank of recent cells.

    With a single raster (a region's own map) anchor and positives come from the same date and the
    frame's rendering (tilt, blur, noise, exposure, JPEG, occluders) is the only change between them.
    """

    def __init__(
        self,
        rasters: list[np.ndarray],
        x_range: tuple[float, float],
        size: int,
        seed: int,
        cell_px: tuple[float, float] = (48.0, 80.0),
        jitter: FrameJitter = FrameJitter(),
        valid: np.ndarray | None = None,
    ) -> None:
        if not rasters:
            raise ValueError("need at least one raster")
        self.rasters, self.size, self.cell_px, self.jitter = rasters, size, cell_px, jitter
        self.valid = valid  # H x W bool: anchors are centred on valid data only
        self.height, self.width = rasters[0].shape[:2]
        self.x_range = x_range
        self.rng = np.random.default_rng(seed)

    def _centre(self, lo: float, hi: float, margin: float, tries: int = 100) -> tuple[float, float]:
        """A random anchor centre in the training area, on valid data when a mask is given."""
        for _ in range(tries):
            cx, cy = self.rng.uniform(lo, hi), self.rng.uniform(margin, self.height - margin)
            if self.valid is None or self.valid[int(cy), int(cx)]:
                return cx, cy
        raise ValueError("the training area holds almost no valid data")

    def sample(self, batch: int) -> dict[str, np.ndarray]:
        """``anchors`` (B,S,S,3), ``positives`` (B,3,S,S,3) uint8, ``centres`` (B,3,2) of the
        positives and ``anchor_centres`` (B,2) in source pixels, ``cell_px`` (B,)."""
        rng, s = self.rng, self.size
        anchors = np.empty((batch, s, s, 3), np.uint8)
        positives = np.empty((batch, 3, s, s, 3), np.uint8)
        centres = np.empty((batch, 3, 2))
        anchor_centres = np.empty((batch, 2))
        # one cell size per batch: with a size per sample, anchor and positives share a texture
        # scale that the in-batch negatives lack, and the network learns that shortcut instead
        cells = np.full(batch, rng.uniform(*self.cell_px))
        for i in range(batch):
            cell = float(cells[i])
            margin = 0.75 * cell * 1.2 + 0.5 * cell  # rotated, scaled footprint + largest offset
            lo, hi = self.x_range[0] + margin, self.x_range[1] - margin
            if hi <= lo or self.height <= 2 * margin:
                raise ValueError(f"the training area is smaller than a {cell:.0f} px cell and its margins")
            cx, cy = self._centre(lo, hi, margin)
            a, b = rng.choice(len(self.rasters), size=2, replace=len(self.rasters) < 2)
            anchors[i] = render_frame(self.rasters[a], (cx, cy), cell, s, rng, self.jitter)
            anchor_centres[i] = (cx, cy)
            for j, (r0, r1) in enumerate(POSITIVE_OFFSETS):
                r, th = rng.uniform(r0, r1) * cell, rng.uniform(0, 2 * math.pi)
                c = (cx + r * math.cos(th), cy + r * math.sin(th))
                centres[i, j] = c
                positives[i, j] = render_cell(self.rasters[b], c, cell, s)
        return {
            "anchors": anchors,
            "positives": positives,
            "centres": centres,
            "anchor_centres": anchor_centres,
            "cell_px": cells,
        }
