"""The FastAPI application: the services (`app.services.open_services`) behind the routers."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator
from typing import Any

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles

from app import __version__
from app.api import errors, feed, health, jobs, localizability, localize, openapi, regions, sessions, stream, tiles
from app.api.guard import Guard
from app.api.logs import install_redaction
from app.api.metrics import Metrics, RequestIds
from app.api.openapi import allowed_methods, operation_id
from app.api.session_registry import SessionMirror, new_instance_id
from app.api.sockets import LiveSockets
from app.api.work_gate import WorkGate
from app.config import Settings
from app.localize.config import EngineConfig
from app.runtime import heap
from app.services import Services, open_services

log = logging.getLogger("vnps")

DESCRIPTION = """Visual navigation and positioning for drones without GPS.

Authentication: `Authorization: Bearer <key>` (keys from `vnps keys create`); `?token=<key>` only for
tiles and the WebSockets (`/v1/stream`, `/v1/events`, documented in docs/asyncapi.yaml). Every error is
`{"detail": "...", "code": "..."}`."""


def create_app(settings: Settings | None = None, engine_config: EngineConfig | None = None) -> FastAPI:
    """The ASGI app for `settings` (read from VNPS_* variables when omitted), its engine run with
    `engine_config` (default: `EngineConfig()`)."""
    settings = settings or Settings()
    install_redaction()

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        with open_services(settings, run_worker=settings.run_worker, engine_config=engine_config) as services:
            app.state.services = services
            app.state.metrics = Metrics(services)
            app.state.work_gate = WorkGate(settings.work_concurrency)
            mirror = SessionMirror(services.stores.sessions, new_instance_id())
            app.state.session_mirror = mirror
            if services.stores.events is not None:  # a shared database: the live feed spans its API processes
                services.events.share(services.stores.events, asyncio.get_running_loop())
            if services.worker is not None:
                services.worker.start_thread()
            tasks = [asyncio.create_task(_reap_idle_sessions(services)),
                     asyncio.create_task(app.state.sockets.watch(services)),
                     asyncio.create_task(_touch_sessions(services, mirror))]
            if settings.heap_trim_s > 0 and heap.trimmable():
                tasks.append(asyncio.create_task(_trim_heap_when_idle(app.state.work_gate, settings.heap_trim_s)))
            try:
                yield
            finally:
                for task in tasks:
                    task.cancel()
                await asyncio.to_thread(mirror.stop)

    app = FastAPI(title="VNPS", version=__version__, lifespan=lifespan, description=DESCRIPTION,
                  generate_unique_id_function=operation_id)
    app.state.sockets = LiveSockets()
    errors.install(app)
    for module in (health, regions, tiles, localizability, jobs, localize, stream, sessions, feed):
        app.include_router(module.router)
    openapi.install(app)
    if settings.static_dir.is_dir():
        app.mount("/", SiteFiles(directory=settings.static_dir, html=True), name="static")
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_credentials=False,
                           allow_methods=["GET", "POST", "DELETE"], allow_headers=["Authorization", "Content-Type"])
    app.add_middleware(Guard, settings=settings)
    app.add_middleware(RequestIds, state=app.state)
    return app


class SiteFiles(StaticFiles):
    """The viewer's files at `/`; an API path asked with a method it does not take is a 405 with its `Allow`
    (not the file server's)."""

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] == "http":
            allowed = allowed_methods(scope["app"], scope["path"])
            if allowed and scope["method"] not in allowed:
                response = JSONResponse({"detail": "Method Not Allowed", "code": "method_not_allowed"},
                                        status_code=405, headers={"Allow": ", ".join(sorted(allowed))})
                await response(scope, receive, send)
                return
        await super().__call__(scope, receive, send)


def server_options(settings: Settings) -> dict[str, Any]:
    """uvicorn options every server of this app needs: WebSocket messages a little over the image limit
    (so an oversized frame is answered `too_large`; beyond twice the limit the protocol closes with 1009)."""
    return {"ws_max_size": int(settings.max_image_mb * 2**20 * 2) + (1 << 16)}


async def _touch_sessions(services: Services, mirror: SessionMirror) -> None:
    """Keep this process's sessions live in the shared registry (a third of the lease apart)."""
    interval = max(0.2, services.settings.session_lease_s / 3)
    while True:
        await asyncio.to_thread(mirror.beat, dict(services.engine.sessions))
        await asyncio.sleep(interval)


async def _trim_heap_when_idle(gate: WorkGate, interval_s: float) -> None:
    """Hand the C heap's freed pages back once no frame has run for `interval_s` (`heap_trim_s`), once per idle
    spell: under load the pages would be taken again at once (a page fault each; trimmed every two seconds
    whatever the load, one-shots took about 8 % more CPU). A frame admitted during a trim waits a few
    milliseconds for the arena it allocates from."""
    trimmed_after = gate.admitted  # nothing processed yet: nothing to hand back
    while True:
        await asyncio.sleep(interval_s / 4)
        if gate.admitted != trimmed_after and gate.idle_for() >= interval_s:
            trimmed_after = gate.admitted
            await asyncio.to_thread(heap.trim)


async def _reap_idle_sessions(services: Services) -> None:
    while True:
        await asyncio.sleep(max(1.0, services.settings.session_idle_s / 4))
        for session_id in services.engine.expire_idle():
            log.info("session %s closed after idling", session_id)
