"""The WebSocket stream: frames in, fixes out, one matcher session per connection."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
import time
import uuid
from dataclasses import dataclass
from functools import partial
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from app.api.deps import Services, authenticate_ws
from app.api.errors import status_of
from app.api.forms import prior_of
from app.api.frames import decode_frame, run_frame_work, work_gate
from app.api.logs import session_id as session_var
from app.api.schemas import FixPublic, FrameHeader
from app.api.sessions import archive_of, mirror_of
from app.errors import TooLarge, VNPSError
from app.localize.frame import Telemetry
from app.localize.roaming import LiveSession, RoamingSession
from app.localize.session import StreamFix

router = APIRouter(tags=["stream"])
log = logging.getLogger("vnps.api")

CLOSE_POLICY = 1008
CLOSE_TRY_AGAIN = 1013


@dataclass
class Pending:
    header: FrameHeader
    data: bytes
    received: float  # time.perf_counter()
    received_usec: int  # the same instant, microseconds since the Unix epoch (a fix's time without the station's)


class Mailbox:
    """Holds at most one frame: a newer frame replaces an unprocessed one (and is counted)."""

    def __init__(self) -> None:
        self.item: Pending | None = None
        self.skipped = 0
        self.event = asyncio.Event()

    def put(self, item: Pending) -> None:
        if self.item is not None:
            self.skipped += 1
        self.item = item
        self.event.set()

    async def take(self) -> tuple[Pending, int]:
        await self.event.wait()
        self.event.clear()
        item, skipped = self.item, self.skipped
        self.item, self.skipped = None, 0
        assert item is not None  # the event is only set together with an item
        return item, skipped


def _error(seq: int | None, code: str, message: str) -> dict[str, Any]:
    return {"type": "error", "seq": seq, "code": code, "message": message}


async def _refuse(ws: WebSocket, exc: VNPSError) -> None:
    status, code = status_of(exc)
    await ws.accept()
    await ws.send_json(_error(None, code, str(exc)))
    await ws.close(CLOSE_TRY_AGAIN if status == 503 else CLOSE_POLICY, reason=str(exc)[:120])


@router.websocket("/v1/stream")
async def stream(ws: WebSocket, region_id: str | None = None, camera_yaw_offset_deg: float = 0.0,
                 handover: bool = False, prior_lat: float | None = None, prior_lon: float | None = None,
                 prior_radius_m: float | None = None) -> None:
    """One ground station stream; see the README (and docs/asyncapi.yaml) for the message protocol.

    `camera_yaw_offset_deg`: the camera's yaw from the vehicle's nose, clockwise; fixes report the
    vehicle's `yaw_deg` as their heading minus it. Without `region_id` the session searches the ready
    regions the prior (`prior_lat`, `prior_lon`, `prior_radius_m`) reaches, every ready one without it,
    until one locks, and hands its track over between regions; `handover=true` lets a stream opened on a
    region do the same."""
    services: Services = ws.app.state.services
    archive = archive_of(ws.app)
    try:
        key = authenticate_ws(ws, "station")
        prior = prior_of(prior_lat, prior_lon, prior_radius_m)
        if region_id is not None:
            services.stores.regions.get_region(region_id)
        session_id, session = services.engine.open_session(region_id, camera_yaw_offset_deg, attached=True,
                                                           prior=prior, handover=handover)
    except VNPSError as exc:
        await _refuse(ws, exc)
        return
    region_id = session.region_id
    regions = session.regions if isinstance(session, RoamingSession) else [region_id]
    archive.sync(services.engine)  # kept once closed, whether or not a viewer saw it live
    mirror = mirror_of(ws.app)
    if mirror is not None:  # listed by every API process on the database
        await asyncio.to_thread(mirror.opened, session_id, session)
    sid_token = session_var.set(session_id)
    await ws.accept()
    events = services.events
    cancel = threading.Event()
    mailbox = Mailbox()
    worker: asyncio.Task[None] | None = None
    try:
        with ws.app.state.sockets.opened(key, ws):
            await ws.send_json({"type": "session", "session_id": session_id, "region_id": region_id,
                                "regions": regions, "handover": isinstance(session, RoamingSession)})
            events.publish({"type": "session_open", "session_id": session_id, "region_id": region_id})
            log.info("session opened on region %s", region_id)
            worker = asyncio.create_task(_process(ws, services, session_id, session, mailbox, cancel))
            await _receive(ws, services, mailbox)
    except (WebSocketDisconnect, RuntimeError, OSError):
        pass  # the client went away (mid-send too)
    finally:
        cancel.set()
        if worker is not None:
            worker.cancel()
            with contextlib.suppress(BaseException):
                await worker
        services.engine.close_session(session_id)
        archive.sync(services.engine)
        if mirror is not None:
            with contextlib.suppress(BaseException):
                await asyncio.to_thread(mirror.closed, session_id, session)
        events.publish({"type": "session_closed", "session_id": session_id, "region_id": session.region_id})
        log.info("session closed")
        session_var.reset(sid_token)


async def _receive(ws: WebSocket, services: Services, mailbox: Mailbox) -> None:
    """Read messages until the client leaves or no frame has come for VNPS_SESSION_IDLE_S (text messages
    do not keep a session alive: only frames do)."""
    header: FrameHeader | None = None
    idle = services.settings.session_idle_s
    loop = asyncio.get_running_loop()
    last_frame = loop.time()
    while True:
        try:
            message = await asyncio.wait_for(ws.receive(), timeout=max(0.0, last_frame + idle - loop.time()))
        except TimeoutError:
            await ws.send_json(_error(None, "idle", f"no frame for {idle:g} s; closing the session"))
            await ws.close(1000, reason="idle")
            return
        if message["type"] == "websocket.disconnect":
            return
        if message.get("text") is not None:
            if header is not None:
                await ws.send_json(_error(header.seq, "missing_image", "a frame header came without its image"))
            header = None
            try:
                header = FrameHeader.model_validate(json.loads(message["text"]))
            except (ValueError, ValidationError) as exc:
                await ws.send_json(_error(_seq_of(message["text"]), "bad_message", _short(exc)))
            continue
        data = message.get("bytes") or b""
        if header is None:
            await ws.send_json(_error(None, "unexpected_binary", "send a frame header (text) before each image"))
            continue
        last_frame = loop.time()
        mailbox.put(Pending(header, data, time.perf_counter(), time.time_ns() // 1000))
        header = None


async def _process(
    ws: WebSocket, services: Services, session_id: str, session: LiveSession, mailbox: Mailbox,
    cancel: threading.Event,
) -> None:
    """Answer the newest frame, one at a time: a fix, or an error message; whatever fails, the session goes on."""
    max_bytes = int(services.settings.max_image_mb * 2**20)
    metrics = ws.app.state.metrics
    gate = work_gate(ws.app)
    while True:
        item, skipped = await mailbox.take()
        metrics.skipped.inc(skipped)
        h = item.header
        try:
            if len(item.data) > max_bytes:
                raise TooLarge(f"frame larger than {services.settings.max_image_mb:g} MiB")
            telemetry = Telemetry(altitude_m=h.altitude_m, heading_deg=h.heading_deg, hfov_deg=h.hfov_deg,
                                  altitude_msl_m=h.altitude_msl_m,
                                  time_usec=h.time_usec if h.time_usec is not None else item.received_usec,
                                  roll_deg=h.roll_deg, pitch_deg=h.pitch_deg, tilt_sigma_deg=h.tilt_sigma_deg,
                                  ).validate(default_hfov_deg=services.settings.default_hfov_deg)  # session untouched
            work = partial(_localize_frame, services, session, item.data, telemetry, h.t)
            result = await run_frame_work(gate, work, cancel, search=session.state != "tracking")
        except asyncio.CancelledError:
            raise
        except VNPSError as exc:
            _, code = status_of(exc)
            metrics.frames.labels(code).inc()
            await ws.send_json(_error(h.seq, code, str(exc)))
            continue
        except Exception:  # a bug or an exhausted resource: say so, keep the session
            trace = uuid.uuid4().hex[:12]
            log.exception("frame %s failed (trace %s)", h.seq, trace, extra={"trace_id": trace})
            metrics.frames.labels("internal").inc()
            await ws.send_json(_error(h.seq, "internal", f"the frame could not be processed (trace {trace})")
                               | {"trace_id": trace})
            continue
        fix = FixPublic.of(result.fix).model_dump()
        message = {
            "type": "fix", "seq": h.seq, "t": h.t, **fix, "match": fix["status"], "status": result.state,
            "accepted": result.accepted, "skipped": skipped, "session_id": session_id,
            "latency_ms": round((time.perf_counter() - item.received) * 1e3, 2),
        }
        metrics.frames.labels("fix").inc()
        metrics.stage_times("stream", result.fix.timing_ms)
        await ws.send_json(message)
        services.events.publish({k: v for k, v in message.items() if k != "candidates"} | {"type": "fix"})
        mirror = mirror_of(ws.app)
        if mirror is not None and mirror.due(session_id):  # one registry write a second at most
            await asyncio.to_thread(mirror.updated, session_id, session)


def _localize_frame(services: Services, session: LiveSession, data: bytes, telemetry: Telemetry, t: float) -> StreamFix:
    return session.process(decode_frame(services, data), telemetry, t)


def _seq_of(text: str) -> int | None:
    try:
        seq = json.loads(text).get("seq")
        return seq if isinstance(seq, int) else None
    except (ValueError, AttributeError):
        return None


def _short(exc: Exception) -> str:
    if isinstance(exc, ValidationError):
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "message"
        return f"{where}: {first['msg']}"
    return f"not JSON: {exc}"
