"""Regions: upload a GeoTIFF, re-ingest, adapt, list, inspect, delete."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Depends, File, Form, UploadFile
from fastapi.concurrency import run_in_threadpool

from app.api.deps import OperatorDep, Services, ServicesDep, StationDep
from app.api.schemas import AdaptRequest, JobPublic, RegionCreated, RegionPublic
from app.api.uploads import save_upload
from app.errors import Forbidden, InvalidInput, Unavailable, VNPSError
from app.geo.layout import choose_layout
from app.geo.raster import inspect_source, working_size
from app.store.models import Region
from workers.adapt import TORCH_MISSING, queue_adaptation

router = APIRouter(prefix="/v1/regions", tags=["regions"])


def _import_path(services: Services, source: str) -> Path:
    root = services.settings.import_dir
    if root is None:
        raise Forbidden("server-side `source` imports are disabled (set VNPS_IMPORT_DIR)")
    path = (root / source).resolve() if not Path(source).is_absolute() else Path(source).resolve()
    if not path.is_relative_to(root.resolve()):
        raise Forbidden(f"`source` must lie inside the import directory {root}")
    if not path.is_file():
        raise InvalidInput(f"`source` {source!r} is not a file in the import directory")
    return path


def create_region(
    services: Services, source: Path, name: str, params: dict[str, float | None], keep_source: bool,
    region_id: str | None = None,
) -> RegionCreated:
    """Validate the raster, then create the region (or take `region_id` to re-ingest) and queue the job."""
    settings = services.settings
    info = inspect_source(source)
    layout = choose_layout(  # the same rule and knobs as the worker, so its limits are checked here
        info.native_gsd_m, **{k: params.get(k) for k in ("gsd_m", "cell_size_m", "stride_m")},
        altitude_m_min=params.get("altitude_m_min") or settings.default_altitude_min_m,
        altitude_m_max=params.get("altitude_m_max") or settings.default_altitude_max_m,
        hfov_deg=settings.default_hfov_deg, cell_px_min=settings.grid_cell_px_min,
        stride_fraction=settings.grid_stride_fraction,
    )
    working_size(source, info, layout.gsd_m, settings.max_raster_pixels)
    stores = services.stores
    clean = {k: v for k, v in params.items() if v is not None}
    params_out = {**clean, "source": str(source), "keep_source": keep_source}
    if region_id is None:
        region = stores.regions.create_region(name, clean)
        job = stores.jobs.enqueue("ingest", region.id, {**params_out, "generation": 1})
    else:  # a new generation; the published one keeps serving until the job switches it atomically
        region = stores.regions.get_region(region_id)
        job = stores.jobs.enqueue_generation("ingest", region.id, params_out, blocked_by=("adapt",))
    return RegionCreated(region=RegionPublic.of(region), job=JobPublic.of(job))


def grid_params(
    gsd_m: Annotated[float | None, Form(gt=0, description="working GSD, m/px (default: the layout rule)")] = None,
    cell_size_m: Annotated[float | None, Form(gt=0)] = None,
    stride_m: Annotated[float | None, Form(gt=0)] = None,
    altitude_m_min: Annotated[float | None, Form(gt=0, description="lowest expected flight altitude")] = None,
    altitude_m_max: Annotated[float | None, Form(gt=0, description="highest expected flight altitude")] = None,
) -> dict[str, float | None]:
    """The optional grid fields shared by upload and re-ingest."""
    return dict(gsd_m=gsd_m, cell_size_m=cell_size_m, stride_m=stride_m, altitude_m_min=altitude_m_min,
                altitude_m_max=altitude_m_max)


GridParams = Annotated[dict[str, float | None], Depends(grid_params)]
FileField = Annotated[UploadFile | None, File(description="GeoTIFF")]
SourceField = Annotated[str | None, Form(description="server-side path inside VNPS_IMPORT_DIR")]


@router.post("", status_code=202, response_model=RegionCreated, dependencies=[OperatorDep])
async def upload_region(
    services: ServicesDep,
    name: Annotated[str, Form(min_length=1, max_length=200)],
    params: GridParams,
    file: FileField = None,
    source: SourceField = None,
) -> RegionCreated:
    """Add a region from an uploaded GeoTIFF (or a server-side `source`); ingestion runs as a job."""
    return await _ingest_from(services, file, source, name, params, None)


@router.post("/{region_id}/ingest", status_code=202, response_model=RegionCreated, dependencies=[OperatorDep])
async def reingest_region(
    region_id: str, services: ServicesDep, params: GridParams, file: FileField = None, source: SourceField = None,
) -> RegionCreated:
    """Replace a region's map: the new generation is switched in atomically when its job succeeds."""
    region = services.stores.regions.get_region(region_id)
    merged = {**region.params, **{k: v for k, v in params.items() if v is not None}}
    return await _ingest_from(services, file, source, region.name, merged, region_id)


