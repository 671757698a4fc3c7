"""Liveness (`/healthz`), readiness (`/readyz`) and the Prometheus metrics (`/metrics`)."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from app import __version__
from app.api.deps import ServicesDep
from app.api.schemas import Health, Ready
from app.errors import VNPSError
from app.runtime import allocator
from app.runtime.encoder import load_manifest
from app.services import Services

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health)
def healthz(services: ServicesDep) -> Health:
    """Liveness with a few counters (answers while the process runs, ready or not)."""
    try:
        manifest = load_manifest(services.settings.model_dir)
        models = {"version": manifest.get("version"), "embedding_dim": manifest.get("embedding_dim"),
                  "realtime": services.encoders.realtime_name}
    except VNPSError as exc:  # the service runs, but cannot encode: say so
        models = {"error": str(exc)}
    return Health(
        status="degraded" if "error" in models else "ok", version=__version__,
        regions=len(services.stores.regions.list_regions()), sessions=len(services.engine.sessions),
        worker=services.worker is not None, models=models, allocator=allocator.running(),
    )


def readiness(services: Services) -> dict[str, str]:
    """Each readiness check: `ok`, or why not."""
    checks: dict[str, str] = {}
    try:
        missing = services.stores.db.pending_migrations()  # a query: the database answers, or this raises
        checks["database"] = "ok"
        checks["migrations"] = "ok" if not missing else f"not applied: {missing}"
    except Exception as exc:  # noqa: BLE001 - any failure means not ready
        checks["database"] = f"unavailable ({type(exc).__name__})"
        checks["migrations"] = "unknown"
    try:
        services.encoders.realtime  # noqa: B018 - loads (once) the encoder the frames need
        services.encoders.baseline  # noqa: B018
        checks["models"] = "ok"
    except Exception as exc:  # noqa: BLE001
        checks["models"] = f"not loaded: {type(exc).__name__}"
    return checks


@router.get("/readyz", response_model=Ready, responses={503: {"model": Ready, "description": "not ready yet"}})
def readyz(services: ServicesDep) -> Response:
    """Ready to serve: migrations applied, the models loaded, the database answering (503 until then)."""
    checks = readiness(services)
    ready = all(v == "ok" for v in checks.values())
    body = Ready(status="ready" if ready else "not_ready", checks=checks)
    return JSONResponse(body.model_dump(), status_code=200 if ready else 503)


@router.get("/metrics", response_class=Response,
            responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}},
                             "description": "Prometheus text exposition format"}})
def metrics(request: Request) -> Response:
    """Metrics in the Prometheus text format (requests, stage latencies, sessions, frames, jobs, cache)."""
    return Response(generate_latest(request.app.state.metrics.registry), media_type=CONTENT_TYPE_LATEST)
