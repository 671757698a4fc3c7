"""Stream a flight directory (vnps-flight/1) to a running server over /v1/stream: `vnps replay`."""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import Callable
from typing import Any

import websockets

from app.sim.recording import Flight, FlightFrame, from_lonlat


async def stream_flight(url: str, flight: Flight, telemetry: bool, headers: dict[str, str] | None = None,
                        on_fix: Callable[[FlightFrame, dict[str, Any]], None] | None = None) -> list[dict[str, Any]]:
    """Send each frame (header + JPEG), wait for its answer; returns the answers in frame order."""
    answers: list[dict[str, Any]] = []
    async with websockets.connect(url, additional_headers=headers or {}, max_size=2**24) as ws:
        hello = json.loads(await ws.recv())
        if hello.get("type") == "error":
            raise RuntimeError(f"the server refused the stream: {hello.get('message')}")
        for f in flight:
            header: dict[str, Any] = {"type": "frame", "seq": f.seq, "t": f.t}
            if f.telemetry.get("hfov_deg") is not None:
                header["hfov_deg"] = f.telemetry["hfov_deg"]
            if telemetry:
                header |= {k: f.telemetry[k] for k in ("altitude_m", "heading_deg") if f.telemetry.get(k) is not None}
            await ws.send(json.dumps(header))
            await ws.send(flight.jpeg(f))
            answer = json.loads(await ws.recv())
            answers.append(answer)
            if on_fix is not None:
                on_fix(f, answer)
    return answers


def replay(base_ws: str, region_id: str, flight: Flight, telemetry: bool, api_key: str | None) -> list[float]:
    """Print each fix and its error against the flight's truth; returns the errors of tracking fixes."""
    errors: list[float] = []

    def show(f: FlightFrame, fix: dict[str, Any]) -> None:
        if fix.get("type") != "fix":
            print(f"  {f.seq:5d}  error: {fix.get('message')}")
            return
        err = math.nan
        if fix.get("lat") is not None and f.truth.get("x") is not None:
            x, y = from_lonlat(flight.crs, [fix["lon"]], [fix["lat"]])
            err = math.hypot(x[0] - f.truth["x"], y[0] - f.truth["y"])  # type: ignore[operator]
            if fix["status"] == "tracking":
                errors.append(err)
        print(f"  {f.seq:5d}  {fix['status']:12} {fix['match']:9} {err:8.1f} m  conf {fix['confidence']:.2f}"
              f"  {fix['latency_ms']:7.1f} ms")

    headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
    asyncio.run(stream_flight(f"{base_ws}/v1/stream?region_id={region_id}", flight, telemetry, headers, show))
    if errors:
        rmse = math.sqrt(sum(e * e for e in errors) / len(errors))
        print(f"tracked {len(errors)}/{len(flight.frames)} frames: RMSE {rmse:.1f} m, max {max(errors):.1f} m")
    return errors
