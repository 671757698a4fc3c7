"""The gate in front of every request and WebSocket (pure ASGI, before any route or body is read).

- With auth off (`VNPS_AUTH=false`), only connections that arrived on a loopback socket are served: the
  address is the server's own end of the real connection (the ASGI `server` entry), whatever started the
  app and whatever `VNPS_HOST` says. Such a server answers only `Host` headers naming loopback (or
  `VNPS_ALLOWED_HOSTS`), which defeats DNS rebinding, and refuses state-changing requests and WebSockets
  whose `Origin` is another site (cross-site form posts, foreign pages opening `/v1/events`).
- Request bodies are bounded before they are read: by Content-Length, and while reading for bodies
  without one (uploads: VNPS_MAX_UPLOAD_MB; one-shot images: VNPS_MAX_IMAGE_MB; anything else: 1 MiB).
"""

from __future__ import annotations

import ipaddress
import json
import re
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any
from urllib.parse import urlsplit

from app.config import Settings
from app.errors import TooLarge

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

LOOPBACK_NAMES = {"localhost", "127.0.0.1", "::1", "[::1]"}
UNSAFE_METHODS = {"POST", "PUT", "PATCH", "DELETE"}
SMALL_BODY = 1 << 20
FORM_SLACK = 4 << 20  # form fields and multipart framing around a file
UPLOAD_PATHS = re.compile(r"^/v1/regions(/[^/]+/ingest)?/?$")


def is_loopback_socket(server: Any) -> bool:
    """Whether the server end of a connection (the ASGI `server` entry) is a loopback address or a unix socket."""
    if not server:
        return False
    host, port = server[0], server[1] if len(server) > 1 else None
    if port is None and isinstance(host, str) and host.startswith("/"):
        return True  # a unix domain socket: reachable only from this machine
    try:
        address = ipaddress.ip_address(str(host).split("%")[0])
    except ValueError:
        return False
    if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
        address = address.ipv4_mapped
    return address.is_loopback


def host_name(value: str) -> str:
    """The name part of a Host header or an origin's netloc (no port), lower case."""
    value = value.strip().lower()
    if value.startswith("["):
        return value[: value.find("]") + 1] if "]" in value else value
    return value.rsplit(":", 1)[0] if value.count(":") == 1 else value


class Guard:
    """ASGI middleware applying the rules in the module docstring."""

    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app = app
        self.settings = settings
        self.hosts = LOOPBACK_NAMES | {h.lower() for h in settings.allowed_hosts}
        self.origins = {o.rstrip("/").lower() for o in settings.cors_origins}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        refusal = None if self.settings.auth else self._refusal(scope, headers)
        if refusal is None and scope["type"] == "http":
            refusal, receive = self._bounded(scope, headers, receive)
        if refusal is None:
            await self.app(scope, receive, send)
            return
        status, code, detail = refusal
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 1008, "reason": detail[:120]})
            return
        body = json.dumps({"detail": detail, "code": code}).encode()
        await send({"type": "http.response.start", "status": status,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                                (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})

    def _refusal(self, scope: Scope, headers: dict[str, str]) -> tuple[int, str, str] | None:
        """Why a request to an auth-off server is refused (None: it is not)."""
        if not is_loopback_socket(scope.get("server")):
            return 403, "forbidden", ("this server runs without API keys (VNPS_AUTH=false) and so answers only "
                                      "connections to a loopback address")
        host = headers.get("host", "")
        if host_name(host) not in self.hosts:
            return 403, "forbidden", "the Host header does not name this server (auth is off: loopback names only)"
        unsafe = scope["type"] == "websocket" or scope.get("method", "GET") in UNSAFE_METHODS
        origin = headers.get("origin")
        if unsafe and origin is not None and not self._same_site(origin, host):
            return 403, "forbidden", "cross-origin requests are refused while auth is off"
        return None

    def _same_site(self, origin: str, host: str) -> bool:
        if origin.rstrip("/").lower() in self.origins:
            return True
        parts = urlsplit(origin)
        return parts.scheme in ("http", "https") and parts.netloc.lower() == host.strip().lower()

    def _bounded(
        self, scope: Scope, headers: dict[str, str], receive: Receive,
    ) -> tuple[tuple[int, str, str] | None, Receive]:
        """A refusal when the declared body is over the path's limit, else `receive` cut at that limit."""
        path, method = scope.get("path", ""), scope.get("method", "GET")
        settings = self.settings
        if method == "POST" and UPLOAD_PATHS.match(path):
            limit = int(settings.max_upload_mb * 2**20) + FORM_SLACK
        elif method == "POST" and path == "/v1/localize":
            limit = int(settings.max_image_mb * 2**20) + FORM_SLACK
        else:
            limit = SMALL_BODY
        declared = headers.get("content-length", "")
        if declared.isdigit() and int(declared) > limit:
            return (413, "too_large", f"the request body is larger than the limit of {limit / 2**20:g} MiB"), receive
        seen = 0

        async def counted() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise TooLarge(f"the request body is larger than the limit of {limit / 2**20:g} MiB")
            return message

        return None, counted
