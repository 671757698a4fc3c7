"""The viewer's live feed: a WebSocket relaying session events, job progress and region changes.

`/v1/events` (key as `?token=` or an Authorization header; station or operator) sends JSON messages:
- `hello` once: `{"type": "hello", "jobs": bool, "poll_s": float}` (`jobs`: whether job events follow);
- `session_open`, `fix`, `session_closed`: relayed from the streams as they happen (a fix carries
  session_id, seq, t, status (tracking state), lat, lon, confidence, uncertainty_m, heading_deg, latency_ms);
- `job` `{"type": "job", "job": JobPublic}` when a job appears or its state/progress changes (operator keys);
- `region` `{"type": "region", "region": RegionPublic}` and `region_deleted` `{"type", "region_id"}`.
Jobs and regions are polled from the database once per `poll_s` inside the server, one poll per feed, so
browsers never poll. A WebSocket (rather than server-sent events) is used because the server closes it
cleanly at shutdown; the viewer reconnects with a back-off when it drops.
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.concurrency import run_in_threadpool

from app.api.deps import Services, authenticate_ws
from app.api.errors import status_of
from app.api.schemas import JobPublic, RegionPublic
from app.api.sessions import archive_of
from app.errors import VNPSError

router = APIRouter(tags=["events"])

POLL_S = 1.0
CLOSE_POLICY = 1008
SESSION_EVENTS = {"session_open", "fix", "session_closed"}


class StoreWatcher:
    """Turns successive reads of the job and region tables into change events."""

    def __init__(self, services: Services, jobs: bool) -> None:
        self.services = services
        self.jobs = jobs
        self._jobs: dict[str, tuple[Any, ...]] | None = None
        self._regions: dict[str, tuple[Any, ...]] | None = None

    def poll(self) -> list[dict[str, Any]]:
        """Events for what changed since the last poll (the first poll reports only unfinished jobs).

        Job events come before region events, so a region turns ready after its job has succeeded.
        """
        events: list[dict[str, Any]] = []
        stores = self.services.stores
        if self.jobs:
            first = self._jobs is None
            seen: dict[str, tuple[Any, ...]] = {}
            for job in reversed(stores.jobs.list_jobs()):  # oldest first: report in the order things happened
                key = (job.state, round(job.progress, 3), job.message, job.error)
                seen[job.id] = key
                changed = (job.state in ("queued", "running")) if first else (self._jobs or {}).get(job.id) != key
                if changed:
                    events.append({"type": "job", "job": JobPublic.of(job).model_dump()})
            self._jobs = seen
        regions = {r.id: r for r in reversed(stores.regions.list_regions())}
        keys = {rid: (r.state, r.generation, r.cells, r.error, r.name) for rid, r in regions.items()}
        if self._regions is not None:
            for rid, region_key in keys.items():
                if self._regions.get(rid) != region_key:
                    events.append({"type": "region", "region": RegionPublic.of(regions[rid]).model_dump()})
            events += [{"type": "region_deleted", "region_id": rid} for rid in self._regions if rid not in keys]
        self._regions = keys
        return events


async def _until_closed(ws: WebSocket) -> None:
    while (await ws.receive())["type"] != "websocket.disconnect":
        pass  # the viewer sends nothing that matters; reading notices the close


@router.websocket("/v1/events")
async def events(ws: WebSocket) -> None:
    """The live feed for the viewer (see the module docstring for the messages)."""
    services: Services = ws.app.state.services
    try:
        key = authenticate_ws(ws, "station")
    except VNPSError as exc:
        _, code = status_of(exc)
        await ws.accept()
        await ws.send_json({"type": "error", "code": code, "message": str(exc)})
        await ws.close(CLOSE_POLICY, reason=str(exc)[:120])
        return
    operator = not services.settings.auth or (key is not None and key.role == "operator")
    await ws.accept()
    with ws.app.state.sockets.opened(key, ws):
        await _feed(ws, services, operator)


async def _feed(ws: WebSocket, services: Services, operator: bool) -> None:
    queue = services.events.subscribe()
    archive = archive_of(ws.app)
    watcher = StoreWatcher(services, jobs=operator)
    loop = asyncio.get_running_loop()
    closed = asyncio.create_task(_until_closed(ws))
    try:
        await ws.send_json({"type": "hello", "jobs": operator, "poll_s": POLL_S})
        next_poll = loop.time()
        while not closed.done():
            if loop.time() >= next_poll:
                for event in await run_in_threadpool(watcher.poll):
                    await ws.send_json(event)
                next_poll = loop.time() + POLL_S
            getter = asyncio.ensure_future(queue.get())
            await asyncio.wait({getter, closed}, timeout=max(0.0, next_poll - loop.time()),
                               return_when=asyncio.FIRST_COMPLETED)
            if not getter.done():
                getter.cancel()
            if getter.done() and not getter.cancelled():
                event = getter.result()
                if event.get("type") in SESSION_EVENTS:
                    archive.sync(services.engine)
                await ws.send_json(event)
    except (WebSocketDisconnect, RuntimeError, OSError):
        pass  # the viewer went away mid-send
    finally:
        services.events.unsubscribe(queue)
        closed.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await closed
