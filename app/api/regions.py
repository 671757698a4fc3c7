"""Regions: upload a GeoTIFF, re-ingest, adapt, list, inspect, delete."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Depends, File, Form, UploadFile
from fastapi.concurrency import run_in_threadpool

from app.api.deps import OperatorDep, Services, ServicesDep, StationDep
from app.api.schemas import AdaptRequest, JobPublic, RegionCreated, RegionPublic
from app.api.uploads import save_upload
from app.errors import InvalidInput, Unavailable
from app.store.models import Region
from workers.adapt import TORCH_MISSING

router = APIRouter(prefix="/v1/regions", tags=["regions"])


def grid_params(
    gsd_m: Annotated[float | None, Form(gt=0, description="working GSD, m/px (default: the layout rule)")] = None,
    cell_size_m: Annotated[float | None, Form(gt=0)] = None,
    stride_m: Annotated[float | None, Form(gt=0)] = None,
    altitude_m_min: Annotated[float | None, Form(gt=0, description="lowest expected flight altitude")] = None,
    altitude_m_max: Annotated[float | None, Form(gt=0, description="highest expected flight altitude")] = None,
    ground_elevation_m: Annotated[float | None, Form(ge=-500, le=9000, description=(
        "elevation of the ground above mean sea level, m: fixes then carry altitude_msl_m"))] = None,
) -> dict[str, float | None]:
    """The optional grid fields shared by upload and re-ingest (and the region's ground elevation)."""
    return dict(gsd_m=gsd_m, cell_size_m=cell_size_m, stride_m=stride_m, altitude_m_min=altitude_m_min,
                altitude_m_max=altitude_m_max, ground_elevation_m=ground_elevation_m)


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
    services.stores.regions.get_region(region_id)  # 404 before reading an upload
    return await _ingest_from(services, file, source, "", params, region_id)


async def _ingest_from(
    services: Services, file: UploadFile | None, source: str | None, name: str,
    params: dict[str, float | None], region_id: str | None,
) -> RegionCreated:
    if (file is None) == (source is None):
        raise InvalidInput("give exactly one of `file` (upload) or `source` (server-side path)")
    settings = services.settings
    if file is not None:
        path = await save_upload(file, settings.files.uploads, int(settings.max_upload_mb * 2**20))
        try:
            return await run_in_threadpool(_queue_ingest, services, path, name, params, False, region_id)
        except BaseException:
            path.unlink(missing_ok=True)
            raise
    path = services.import_path(str(source))
    return await run_in_threadpool(_queue_ingest, services, path, name, params, True, region_id)


def _queue_ingest(
    services: Services, path: Path, name: str, params: dict[str, float | None], keep_source: bool,
    region_id: str | None,
) -> RegionCreated:
    if region_id is None:
        region, job = services.add_region(path, name, params, keep_source)
    else:
        region, job = services.reingest_region(region_id, path, params, keep_source)
    return RegionCreated(region=RegionPublic.of(region), job=JobPublic.of(job))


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
    params["sources"] = [str(services.import_path(source)) for source in request.sources]
    region, job = services.adapt_region(region_id, params)
    return RegionCreated(region=_public(services, region), job=JobPublic.of(job))


def _public(services: Services, region: Region) -> RegionPublic:
    return RegionPublic.of(region, services.model_version(region))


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
    """Delete a region, its vectors, jobs, working rasters and adapted encoders."""
    services.delete_region(region_id)
