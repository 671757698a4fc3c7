"""The WebSocket stream: frames in, fixes out, one matcher session per connection."""

from __future__ import annotations

import asyncio
import json
import time
from dataclasses import dataclass
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.concurrency import run_in_threadpool
from pydantic import ValidationError

from app.api.deps import Services, authenticate_ws
from app.api.errors import status_of
from app.api.schemas import FixPublic, FrameHeader
from app.api.sessions import archive_of
from app.errors import TooLarge, VNPSError
from app.localize.frame import Telemetry, decode_image
from app.localize.session import StreamSession

router = APIRouter(tags=["stream"])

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
async def stream(ws: WebSocket, region_id: str, camera_yaw_offset_deg: float = 0.0) -> None:
    """One ground station stream; see the README for the message protocol.

    `camera_yaw_offset_deg`: the camera's yaw from the vehicle's nose, clockwise; fixes report the
    vehicle's `yaw_deg` as their heading minus it."""
    services: Services = ws.app.state.services
    archive = archive_of(ws.app)
    try:
        authenticate_ws(ws, "station")
        services.stores.regions.get_region(region_id)
        session_id, session = services.engine.open_session(region_id, camera_yaw_offset_deg)
    except VNPSError as exc:
        await _refuse(ws, exc)
        return
    archive.sync(services.engine)  # kept once closed, whether or not a viewer saw it live
    await ws.accept()
    events = services.events
    await ws.send_json({"type": "session", "session_id": session_id, "region_id": region_id})
    events.publish({"type": "session_open", "session_id": session_id, "region_id": region_id})
    mailbox = Mailbox()
    worker = asyncio.create_task(_process(ws, services, session_id, session, mailbox))
    try:
        await _receive(ws, services, mailbox)
    except WebSocketDisconnect:
        pass
    finally:
        worker.cancel()
        services.engine.close_session(session_id)
        archive.sync(services.engine)
        events.publish({"type": "session_closed", "session_id": session_id, "region_id": region_id})


async def _receive(ws: WebSocket, services: Services, mailbox: Mailbox) -> None:
    header: FrameHeader | None = None
    idle = services.settings.session_idle_s
    while True:
        try:
            message = await asyncio.wait_for(ws.receive(), timeout=idle)
        except TimeoutError:
            await ws.send_json(_error(None, "idle", f"no message for {idle:g} s; closing the session"))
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
        mailbox.put(Pending(header, data, time.perf_counter(), time.time_ns() // 1000))
        header = None


async def _process(ws: WebSocket, services: Services, session_id: str, session: StreamSession, mailbox: Mailbox) -> None:
    max_bytes = int(services.settings.max_image_mb * 2**20)
    while True:
        item, skipped = await mailbox.take()
        h = item.header
        try:
            if len(item.data) > max_bytes:
                raise TooLarge(f"frame larger than {services.settings.max_image_mb:g} MiB")
            telemetry = Telemetry(altitude_m=h.altitude_m, heading_deg=h.heading_deg, hfov_deg=h.hfov_deg,
                                  altitude_msl_m=h.altitude_msl_m,
                                  time_usec=h.time_usec if h.time_usec is not None else item.received_usec)
            result = await run_in_threadpool(_localize_frame, session, item.data, telemetry, h.t)
        except VNPSError as exc:
            _, code = status_of(exc)
            await ws.send_json(_error(h.seq, code, str(exc)))
            continue
        fix = FixPublic.of(result.fix).model_dump()
        message = {
            "type": "fix", "seq": h.seq, "t": h.t, **fix, "match": fix["status"], "status": result.state,
            "accepted": result.accepted, "skipped": skipped, "session_id": session_id,
            "latency_ms": round((time.perf_counter() - item.received) * 1e3, 2),
        }
        await ws.send_json(message)
        services.events.publish({k: v for k, v in message.items() if k != "candidates"} | {"type": "fix"})


def _localize_frame(session: StreamSession, data: bytes, telemetry: Telemetry, t: float):  # noqa: ANN202
    return session.process(decode_image(data), telemetry, t)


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
