"""docs/asyncapi.yaml describes the messages the stream really sends (each checked against its schema)."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import jsonschema_rs
import websockets
import yaml
from support import REPO, ServerThread

from app.config import Settings
from app.store.models import Region

DOC = yaml.safe_load(Path(REPO / "docs" / "asyncapi.yaml").read_text())
MESSAGES = DOC["components"]["messages"]


def check(name: str, message: dict[str, Any]) -> None:
    jsonschema_rs.validate(MESSAGES[name]["payload"], message)


def test_stream_messages_match_the_documented_schemas(naip_region: tuple[Settings, Region], frame: bytes) -> None:
    settings, region = naip_region

    async def run(server: ServerThread) -> list[dict[str, Any]]:
        out = []
        async with websockets.connect(f"{server.ws_url}/v1/stream?region_id={region.id}", max_size=2**24) as ws:
            out.append(json.loads(await ws.recv()))
            header = {"type": "frame", "seq": 1, "t": 0.0, "altitude_m": 400.0, "heading_deg": 0.0, "hfov_deg": 60.0}
            for message in (json.dumps(header), frame, "{nope", json.dumps(header | {"seq": 2}), b"not an image"):
                await ws.send(message)
                if isinstance(message, bytes) or message == "{nope":
                    out.append(json.loads(await asyncio.wait_for(ws.recv(), 30)))
        async with websockets.connect(f"{server.ws_url}/v1/events") as feed:
            out.append(json.loads(await asyncio.wait_for(feed.recv(), 10)))
        return out

    with ServerThread(settings) as server:
        session, fix, bad, undecodable, hello = asyncio.run(run(server))
    check("session", session)
    check("fix", fix)
    check("error", bad)
    check("error", undecodable)
    check("hello", hello)
    assert (fix["type"], bad["code"], undecodable["code"]) == ("fix", "bad_message", "bad_image")
