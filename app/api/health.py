"""Liveness and what the service runs."""

from __future__ import annotations

from fastapi import APIRouter

from app import __version__
from app.api.deps import ServicesDep
from app.api.schemas import Health
from app.errors import VNPSError
from app.runtime.encoder import load_manifest

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health)
def healthz(services: ServicesDep) -> Health:
    """Liveness with a few counters."""
    try:
        manifest = load_manifest(services.settings.model_dir)
        models = {"version": manifest.get("version"), "embedding_dim": manifest.get("embedding_dim")}
    except VNPSError as exc:  # the service runs, but cannot encode: say so
        models = {"error": str(exc)}
    return Health(
        status="degraded" if "error" in models else "ok", version=__version__,
        regions=len(services.stores.regions.list_regions()), sessions=len(services.engine.sessions),
        worker=services.worker is not None, models=models,
    )
