"""Jobs: progress and outcome of ingestion and adaptation; cancelling queued ones."""

from __future__ import annotations

from fastapi import APIRouter

from app.api.deps import OperatorDep, ServicesDep
from app.api.openapi import AUTHED, errors
from app.api.schemas import JobPublic

router = APIRouter(prefix="/v1/jobs", tags=["jobs"], dependencies=[OperatorDep])


@router.get("", response_model=list[JobPublic], responses=errors(*AUTHED))
def list_jobs(services: ServicesDep) -> list[JobPublic]:
    """All jobs, newest first."""
    return [JobPublic.of(j) for j in services.stores.jobs.list_jobs()]


@router.get("/{job_id}", response_model=JobPublic, responses=errors(*AUTHED, 404))
def get_job(job_id: str, services: ServicesDep) -> JobPublic:
    """One job."""
    return JobPublic.of(services.stores.jobs.get_job(job_id))


@router.delete("/{job_id}", status_code=204, responses=errors(*AUTHED, 404, 409))
def cancel_job(job_id: str, services: ServicesDep) -> None:
    """Cancel a job no worker has started (409 once it runs or has ended)."""
    services.stores.jobs.cancel(job_id)
