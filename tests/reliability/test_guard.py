"""Auth off only for loopback sockets, whatever started the app; with auth off, foreign Host headers and
cross-origin state changes are refused; CORS stays off unless configured."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import httpx
import pytest
import websockets
from fastapi import FastAPI
from fastapi.testclient import TestClient
from support import LOCAL_URL, ServerThread, make_settings

from app.api.app import create_app
from app.config import Settings


async def call(app: FastAPI, server: Any, path: str = "/v1/regions", method: str = "GET") -> tuple[int, dict[str, Any]]:
    """One request straight into the ASGI app, as a server would make it with `server` as its own end of the
    connection (no socket is opened: the address is only what the app is told)."""
    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": method, "scheme": "http",
             "path": path, "raw_path": path.encode(), "query_string": b"", "root_path": "",
             "headers": [(b"host", b"localhost:8000")], "client": ("127.0.0.1", 50000), "server": server}
    sent: list[dict[str, Any]] = []

    async def receive() -> dict[str, Any]:
        return {"type": "http.request", "body": b"", "more_body": False}

    async def send(message: dict[str, Any]) -> None:
        sent.append(message)

    await app(scope, receive, send)
    status = next(m["status"] for m in sent if m["type"] == "http.response.start")
    body = b"".join(m.get("body", b"") for m in sent if m["type"] == "http.response.body")
    return status, json.loads(body or b"null")


@pytest.mark.parametrize(("server", "allowed"), [
    (("127.0.0.1", 8000), True), (("127.3.4.5", 8000), True), (("::1", 8000), True),
    (("::ffff:127.0.0.1", 8000), True), (("/run/vnps.sock", None), True),
    (("192.168.1.10", 8000), False), (("10.0.0.7", 8000), False), (("::ffff:192.168.1.10", 8000), False),
    (("0.0.0.0", 8000), False), (("testserver", 80), False), (None, False),
])
def test_auth_off_serves_only_loopback_sockets(server: Any, allowed: bool, settings: Settings) -> None:
    app = create_app(settings)  # auth off, whatever VNPS_HOST says: the socket decides
    with TestClient(app, base_url=LOCAL_URL) as client:  # runs the lifespan
        status, body = client.portal.call(call, app, server)
    if allowed:
        assert status == 200, body
    else:
        assert status == 403 and body["code"] == "forbidden" and "loopback" in body["detail"], body


def test_auth_on_serves_any_socket_with_a_key(tmp_path: Path, model_dir: Path) -> None:
    settings = make_settings(tmp_path / "data", model_dir, auth=True)
    app = create_app(settings)
    with TestClient(app, base_url=LOCAL_URL) as client:
        status, body = client.portal.call(call, app, ("192.168.1.10", 8000))
    assert status == 401 and body["code"] == "unauthorized"


def test_foreign_host_and_origin_are_refused_when_auth_is_off(settings: Settings) -> None:
    with ServerThread(settings) as server:
        base, port = f"http://127.0.0.1:{server.port}", server.port
        same = f"http://127.0.0.1:{port}"
        hosts = {h: httpx.get(f"{base}/v1/regions", headers={"Host": h}).status_code
                 for h in ("evil.example", f"evil.example:{port}", f"localhost:{port}", f"127.0.0.1:{port}")}
        posts = {o: httpx.post(f"{base}/v1/regions", data={"name": "x"}, headers={"Origin": o}).status_code
                 for o in ("http://evil.example", "null", f"http://localhost.evil.example:{port}", same)}
        delete = httpx.delete(f"{base}/v1/regions/x", headers={"Origin": "http://evil.example"}).status_code
        plain_get = httpx.get(f"{base}/v1/regions", headers={"Origin": "http://evil.example"})

        async def feed(origin: str) -> str:
            try:
                async with websockets.connect(f"{server.ws_url}/v1/events", origin=origin) as ws:  # type: ignore[arg-type]
                    return json.loads(await asyncio.wait_for(ws.recv(), 10))["type"]
            except websockets.InvalidStatus as exc:
                return str(exc.response.status_code)

        feeds = {o: asyncio.run(feed(o)) for o in ("http://evil.example", same)}
    assert hosts == {"evil.example": 403, f"evil.example:{port}": 403, f"localhost:{port}": 200, f"127.0.0.1:{port}": 200}
    assert posts == {"http://evil.example": 403, "null": 403, f"http://localhost.evil.example:{port}": 403, same: 422}
    assert delete == 403
    assert plain_get.status_code == 200 and "access-control-allow-origin" not in plain_get.headers  # CORS off
    assert feeds == {"http://evil.example": "403", same: "hello"}


def test_cors_origins_when_configured(settings: Settings) -> None:
    settings = settings.model_copy(update={"cors_origins": ["http://viewer.example"]})
    with ServerThread(settings) as server:
        base = f"http://127.0.0.1:{server.port}"
        preflight = httpx.options(f"{base}/v1/regions", headers={
            "Origin": "http://viewer.example", "Access-Control-Request-Method": "POST"})
        post = httpx.post(f"{base}/v1/regions", data={"name": "x"}, headers={"Origin": "http://viewer.example"})
        other = httpx.post(f"{base}/v1/regions", data={"name": "x"}, headers={"Origin": "http://evil.example"})
    assert preflight.status_code == 200 and preflight.headers["access-control-allow-origin"] == "http://viewer.example"
    assert post.status_code == 422 and post.headers["access-control-allow-origin"] == "http://viewer.example"
    assert other.status_code == 403
