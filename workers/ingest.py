"""The ingestion job: GeoTIFF -> working raster -> grid cells -> vectors -> published region."""

from __future__ import annotations

from pathlib import Path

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
from app.store.models import Job
from workers.generation import (
    Progress,
    after_publish,
    encode_cells,
    map_feature_levels,
    plan_cells,
    within,
    write_generation,
)
from workers.localizability import reference_of, store_localizability

GRID_PARAMS = ("gsd_m", "cell_size_m", "stride_m", "altitude_m_min", "altitude_m_max",
               "map_accuracy_m")  # kept on the region (the map's error with it)


def run_ingest(job: Job, settings: Settings, stores: Stores, encoders: Encoders, progress: Progress) -> None:
    """Run one ingestion job to the end; safe to re-run after a crash at any point."""
    region_id = job.region_id
    if region_id is None:
        raise BadRaster("an ingestion job needs a region")
    params = job.params
    generation = int(params["generation"])
    source = Path(params["source"])
    region = stores.regions.get_region(region_id)
    out = settings.files.raster(region_id, generation)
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
    grid_layout = dict(
        crs=crs.to_string(), bounds=working.bounds_wgs84, gsd_m=layout.gsd_m,
        cell_size_m=cell_px * layout.gsd_m, stride_m=stride_px * layout.gsd_m,
    )
    if region.generation == 0:
        stores.regions.set_region_layout(region_id, **grid_layout)
    scratch = settings.files.scratch(job.id)
    features = features_path(out)
    if not features.exists():  # resumable: a re-run after a crash keeps what it extracted
        progress(0.1, "extracting map features")
        save_levels(map_feature_levels(source, out, info.native_gsd_m, layout.gsd_m, scratch, settings), features)
    model = encoders.for_model(region.model_dir)  # a re-ingest keeps the region's adapted encoders
    with CellWindows(str(out)) as crops:
        raw = encode_cells(plan, crops, model, scratch, settings.encode_batch, within(progress, 0.1, 0.88))
    stored = write_generation(stores, region_id, generation, grid, plan, raw, within(progress, 0.88, 0.93))
    with CellWindows(str(out)) as crops:
        store_localizability(stores, region_id, generation, plan, stored, crops, reference_of(params, settings),
                             within(progress, 0.93, 0.99))
    count = len(stored)
    requested = {k: params[k] for k in GRID_PARAMS if params.get(k) is not None}
    progress(0.99, "publishing")
    RasterStore.of(settings).upload(out, region_id, generation)
    stores.regions.publish_generation(region_id, generation, str(out), grid_layout, region.model_dir, model.version,
                                      requested, lease=(job.id, job.worker_id))
    _after_publish(settings, job, out)
    progress(1.0, f"ready: {count} cells")


def _after_publish(settings: Settings, job: Job, out: Path) -> None:
    """What follows a publish (also when a re-run finds the job already published)."""
    after_publish(settings, job, out)
    if not job.params.get("keep_source", True):  # an upload: the working raster replaces it
        Path(job.params["source"]).unlink(missing_ok=True)

