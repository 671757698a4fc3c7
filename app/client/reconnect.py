"""A stream that survives the service going away: reconnection with exponential backoff.

    stream = ReconnectingStream(client, region_id, on_session=print)
    answer = await stream.send(header, jpeg)  # None while the service is unreachable: the frame is dropped

Frames are never queued while the service is down (a position from an old frame is worth nothing to an
autopilot); each reconnection starts a new session. Refusals that retrying cannot fix (an unknown region,
a bad key) raise `StreamRefused`; everything else is retried.
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable, Mapping
from typing import Any

from websockets.exceptions import ConnectionClosed, InvalidHandshake

from app.client.errors import APIError, StreamRefused
from app.client.http import AsyncClient
from app.client.stream import JSON, AsyncStream

PERMANENT = frozenset({"not_found", "unauthorized", "forbidden", "invalid_input"})  # refusals a retry cannot fix
TRANSIENT = (ConnectionClosed, InvalidHandshake, OSError, TimeoutError)


class Backoff:
    """Delays between attempts: `initial_s`, times `factor` after each failure up to `max_s`, +-`jitter` share."""

    def __init__(self, initial_s: float = 0.5, max_s: float = 10.0, factor: float = 2.0, jitter: float = 0.2,
                 rng: random.Random | None = None) -> None:
        if not (0 < initial_s <= max_s) or factor < 1 or not (0 <= jitter < 1):
            raise ValueError("need 0 < initial_s <= max_s, factor >= 1 and 0 <= jitter < 1")
        self.initial_s, self.max_s, self.factor, self.jitter = initial_s, max_s, factor, jitter
        self.rng = rng or random.Random()
        self.failures = 0

    def next(self) -> float:
        """The delay before the next attempt (and count a failure)."""
        base = min(self.max_s, self.initial_s * self.factor ** self.failures)
        self.failures += 1
        return base * (1.0 + self.jitter * (2.0 * self.rng.random() - 1.0))

    def reset(self) -> None:
        """After a success: the next failure waits `initial_s` again."""
        self.failures = 0


class ReconnectingStream:
    """An `AsyncStream` that reopens itself: `send` returns the answer, or None while the service is down.

    `on_session(hello)` runs for every session opened (the first and each reconnection);
    `on_down(reason)` when a connection is lost or an attempt fails.
    """

    def __init__(self, client: AsyncClient, region_id: str, *, timeout: float = 10.0,
                 camera_yaw_offset_deg: float | None = None, backoff: Backoff | None = None,
                 on_session: Callable[[JSON], None] | None = None,
                 on_down: Callable[[str], None] | None = None) -> None:
        self.client, self.region_id, self.timeout = client, region_id, timeout
        self.camera_yaw_offset_deg = camera_yaw_offset_deg
        self.backoff = backoff or Backoff()
        self.on_session, self.on_down = on_session, on_down
        self._stream: AsyncStream | None = None
        self._retry_at = 0.0  # time.monotonic() before which no attempt is made
        self.sessions = 0  # sessions opened so far
        self.outages = 0  # connections lost or attempts failed

    @property
    def connected(self) -> bool:
        return self._stream is not None

    @property
    def session_id(self) -> str | None:
        """The current session's id (None while disconnected)."""
        return self._stream.session_id if self._stream is not None else None

    async def _open(self) -> bool:
        if time.monotonic() < self._retry_at:
            return False
        stream = self.client.stream(self.region_id, timeout=self.timeout,
                                    camera_yaw_offset_deg=self.camera_yaw_offset_deg)
        try:
            await stream.open()
        except StreamRefused as exc:
            if exc.code in PERMANENT:
                raise
            self._failed(str(exc))
            return False
        except (*TRANSIENT, APIError) as exc:  # a malformed URL (InvalidURI) is not retried
            self._failed(f"{type(exc).__name__}: {exc}")
            return False
        self._stream = stream
        self.sessions += 1
        self.backoff.reset()
        if self.on_session is not None:
            self.on_session(stream.hello)
        return True

    def _failed(self, reason: str) -> None:
        self.outages += 1
        self._retry_at = time.monotonic() + self.backoff.next()
        if self.on_down is not None:
            self.on_down(reason)

    async def send(self, header: Mapping[str, Any], image: bytes) -> JSON | None:
        """Send one frame; its answer, or None when there is no connection now (the frame is dropped)."""
        if self._stream is None and not await self._open():
            return None
        assert self._stream is not None
        try:
            return await self._stream.send(header, image)
        except (*TRANSIENT, APIError) as exc:
            await self._drop()
            self._failed(f"{type(exc).__name__}: {exc}")
            return None

    async def _drop(self) -> None:
        stream, self._stream = self._stream, None
        if stream is not None:
            try:
                await stream.close()
            except (*TRANSIENT, RuntimeError):
                pass

    async def close(self) -> None:
        """End the current session, if any."""
        await self._drop()