async def _ingest_from(
    services: Services, file: UploadFile | None, source: str | None, name: str,
    params: dict[str, float | None], region_id: str | None,
) -> RegionCreated:
    if (file is None) == (source is None):
        raise InvalidInput("give exactly one of `file` (upload) or `source` (server-side path)")
    settings = services.settings
    if file is not None:
        path = await save_upload(file, settings.uploads_dir, int(settings.max_upload_mb * 2**20))
        try:
            return await run_in_threadpool(create_region, services, path, name, params, False, region_id)
        except BaseException:
            path.unlink(missing_ok=True)
            raise
    path = _import_path(services, str(source))
    return await run_in_threadpool(create_region, services, path, name, params, True, region_id)


@router.post("/{region_id}/adapt", status_code=202, response_model=RegionCreated, dependencies=[OperatorDep])
def adapt_region(region_id: str, services: ServicesDep, body: AdaptRequest | None = None) -> RegionCreated:
    """Fine-tune the encoders on the region's own map; the region switches to them when the job
    shows a gain on its held-out strip (or with `force`), re-encoded in one atomic step."""
    worker = services.worker
    if worker is not None and "adapt" not in worker.kinds:
        raise Unavailable(f"{TORCH_MISSING}; or run `vnps serve --no-worker` beside a `vnps worker` that has it")
    request = body or AdaptRequest()
    services.stores.regions.get_region(region_id)  # 404 before anything about the sources
    params = request.model_dump()
    params["sources"] = [str(_import_path(services, source)) for source in request.sources]
    job = queue_adaptation(services.stores, region_id, params)
    return RegionCreated(region=_public(services, services.stores.regions.get_region(region_id)), job=JobPublic.of(job))


def _public(services: Services, region: Region) -> RegionPublic:
    if region.model_version is not None or region.generation == 0:
        return RegionPublic.of(region, region.model_version)
    try:  # published before versions were recorded
        version: str | None = services.encoders.for_model(region.model_dir).version
    except (VNPSError, OSError, ValueError):
        version = None
    return RegionPublic.of(region, version)


@router.get("", response_model=list[RegionPublic], dependencies=[StationDep])
def list_regions(services: ServicesDep) -> list[RegionPublic]:
    """All regions, newest first."""
    return [_public(services, r) for r in services.stores.regions.list_regions()]


@router.get("/{region_id}", response_model=RegionPublic, dependencies=[StationDep])
def get_region(region_id: str, services: ServicesDep) -> RegionPublic:
    """One region."""
    return _public(services, services.stores.regions.get_region(region_id))


@router.get("/{region_id}/jobs", response_model=list[JobPublic], dependencies=[OperatorDep])
def region_jobs(region_id: str, services: ServicesDep) -> list[JobPublic]:
    """The region's jobs, newest first."""
    services.stores.regions.get_region(region_id)
    return [JobPublic.of(j) for j in services.stores.jobs.list_jobs(region_id)]


@router.delete("/{region_id}", status_code=204, dependencies=[OperatorDep])
def delete_region(region_id: str, services: ServicesDep) -> None:
    """Delete a region, its vectors, jobs and working raster."""
    region = services.stores.regions.get_region(region_id)
    services.stores.regions.delete_region(region_id)
    services.engine.forget_region(region_id)
    if region.model_dir is not None:
        services.encoders.forget(region.model_dir)
    shutil.rmtree(services.settings.rasters_dir / region_id, ignore_errors=True)
    shutil.rmtree(services.settings.region_models_dir / region_id, ignore_errors=True)
