"""The ingestion job: GeoTIFF -> working raster -> grid cells -> vectors -> published region."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.config import Settings
from app.errors import BadRaster, VNPSError
from app.geo.grid import Grid, to_wgs84
from app.geo.layout import choose_layout
from app.geo.raster import build_working_raster, inspect_source, read_working_raster
from app.runtime.encoder import Encoders
from app.runtime.pca import fit_pca, l2_normalise, project
from app.store import Stores
from app.store.ivf import assign, list_count, train_centroids
from app.store.models import Cell, Job

GRID_PARAMS = ("gsd_m", "cell_size_m", "stride_m", "altitude_m_min", "altitude_m_max")  # kept on the region
MIN_VALID_FRACTION = 0.5  # cells with less valid (non-nodata) area are skipped
WRITE_BATCH = 2000

Progress = Callable[[float, str], None]


@dataclass(frozen=True)
class CellPlan:
    """The cells to encode: grid positions and pixel windows."""

    grid: Grid
    positions: list[tuple[int, int]]


def raster_path(settings: Settings, region_id: str, generation: int) -> Path:
    """Where a generation's working raster lives."""
    return settings.rasters_dir / region_id / f"g{generation}.tif"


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


def run_ingest(job: Job, settings: Settings, stores: Stores, encoders: Encoders, progress: Progress) -> None:
    """Run one ingestion job to the end; safe to re-run after a crash at any point."""
    region_id = job.region_id
    if region_id is None:
        raise BadRaster("an ingestion job needs a region")
    params = job.params
    generation = int(params["generation"])
    source = Path(params["source"])
    region = stores.regions.get_region(region_id)
    out = raster_path(settings, region_id, generation)
    if region.generation >= generation:  # this job published before its worker died, or a newer one did
        if region.generation == generation and region.raster_path == str(out):
            _after_publish(settings, job, out)
            progress(1.0, f"ready: {region.cells} cells")
            return
        raise VNPSError(f"superseded: the region already serves generation {region.generation}")
    if region.generation == 0:
        stores.regions.set_region_state(region_id, "ingesting")
    progress(0.01, "inspecting the raster")
    info = inspect_source(source)
    layout = choose_layout(
        info.native_gsd_m,
        gsd_m=params.get("gsd_m"), cell_size_m=params.get("cell_size_m"), stride_m=params.get("stride_m"),
        altitude_m_min=params.get("altitude_m_min") or settings.default_altitude_min_m,
        altitude_m_max=params.get("altitude_m_max") or settings.default_altitude_max_m,
        hfov_deg=settings.default_hfov_deg, cell_px_min=settings.grid_cell_px_min,
        stride_fraction=settings.grid_stride_fraction,
    )
    progress(0.02, "warping to the working raster")
    working = build_working_raster(source, out, layout.gsd_m, settings.max_raster_pixels)
    progress(0.1, "laying the grid")
    rgb, valid, transform, crs = read_working_raster(out)
    cell_px = max(8, round(layout.cell_size_m / layout.gsd_m))
    stride_px = max(1, round(layout.stride_m / layout.gsd_m))
    grid = Grid(transform, crs, working.width, working.height, cell_px, stride_px)
    plan = plan_cells(grid, valid)
    if not plan.positions:
        out.unlink(missing_ok=True)  # a failed ingestion leaves no working raster behind
        raise BadRaster(
            f"no grid cell of {cell_px * layout.gsd_m:g} m is at least half valid data; the map is smaller "
            "than one cell or mostly nodata (give a smaller cell_size_m?)"
        )
    grid_layout = dict(
        crs=crs.to_string(), bounds=working.bounds_wgs84, gsd_m=layout.gsd_m,
        cell_size_m=cell_px * layout.gsd_m, stride_m=stride_px * layout.gsd_m,
    )
    if region.generation == 0:
        stores.regions.set_region_layout(region_id, **grid_layout)
    scratch = settings.data_dir / "scratch" / job.id
    model = encoders.for_model(region.model_dir)  # a re-ingest keeps the region's adapted encoders
    raw = encode_cells(plan, rgb, model, scratch, settings.encode_batch, within(progress, 0.1, 0.9))
    count = store_generation(stores, region_id, generation, grid, plan, raw, within(progress, 0.9, 0.99))
    requested = {k: params[k] for k in GRID_PARAMS if params.get(k) is not None}
    progress(0.99, "publishing")
    stores.regions.publish_generation(region_id, generation, str(out), grid_layout, region.model_dir, model.version,
                                      requested, lease=(job.id, job.worker_id))
    _after_publish(settings, job, out)
    progress(1.0, f"ready: {count} cells")


def _after_publish(settings: Settings, job: Job, out: Path) -> None:
    """What follows a publish (also when a re-run finds the job already published)."""
    remove_other_rasters(out)
    shutil.rmtree(settings.data_dir / "scratch" / job.id, ignore_errors=True)
    if not job.params.get("keep_source", True):  # an upload: the working raster replaces it
        Path(job.params["source"]).unlink(missing_ok=True)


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


def discard_partial_ingest(settings: Settings, stores: Stores, job: Job, published: int) -> None:
    """After a failed ingestion: remove what it wrote (unless it is the published generation)."""
    generation = int(job.params.get("generation", 0))
    if job.region_id is None or generation == 0 or generation == published:
        return
    stores.regions.clear_generation(job.region_id, generation)
    raster_path(settings, job.region_id, generation).unlink(missing_ok=True)
    shutil.rmtree(settings.data_dir / "scratch" / job.id, ignore_errors=True)


def _cells(grid: Grid, plan: CellPlan, norms: np.ndarray) -> list[Cell]:
    centres = np.array([grid.cell_center_px(r, c) for r, c in plan.positions])
    xs, ys = grid.px_to_crs(centres[:, 0], centres[:, 1])
    lons, lats = to_wgs84(grid.crs, xs, ys)
    return [
        Cell(0, r, c, float(x), float(y), float(lat), float(lon), float(nm))
        for (r, c), x, y, lat, lon, nm in zip(plan.positions, xs, ys, lats, lons, norms, strict=True)
    ]


def remove_other_rasters(keep: Path) -> None:
    """Delete the region's working rasters of other generations."""
    for path in keep.parent.glob("g*.tif"):
        if path != keep:
            path.unlink(missing_ok=True)

