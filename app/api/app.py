"""The FastAPI application: assembles stores, encoders, engine, worker and routers."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from app import __version__
from app.api import errors, feed, health, jobs, localize, regions, sessions, stream, tiles
from app.api.deps import Services
from app.api.events import EventBus
from app.config import Settings
from app.localize.engine import Engine
from app.runtime.encoder import Encoders
from app.store import open_stores
from workers.runner import Worker

log = logging.getLogger("vnps")


def build_services(settings: Settings, run_worker: bool) -> Services:
    """Open the database and load what the API needs."""
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    stores = open_stores(settings)
    encoders = Encoders(settings.model_dir, threads=settings.ort_threads)
    engine = Engine(settings, stores.regions, encoders)
    worker = Worker(settings, stores, encoders) if run_worker else None
    return Services(settings, stores, encoders, engine, EventBus(), worker)


def create_app(settings: Settings | None = None) -> FastAPI:
    """The ASGI app for `settings` (read from VNPS_* variables when omitted)."""
    settings = settings or Settings()

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        services = build_services(settings, settings.run_worker)
        app.state.services = services
        if services.worker is not None:
            services.worker.start_thread()
        reaper = asyncio.create_task(_reap_idle_sessions(services))
        try:
            yield
        finally:
            reaper.cancel()
            if services.worker is not None:
                services.worker.stop_event.set()
            services.stores.close()

    app = FastAPI(title="VNPS", version=__version__, lifespan=lifespan,
                  description="Visual navigation and positioning for drones without GPS.")
    errors.install(app)
    for module in (health, regions, tiles, jobs, localize, stream, sessions, feed):
        app.include_router(module.router)
    if settings.static_dir.is_dir():
        app.mount("/", StaticFiles(directory=settings.static_dir, html=True), name="static")
    return app


async def _reap_idle_sessions(services: Services) -> None:
    while True:
        await asyncio.sleep(max(1.0, services.settings.session_idle_s / 4))
        for session_id in services.engine.expire_idle():
            log.info("session %s closed after idling", session_id)
