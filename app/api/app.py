"""The FastAPI application: the services (`app.services.open_services`) behind the routers."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from app import __version__
from app.api import errors, feed, health, jobs, localize, regions, sessions, stream, tiles
from app.config import Settings
from app.localize.config import EngineConfig
from app.services import Services, open_services

log = logging.getLogger("vnps")


def create_app(settings: Settings | None = None, engine_config: EngineConfig | None = None) -> FastAPI:
    """The ASGI app for `settings` (read from VNPS_* variables when omitted), its engine run with
    `engine_config` (default: `EngineConfig()`)."""
    settings = settings or Settings()

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        with open_services(settings, run_worker=settings.run_worker, engine_config=engine_config) as services:
            app.state.services = services
            if services.worker is not None:
                services.worker.start_thread()
            reaper = asyncio.create_task(_reap_idle_sessions(services))
            try:
                yield
            finally:
                reaper.cancel()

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
