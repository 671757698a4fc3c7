"""Frame work for the stream and the one-shot route: decoding within the budgets, a bounded number of frames
processed at once, and work stopped when nobody waits for its answer."""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import Awaitable, Callable
from typing import TypeVar

import numpy as np
from fastapi import FastAPI
from fastapi.concurrency import run_in_threadpool

from app.api.work_gate import WorkGate
from app.localize.cancel import cancellable
from app.localize.frame import decode_image
from app.services import Services

T = TypeVar("T")
POLL_S = 0.25


def decode_frame(services: Services, data: bytes) -> np.ndarray:
    """An image decoded within the server's budgets (VNPS_MAX_IMAGE_PIXELS, VNPS_REQUEST_MEMORY_MB) and
    shrunk to the engine's work budget."""
    settings = services.settings
    return decode_image(data, max_pixels=settings.max_image_pixels,
                        max_bytes=int(settings.request_memory_mb * 2**20),
                        work_max_px=services.engine.config.frame.work_max_px)


def work_gate(app: FastAPI) -> WorkGate:
    """The app's limit on frames processed at once (VNPS_WORK_CONCURRENCY)."""
    gate: WorkGate = app.state.work_gate
    return gate


def _run(cancel: threading.Event, fn: Callable[[], T]) -> T:
    with cancellable(cancel):
        return fn()


async def run_frame_work(
    gate: WorkGate, fn: Callable[[], T], cancel: threading.Event | None = None,
    gone: Callable[[], Awaitable[bool]] | None = None, search: bool = False,
) -> T:
    """Run `fn` in a worker thread once the gate admits it (to a search slot when `search`: a stream frame
    that searches the region). It is cancelled (`app.localize.cancel`) when `gone()` turns true or when this
    coroutine is cancelled; the gate is held until the thread has stopped."""
    cancel = cancel or threading.Event()
    async with gate.admit(search):
        task = asyncio.ensure_future(run_in_threadpool(_run, cancel, fn))
        try:
            while True:
                done, _ = await asyncio.wait({task}, timeout=POLL_S)
                if done:
                    return task.result()
                if gone is not None and await gone():
                    cancel.set()
        except asyncio.CancelledError:
            cancel.set()
            with contextlib.suppress(BaseException):
                await asyncio.wait({task})  # the thread stops at its next checkpoint
            raise
