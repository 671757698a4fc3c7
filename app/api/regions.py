"""Regions: upload a GeoTIFF, re-ingest, adapt, list, inspect, delete."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool

from app.api.deps import OperatorDep, Services, ServicesDep, StationDep
from app.api.forms import GridForm, RegionForm, parse_fields
from app.api.multipart import Form, read_form
from app.api.openapi import AUTHED, BODY, errors, form_body
from app.api.schemas import AdaptRequest, JobPublic, RegionCreated, RegionPublic
from app.errors import InvalidInput, Unavailable
from app.store.models import Region
from workers.adapt import TORCH_MISSING

router = APIRouter(prefix="/v1/regions", tags=["regions"])


UPLOAD_DOC = "the GeoTIFF (or COG) map; or give `source` instead"
UPLOAD_ERRORS = errors(*AUTHED, *BODY, 404, 409, 503)


@router.post("", status_code=202, response_model=RegionCreated, dependencies=[OperatorDep], responses=UPLOAD_ERRORS,
             openapi_extra=form_body(RegionForm, "file", False, UPLOAD_DOC))
async def upload_region(request: Request, services: ServicesDep) -> RegionCreated:
    """Add a region from an uploaded GeoTIFF (or a server-side `source`); ingestion runs as a job.

    The key is checked before the body is read; the file is streamed to disk with the size limit
    (VNPS_MAX_UPLOAD_MB) enforced while it arrives."""
    form = await _read(request, services)
    try:
        fields = parse_fields(RegionForm, form.fields)
        return await _ingest_from(services, form, fields, fields.name, None)
    finally:
        form.discard()  # an upload that was not queued (a queued one was renamed for its job)


@router.post("/{region_id}/ingest", status_code=202, response_model=RegionCreated, dependencies=[OperatorDep],
             responses=UPLOAD_ERRORS, openapi_extra=form_body(GridForm, "file", False, UPLOAD_DOC))
async def reingest_region(region_id: str, request: Request, services: ServicesDep) -> RegionCreated:
    """Replace a region's map: the new generation is switched in atomically when its job succeeds."""
    services.stores.regions.get_region(region_id)  # 404 before reading an upload
    form = await _read(request, services)
    try:
        return await _ingest_from(services, form, parse_fields(GridForm, form.fields), "", region_id)
    finally:
        form.discard()


async def _read(request: Request, services: Services) -> Form:
    settings = services.settings
    return await read_form(request, "file", int(settings.max_upload_mb * 2**20), folder=settings.files.uploads)


async def _ingest_from(
    services: Services, form: Form, fields: GridForm, name: str, region_id: str | None,
) -> RegionCreated:
    if (form.path is None) == (fields.source is None):
        raise InvalidInput("give exactly one of `file` (upload) or `source` (server-side path)")
    params = fields.grid()
    if form.path is not None:
        if form.path.stat().st_size == 0:
            raise InvalidInput("the uploaded file is empty")
        queued = await run_in_threadpool(_queue_ingest, services, form.path, name, params, False, region_id)
        form.path = None  # the job owns the file now
        return queued
    path = services.import_path(str(fields.source))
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


@router.post("/{region_id}/adapt", status_code=202, response_model=RegionCreated, dependencies=[OperatorDep],
             responses=errors(*AUTHED, *BODY, 404, 409, 503))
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


@router.get("", response_model=list[RegionPublic], dependencies=[StationDep], responses=errors(*AUTHED))
def list_regions(services: ServicesDep) -> list[RegionPublic]:
    """All regions, newest first."""
    return [_public(services, r) for r in services.stores.regions.list_regions()]


@router.get("/{region_id}", response_model=RegionPublic, dependencies=[StationDep],
            responses=errors(*AUTHED, 404))
def get_region(region_id: str, services: ServicesDep) -> RegionPublic:
    """One region."""
    return _public(services, services.stores.regions.get_region(region_id))


@router.get("/{region_id}/jobs", response_model=list[JobPublic], dependencies=[OperatorDep],
            responses=errors(*AUTHED, 404))
def region_jobs(region_id: str, services: ServicesDep) -> list[JobPublic]:
    """The region's jobs, newest first."""
    services.stores.regions.get_region(region_id)
    return [JobPublic.of(j) for j in services.stores.jobs.list_jobs(region_id)]


@router.delete("/{region_id}", status_code=204, dependencies=[OperatorDep], responses=errors(*AUTHED, 404, 503))
def delete_region(region_id: str, services: ServicesDep) -> None:
    """Delete a region, its vectors, jobs, working rasters and adapted encoders."""
    services.delete_region(region_id)
