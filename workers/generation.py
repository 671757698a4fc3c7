"""The generation toolkit shared by the ingestion and adaptation jobs: plan a region's cells, encode them
resumably, PCA-compress and write them as an unpublished generation, and clean up after a publish or a
failure. A generation stays invisible to readers until `publish_generation` switches it in."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rasterio

from app.config import Settings
from app.geo.grid import Grid, to_wgs84
from app.geo.raster import build_working_raster
from app.localize.config import DEFAULT, FeatureConfig
from app.localize.features import MapFeatures, extract_map_features, features_path
from app.runtime.encoder import Encoders
from app.runtime.pca import fit_pca, l2_normalise, project
from app.store import Stores
from app.store.ivf import assign, list_count, train_centroids
from app.store.models import Cell, Job

MIN_VALID_FRACTION = 0.5  # cells with less valid (non-nodata) area are skipped
WRITE_BATCH = 2000

Progress = Callable[[float, str], None]


@dataclass(frozen=True)
class CellPlan:
    """The cells to encode: grid positions and pixel windows."""

    grid: Grid
    positions: list[tuple[int, int]]



def within(progress: Progress, lo: float, hi: float) -> Progress:
    """A step's own 0..1 progress placed on the job's `lo`..`hi`."""
    return lambda fraction, message: progress(lo + (hi - lo) * fraction, message)



def plan_cells(grid: Grid, valid: np.ndarray) -> CellPlan:
    """Every grid cell that is at least half valid data."""
    integral = np.pad(valid.astype(np.int64).cumsum(0).cumsum(1), ((1, 0), (1, 0)))
    n = grid.cell_px
    positions = []
    for row in range(grid.rows):
        for col in range(grid.cols):
            x0, y0 = grid.cell_origin_px(row, col)
            count = integral[y0 + n, x0 + n] - integral[y0, x0 + n] - integral[y0 + n, x0] + integral[y0, x0]
            if count >= MIN_VALID_FRACTION * n * n:
                positions.append((row, col))
    return CellPlan(grid, positions)



def encode_cells(
    plan: CellPlan, rgb: np.ndarray, encoders: Encoders, scratch: Path, batch: int, progress: Progress
) -> np.ndarray:
    """Encode every planned cell with the baseline encoder, resumable through `scratch` (progress 0..1)."""
    n = plan.grid.cell_px
    scratch.mkdir(parents=True, exist_ok=True)
    state_path, vec_path = scratch / "state.json", scratch / "vectors.npy"
    signature = {"cells": len(plan.positions), "cell_px": n, "stride_px": plan.grid.stride_px}
    done = 0
    if state_path.exists() and vec_path.exists():
        state = json.loads(state_path.read_text())
        if state.get("signature") == signature:
            done = int(state["done"])
    if done == 0:
        vectors = np.lib.format.open_memmap(vec_path, mode="w+", dtype=np.float32, shape=(len(plan.positions), 1000))
    else:
        vectors = np.load(vec_path, mmap_mode="r+")
    encoder = encoders.baseline
    for start in range(done, len(plan.positions), batch):
        chunk = plan.positions[start : start + batch]
        crops = []
        for row, col in chunk:
            x0, y0 = plan.grid.cell_origin_px(row, col)
            crops.append(rgb[y0 : y0 + n, x0 : x0 + n])
        vectors[start : start + len(chunk)] = encoder.encode(crops)
        vectors.flush()
        done = start + len(chunk)
        state_path.write_text(json.dumps({"signature": signature, "done": done}))
        progress(done / len(plan.positions), f"encoded {done}/{len(plan.positions)} cells")
    return np.asarray(vectors)



def store_generation(
    stores: Stores, region_id: str, generation: int, grid: Grid, plan: CellPlan, raw: np.ndarray, progress: Progress
) -> int:
    """PCA-compress the encoder vectors and write the generation's cells (and its IVF lists); returns the count.

    The generation stays invisible to readers until it is published (progress 0..1).
    """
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
    return len(cells)



def after_publish(settings: Settings, job: Job, raster: Path) -> None:
    """What follows a publish, for any job kind: older working rasters and the job's scratch go."""
    remove_other_rasters(raster)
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

