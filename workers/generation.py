"""The generation toolkit shared by the ingestion and adaptation jobs: plan a region's cells, encode them
resumably, PCA-compress and write them as an unpublished generation, and clean up after a publish or a
failure. A generation stays invisible to readers until `publish_generation` switches it in."""

from __future__ import annotations

import errno
import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Protocol

import numpy as np
import rasterio

from app.config import Settings
from app.datafiles import features_path
from app.errors import BadRaster
from app.geo.blocks import shrink_blocks
from app.geo.grid import Grid, to_wgs84
from app.geo.raster import build_working_raster, read_onto_grid
from app.geo.raster_store import RasterStore
from app.localize.config import DEFAULT, FeatureConfig
from app.localize.features import MapFeatures, extract_map_features
from app.runtime.encoder import Encoders
from app.runtime.pca import fit_pca, l2_normalise, project
from app.store import Stores
from app.store.ivf import assign, list_count, train_centroids
from app.store.models import Cell, Job

MIN_VALID_FRACTION = 0.5  # cells with less valid (non-nodata) area are skipped
WRITE_BATCH = 2000
VECTOR_WIDTH = 1000  # values per cell from the baseline encoder

Progress = Callable[[float, str], None]
MIN_DATE_OVERLAP = 0.5  # another date must cover at least this share of the region's valid pixels


