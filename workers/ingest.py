"""The ingestion job: GeoTIFF -> working raster -> grid cells -> vectors -> published region.

The worker that claims the job prepares it (working raster, grid, map features) and splits its cells into
chunk leases; it and any other worker encode the chunks (`workers.chunks`); the worker that finishes the last
chunk fits the PCA on all the vectors and publishes the generation, exactly once (`finalize_ingest`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from app.config import Settings
from app.datafiles import features_path
from app.errors import BadRaster, VNPSError
from app.geo.blocks import CellWindows, valid_counts
from app.geo.grid import Grid
from app.geo.layout import choose_layout
from app.geo.raster import build_working_raster, inspect_source, raster_georeferencing
from app.geo.raster_store import RasterStore
from app.localize.features import save_levels
from app.runtime.encoder import Encoders
from app.store import Stores
from app.store.models import Bounds, Job
from app.store.sql_chunks import MAX_CHUNKS
from workers.chunks import (
    HandedOver,
    PreparedIngest,
    chunk_cells,
    load_plan,
    load_prepared,
    load_vectors,
    save_prepared,
    work_chunks,
)
from workers.generation import (
    Progress,
    after_publish,
    map_feature_levels,
    plan_cells,
    within,
    write_generation,
)
from workers.localizability import reference_of, store_localizability

__all__ = ["finalize_ingest", "plan_cells", "run_ingest"]

GRID_PARAMS = ("gsd_m", "cell_size_m", "stride_m", "altitude_m_min", "altitude_m_max",
               "map_accuracy_m")  # kept on the region (the map's error with it)


def run_ingest(job: Job, settings: Settings, stores: Stores, encoders: Encoders, progress: Progress) -> None:
    """Run one ingestion job as far as this worker can: prepare it, encode its chunks here alongside other
    workers, and publish when this worker holds the job once every chunk is done (else HandedOver); safe to
    re-run after a crash at any point."""
    region_id = job.region_id
    if region_id is None:
        raise BadRaster("an ingestion job needs a region")
    worker_id = job.worker_id or ""
    generation = int(job.params["generation"])
    region = stores.regions.get_region(region_id)
    out = settings.files.raster(region_id, generation)
    if region.generation >= generation:  # this job published before its worker died, or a newer one did
        if region.generation == generation and region.raster_path == str(out):
            _after_publish(settings, job, out)
            progress(1.0, f"ready: {region.cells} cells")
            return
        raise VNPSError(f"superseded: the region already serves generation {region.generation}")
    scratch = settings.files.scratch(job.id)
    prepared = load_prepared(scratch)
    fresh = prepared is None
    if prepared is None:  # (again, after a crash while preparing: nobody else reads its files yet)
        prepared = _prepare(job, settings, stores, encoders, progress, out, scratch)
    size = chunk_cells(max(settings.ingest_chunk_cells, -(-prepared.total // MAX_CHUNKS)), prepared.batch)
    stores.chunks.split(job.id, worker_id, prepared.total, size, reset=fresh)  # new files: chunks from scratch
    last = work_chunks(stores, encoders, scratch, job.id, worker_id, min(1.0, settings.job_heartbeat_s), progress)
    if not last and not (stores.chunks.all_done(job.id) and stores.jobs.get_job(job.id).worker_id == worker_id):
        raise HandedOver(f"job {job.id}: the other chunks are being encoded by other workers")
    finalize_ingest(job, settings, stores, encoders, progress)


def _prepare(
    job: Job, settings: Settings, stores: Stores, encoders: Encoders, progress: Progress, out: Path, scratch: Path,
) -> PreparedIngest:
    """Build the working raster, lay the grid, plan the cells, extract the map features; save what the chunks
    and the publish need."""
    region_id, params = str(job.region_id), job.params
    source = Path(params["source"])
    region = stores.regions.get_region(region_id)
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
    transform, crs = raster_georeferencing(out)  # as written (and as the engine will read it)
    cell_px = max(8, round(layout.cell_size_m / layout.gsd_m))
    stride_px = max(1, round(layout.stride_m / layout.gsd_m))
    grid = Grid(transform, crs, working.width, working.height, cell_px, stride_px)
    plan = plan_cells(grid, counts=valid_counts(str(out), grid))  # read by bands of cell rows
    if not plan.positions:
        out.unlink(missing_ok=True)  # a failed ingestion leaves no working raster behind
        raise BadRaster(
            f"no grid cell of {cell_px * layout.gsd_m:g} m is at least half valid data; the map is smaller "
            "than one cell or mostly nodata (give a smaller cell_size_m?)"
        )
    bounds = working.bounds_wgs84
    grid_layout: dict[str, Any] = dict(
        crs=crs.to_string(), bounds=[bounds.west, bounds.south, bounds.east, bounds.north], gsd_m=layout.gsd_m,
        cell_size_m=cell_px * layout.gsd_m, stride_m=stride_px * layout.gsd_m,
    )
    if region.generation == 0:
        stores.regions.set_region_layout(region_id, **_layout(grid_layout))
    features = features_path(out)
    if not features.exists():  # resumable: a re-run after a crash keeps what it extracted
        progress(0.1, "extracting map features")
        save_levels(map_feature_levels(source, out, info.native_gsd_m, layout.gsd_m, scratch, settings), features)
    prepared = PreparedIngest(
        raster=str(out), width=working.width, height=working.height, cell_px=cell_px, stride_px=stride_px,
        total=len(plan.positions), batch=max(1, settings.encode_batch), model_dir=region.model_dir,
        layout=grid_layout,
    )
    save_prepared(scratch, prepared, plan)
    return prepared


def finalize_ingest(job: Job, settings: Settings, stores: Stores, encoders: Encoders, progress: Progress) -> None:
    """Once every chunk is in: fit the PCA once on all the vectors, write the generation and publish it under
    the job's lease (held by the worker that finished the last chunk)."""
    region_id, params = str(job.region_id), job.params
    generation = int(params["generation"])
    scratch = settings.files.scratch(job.id)
    prepared = load_prepared(scratch)
    if prepared is None:
        raise VNPSError("the job's prepared files are gone; ingest the region again")
    plan = load_plan(scratch, prepared)
    raw = load_vectors(scratch, prepared)
    stored = write_generation(stores, region_id, generation, plan.grid, plan, raw, within(progress, 0.9, 0.94))
    with CellWindows(prepared.raster) as crops:
        store_localizability(stores, region_id, generation, plan, stored, crops, reference_of(params, settings),
                             within(progress, 0.94, 0.99))
    count = len(stored)
    requested = {k: params[k] for k in GRID_PARAMS if params.get(k) is not None}
    progress(0.99, "publishing")
    model = encoders.for_model(prepared.model_dir)  # a re-ingest keeps the region's adapted encoders
    RasterStore.of(settings).upload(Path(prepared.raster), region_id, generation)
    holder = stores.jobs.get_job(job.id).worker_id
    stores.regions.publish_generation(region_id, generation, prepared.raster, _layout(prepared.layout),
                                      prepared.model_dir, model.version, requested, lease=(job.id, holder))
    _after_publish(settings, job, Path(prepared.raster))
    progress(1.0, f"ready: {count} cells")


def _layout(saved: dict[str, Any]) -> dict[str, Any]:
    """The saved grid layout with its bounds as a Bounds record (for the region store)."""
    west, south, east, north = saved["bounds"]
    return {**saved, "bounds": Bounds(float(west), float(south), float(east), float(north))}


def _after_publish(settings: Settings, job: Job, out: Path) -> None:
    """What follows a publish (also when a re-run finds the job already published)."""
    after_publish(settings, job, out)
    if not job.params.get("keep_source", True):  # an upload: the working raster replaces it
        Path(job.params["source"]).unlink(missing_ok=True)
