"""The streaming session (`/v1/stream`) of the client, sync and async."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator, Iterable, Iterator, Mapping
from contextlib import AsyncExitStack, ExitStack
from typing import Any, TypeAlias
from urllib.parse import urlencode, urlsplit, urlunsplit

from websockets.asyncio.client import ClientConnection as AsyncConnection
from websockets.asyncio.client import connect as async_connect
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection as SyncConnection
from websockets.sync.client import connect as sync_connect

from app.client.errors import APIError, StreamRefused, error_of

JSON: TypeAlias = dict[str, Any]
Frame: TypeAlias = tuple[Mapping[str, Any], bytes]
MAX_MESSAGE = 2**24
CLOSE_WAIT_S = 5.0


def stream_url(base_url: str, region_id: str | None, camera_yaw_offset_deg: float | None = None, *,
               handover: bool = False, prior: tuple[float, float, float] | None = None) -> str:
    """The `/v1/stream` URL of a region (None: the server chooses among its ready regions, within `prior`
    (lat, lon, radius_m) when given): ws:// for an http:// base, wss:// for https://.

    `camera_yaw_offset_deg`: the camera's yaw from the vehicle's nose (fixes then report the vehicle's yaw);
    `handover`: a stream opened on a region may move to a neighbouring one (always so without region_id)."""
    parts = urlsplit(base_url)
    scheme = {"http": "ws", "https": "wss"}.get(parts.scheme, parts.scheme)
    params: dict[str, str] = {} if region_id is None else {"region_id": region_id}
    if camera_yaw_offset_deg is not None:
        params["camera_yaw_offset_deg"] = repr(float(camera_yaw_offset_deg))
    if handover:
        params["handover"] = "true"
    if prior is not None:
        params |= {k: repr(float(v)) for k, v in zip(("prior_lat", "prior_lon", "prior_radius_m"), prior, strict=True)}
    query = urlencode(params)
    return urlunsplit((scheme, parts.netloc, parts.path.rstrip("/") + "/v1/stream", query, ""))


def frame_header(seq: int, t: float, *, altitude_m: float | None = None, heading_deg: float | None = None,
                 hfov_deg: float | None = None, time_usec: int | None = None, altitude_msl_m: float | None = None,
                 roll_deg: float | None = None, pitch_deg: float | None = None) -> JSON:
    """A frame header for `send` with the telemetry that is known (None: left out; README, "The stream protocol").

    `roll_deg`, `pitch_deg`: the camera's attitude away from nadir (README, "Camera attitude")."""
    known = {"altitude_m": altitude_m, "heading_deg": heading_deg, "hfov_deg": hfov_deg, "time_usec": time_usec,
             "altitude_msl_m": altitude_msl_m, "roll_deg": roll_deg, "pitch_deg": pitch_deg}
    return {"seq": seq, "t": t} | {k: v for k, v in known.items() if v is not None}


def _message(data: str | bytes) -> JSON:
    message = json.loads(data)
    if not isinstance(message, dict):
        raise APIError(None, "bad_message", f"the stream sent a non-object message: {message!r}")
    return message


def _refusal(message: JSON, close_code: int | None) -> StreamRefused:
    return StreamRefused(None, str(message.get("code")), str(message.get("message")), close_code, message)


def _hello(message: JSON) -> JSON:
    if message.get("type") not in ("session", "error"):
        raise APIError(None, "bad_message", f"the stream opened with neither `session` nor `error`: {message}")
    return message


def _handshake_refusal(exc: InvalidStatus) -> StreamRefused:
    status = exc.response.status_code
    return StreamRefused(status, *error_of(status, exc.response.body.decode(errors="replace")))


def _frame_text(header: Mapping[str, Any]) -> str:
    return json.dumps({"type": "frame", **header})


class _Session:
    """What both streams know of their session: where it is and the server's `session` message."""

    def __init__(self, url: str, headers: Mapping[str, str], timeout: float) -> None:
        self.url, self.headers, self.timeout = url, dict(headers), timeout
        self.hello: JSON = {}

    @property
    def session_id(self) -> str:
        """The server's id of this session."""
        return str(self.hello["session_id"])


class Stream(_Session):
    """One session on `/v1/stream` (sync): `send` a frame, get its `fix` or `error` message back.

    Frames go one at a time (each waits for its answer), so the server never drops one as stale."""

    def __init__(self, url: str, headers: Mapping[str, str], timeout: float) -> None:
        super().__init__(url, headers, timeout)
        self._ws: SyncConnection | None = None
        self._stack = ExitStack()

    def open(self) -> Stream:
        """Connect and read the `session` message; `StreamRefused` if the server sends an error instead."""
        with ExitStack() as stack:  # closes the connection unless the session starts
            try:
                ws = stack.enter_context(sync_connect(self.url, additional_headers=self.headers, max_size=MAX_MESSAGE,
                                                      open_timeout=self.timeout))
            except InvalidStatus as exc:
                raise _handshake_refusal(exc) from None
            hello = _hello(_message(ws.recv(self.timeout)))
            if hello["type"] == "error":
                try:
                    ws.recv(CLOSE_WAIT_S)  # the close frame that follows a refusal
                except (ConnectionClosed, TimeoutError):
                    pass
                raise _refusal(hello, ws.close_code)
            self._stack = stack.pop_all()
        self.hello, self._ws = hello, ws
        return self

    def send(self, header: Mapping[str, Any], image: bytes) -> JSON:
        """Send one frame (header fields as in the README or `frame_header`, `type` added) and its image; returns
        the answer."""
        if self._ws is None:
            raise RuntimeError("the stream is not open")
        self._ws.send(_frame_text(header))
        self._ws.send(image)
        return _message(self._ws.recv(self.timeout))

    def send_all(self, frames: Iterable[Frame]) -> Iterator[JSON]:
        """Send (header, image) pairs one by one; yields each answer."""
        for header, image in frames:
            yield self.send(header, image)

    def close(self) -> None:
        """End the session."""
        self._ws = None
        self._stack.close()

    def __enter__(self) -> Stream:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()


class AsyncStream(_Session):
    """`Stream` over websockets' asyncio client."""

    def __init__(self, url: str, headers: Mapping[str, str], timeout: float) -> None:
        super().__init__(url, headers, timeout)
        self._ws: AsyncConnection | None = None
        self._stack = AsyncExitStack()

    async def open(self) -> AsyncStream:
        """Connect and read the `session` message; `StreamRefused` if the server sends an error instead."""
        async with AsyncExitStack() as stack:  # closes the connection unless the session starts
            try:
                ws = await async_connect(self.url, additional_headers=self.headers, max_size=MAX_MESSAGE,
                                         open_timeout=self.timeout)
            except InvalidStatus as exc:
                raise _handshake_refusal(exc) from None
            stack.push_async_callback(ws.close)
            hello = _hello(_message(await asyncio.wait_for(ws.recv(), self.timeout)))
            if hello["type"] == "error":
                try:
                    await asyncio.wait_for(ws.recv(), CLOSE_WAIT_S)  # the close frame that follows a refusal
                except (ConnectionClosed, TimeoutError):
                    pass
                raise _refusal(hello, ws.close_code)
            self._stack = stack.pop_all()
        self.hello, self._ws = hello, ws
        return self

    async def send(self, header: Mapping[str, Any], image: bytes) -> JSON:
        """Send one frame (header fields as in the README or `frame_header`, `type` added) and its image; returns
        the answer."""
        if self._ws is None:
            raise RuntimeError("the stream is not open")
        await self._ws.send(_frame_text(header))
        await self._ws.send(image)
        return _message(await asyncio.wait_for(self._ws.recv(), self.timeout))

    async def send_all(self, frames: Iterable[Frame]) -> AsyncIterator[JSON]:
        """Send (header, image) pairs one by one; yields each answer."""
        for header, image in frames:
            yield await self.send(header, image)

    async def close(self) -> None:
        """End the session."""
        self._ws = None
        await self._stack.aclose()

    async def __aenter__(self) -> AsyncStream:
        return await self.open()

    async def __aexit__(self, *exc: object) -> None:
        await self.close()