def read_other_date(path: Path, grid: Grid, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Another map (date) of a region resampled onto its grid: (H x W x 3 RGB, H x W valid); BadRaster when it
    covers less than MIN_DATE_OVERLAP of the region's `valid` pixels."""
    other, other_valid = read_onto_grid(path, grid.crs, grid.transform, grid.width, grid.height)
    overlap = float((other_valid & valid).sum() / max(1, valid.sum()))
    if overlap < MIN_DATE_OVERLAP:
        raise BadRaster(f"{path.name} covers {overlap:.0%} of the region's map (at least {MIN_DATE_OVERLAP:.0%} needed)")
    return other, other_valid


@dataclass(frozen=True)
class CellPlan:
    """The cells to encode: grid positions and pixel windows."""

    grid: Grid
    positions: list[tuple[int, int]]



def within(progress: Progress, lo: float, hi: float) -> Progress:
    """A step's own 0..1 progress placed on the job's `lo`..`hi`."""
    return lambda fraction, message: progress(lo + (hi - lo) * fraction, message)



def plan_cells(grid: Grid, valid: np.ndarray | None = None, counts: np.ndarray | None = None) -> CellPlan:
    """Every grid cell that is at least half valid data, from the valid mask or from per-cell `counts`
    (`app.geo.blocks.valid_counts`, which reads the raster a band at a time)."""
    n = grid.cell_px
    if counts is None:
        if valid is None:
            raise ValueError("plan_cells needs the valid mask or the per-cell counts")
        integral = np.pad(valid.astype(np.int64).cumsum(0).cumsum(1), ((1, 0), (1, 0)))
        counts = np.zeros((grid.rows, grid.cols), np.int64)
        for row in range(grid.rows):
            for col in range(grid.cols):
                x0, y0 = grid.cell_origin_px(row, col)
                counts[row, col] = (integral[y0 + n, x0 + n] - integral[y0, x0 + n] - integral[y0 + n, x0]
                                    + integral[y0, x0])
    positions = [(int(r), int(c)) for r, c in zip(*np.nonzero(counts >= MIN_VALID_FRACTION * n * n), strict=True)]
    return CellPlan(grid, positions)


class CropSource(Protocol):
    """Where cell crops come from: a raster read by bands (`CellWindows`) or an array in memory."""

    def crop(self, x0: int, y0: int, n: int) -> np.ndarray: ...

    def shrunk(self, x0: int, y0: int, n: int, shrink: int) -> np.ndarray: ...


@dataclass(frozen=True)
class ArrayCrops:
    """Cell crops of an H x W x 3 array."""

    rgb: np.ndarray

    def crop(self, x0: int, y0: int, n: int) -> np.ndarray:
        return self.rgb[y0 : y0 + n, x0 : x0 + n]

    def shrunk(self, x0: int, y0: int, n: int, shrink: int) -> np.ndarray:
        """The crop averaged over shrink x shrink blocks."""
        return shrink_blocks(self.crop(x0, y0, n), shrink)


def encode_cells(
    plan: CellPlan, source: CropSource | np.ndarray, encoders: Encoders, scratch: Path, batch: int, progress: Progress
) -> np.ndarray:
    """Encode every planned cell with the baseline encoder, resumable through `scratch` (progress 0..1).

    The vectors go to a file written with plain file I/O, its space reserved up front: a full disk is an
    OSError here (the job fails), never a signal from a memory-mapped page. Returns them read-only mapped.
    """
    crops = ArrayCrops(source) if isinstance(source, np.ndarray) else source
    n = plan.grid.cell_px
    scratch.mkdir(parents=True, exist_ok=True)
    state_path, vec_path = scratch / "state.json", scratch / "vectors.f32"
    total = len(plan.positions)
    signature = {"cells": total, "cell_px": n, "stride_px": plan.grid.stride_px, "dim": VECTOR_WIDTH}
    row_bytes = VECTOR_WIDTH * 4
    done = 0
    if state_path.exists() and vec_path.exists() and vec_path.stat().st_size == total * row_bytes:
        state = json.loads(state_path.read_text())
        if state.get("signature") == signature:
            done = int(state["done"])
    if done == 0:
        with vec_path.open("wb") as fh:
            reserve(fh.fileno(), total * row_bytes)
    with vec_path.open("r+b") as fh:
        for start in range(done, total, batch):
            done = encode_batch_into(fh, plan, crops, encoders, start, min(start + batch, total))
            _write_state(state_path, {"signature": signature, "done": done})
            progress(done / total, f"encoded {done}/{total} cells")
    if total == 0:
        return np.zeros((0, VECTOR_WIDTH), np.float32)
    return np.memmap(vec_path, dtype=np.float32, mode="r", shape=(total, VECTOR_WIDTH))


def encode_batch_into(
    fh: BinaryIO, plan: CellPlan, crops: CropSource, encoders: Encoders, start: int, stop: int
) -> int:
    """Encode the planned cells `start` .. `stop` - 1 as one batch and write their vectors at their rows of the
    open vectors file, on disk (fsync) before returning `stop`."""
    n = plan.grid.cell_px
    images = []
    for row, col in plan.positions[start:stop]:
        x0, y0 = plan.grid.cell_origin_px(row, col)
        images.append(crops.crop(x0, y0, n))
    vectors = np.ascontiguousarray(encoders.baseline.encode(images), dtype=np.float32)
    if vectors.shape[1] != VECTOR_WIDTH:
        raise ValueError(f"the baseline encoder gives {vectors.shape[1]} values, not {VECTOR_WIDTH}")
    fh.seek(start * VECTOR_WIDTH * 4)
    fh.write(vectors.tobytes())
    fh.flush()
    os.fsync(fh.fileno())
    return stop


def reserve(fd: int, size: int) -> None:
    """Allocate `size` bytes of disk for a file now (ENOSPC here, not later)."""
    if size == 0:
        return
    try:
        os.posix_fallocate(fd, 0, size)
    except OSError as exc:
        if exc.errno not in (errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
            raise
        os.ftruncate(fd, 0)  # no fallocate on this file system: write the zeros ourselves
        zeros = bytes(min(size, 1 << 20))
        written = 0
        while written < size:
            written += os.write(fd, zeros[: min(len(zeros), size - written)])


def _write_state(path: Path, state: dict[str, object]) -> None:
    """Replace the resume state atomically (a full disk leaves the previous one)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(state))
    os.replace(tmp, path)


def write_generation(
    stores: Stores, region_id: str, generation: int, grid: Grid, plan: CellPlan, raw: np.ndarray, progress: Progress
) -> np.ndarray:
    """PCA-compress the encoder vectors and write the generation's cells (and its IVF lists); returns the stored
    (compressed) vectors, one row per planned cell. The generation stays invisible to readers until it is
    published (progress 0..1)."""
    progress(0.0, "fitting the PCA")
    pca = fit_pca(raw)
    stored = project(pca, raw)
    _, norms = l2_normalise(raw)
    cells = _cells(grid, plan, norms)
    stores.regions.clear_generation(region_id, generation)
    lists = None
    if n_lists := list_count(len(cells)):  # a large region: an inverted-file index keeps search sublinear
        progress(0.0, f"indexing {len(cells)} cells in {n_lists} lists")
        centroids = train_centroids(stored, n_lists)
        lists = assign(stored, centroids)
        stores.regions.save_ivf(region_id, generation, centroids)
    for start in range(0, len(cells), WRITE_BATCH):
        stores.regions.write_cells(
            region_id, generation, cells[start : start + WRITE_BATCH], stored[start : start + WRITE_BATCH],
            None if lists is None else lists[start : start + WRITE_BATCH],
        )
        progress(min(1.0, (start + WRITE_BATCH) / len(cells)), "writing vectors")
    stores.regions.save_pca(region_id, generation, pca)
    return stored



def after_publish(settings: Settings, job: Job, raster: Path) -> None:
    """What follows a publish, for any job kind: older working rasters and the job's scratch go (in object
    storage, all but the previous generation: processes that have not yet seen the publish still read it)."""
    remove_other_rasters(raster)
    generation = int(job.params.get("generation", 0))
    if job.region_id is not None and generation > 2:
        RasterStore.of(settings).remove(job.region_id, range(1, generation - 1))
    settings.files.remove_job(job.id)


def discard_generation(settings: Settings, stores: Stores, job: Job, published: int) -> None:
    """After a failed job: remove the generation it was writing (never the published one) and its scratch."""
    generation = int(job.params.get("generation", 0))
    if job.region_id is not None and generation and generation != published:
        stores.regions.clear_generation(job.region_id, generation)
        raster = settings.files.raster(job.region_id, generation)
        raster.unlink(missing_ok=True)
        features_path(raster).unlink(missing_ok=True)
    settings.files.remove_job(job.id)


def _cells(grid: Grid, plan: CellPlan, norms: np.ndarray) -> list[Cell]:
    centres = np.array([grid.cell_center_px(r, c) for r, c in plan.positions])
    xs, ys = grid.px_to_crs(centres[:, 0], centres[:, 1])
    lons, lats = to_wgs84(grid.crs, xs, ys)
    return [
        Cell(0, r, c, float(x), float(y), float(lat), float(lon), float(nm))
        for (r, c), x, y, lat, lon, nm in zip(plan.positions, xs, ys, lats, lons, norms, strict=True)
    ]



def remove_other_rasters(keep: Path) -> None:
    """Delete the region's working rasters (and their map features) of other generations."""
    keep_features = features_path(keep)
    for path in [*keep.parent.glob("g*.tif"), *keep.parent.glob("g*.features.npz")]:
        if path not in (keep, keep_features):
            path.unlink(missing_ok=True)


def map_feature_levels(
    source: Path, working: Path, native_gsd_m: float, working_gsd_m: float, scratch: Path, settings: Settings,
    cfg: FeatureConfig = DEFAULT.features,
) -> list[MapFeatures]:
    """The generation's map features: of the working raster, and (finest last) of the map at up to its
    native resolution when that is finer, warped into `scratch` for the extraction and removed after."""
    levels = [extract_map_features(working, cfg)]
    if native_gsd_m * 1.5 >= working_gsd_m:
        return levels
    fine_gsd = max(native_gsd_m, working_gsd_m / cfg.max_map_gsd_ratio)
    with rasterio.open(working) as ds:
        working_px = ds.width * ds.height
    fine_gsd = max(fine_gsd, working_gsd_m * math.sqrt(working_px / cfg.max_map_px))
    if fine_gsd * 1.5 >= working_gsd_m:
        return levels
    scratch.mkdir(parents=True, exist_ok=True)
    fine = scratch / "registration.tif"
    try:
        build_working_raster(source, fine, fine_gsd, max(settings.max_raster_pixels, cfg.max_map_px))
        levels.append(extract_map_features(fine, cfg))
    finally:
        fine.unlink(missing_ok=True)
    return levels

