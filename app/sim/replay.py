"""Stream a flight directory (vnps-flight/1) to a running server over /v1/stream: `vnps replay`."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from typing import Any

from app.client import JSON, AsyncClient
from app.sim.recording import Flight, FlightFrame, from_lonlat


def frame_header(f: FlightFrame, telemetry: bool) -> dict[str, Any]:
    """The stream header of a recorded frame: its seq and time, the camera's hfov, altitude and heading if asked."""
    header: dict[str, Any] = {"type": "frame", "seq": f.seq, "t": f.t}
    if f.telemetry.get("hfov_deg") is not None:
        header["hfov_deg"] = f.telemetry["hfov_deg"]
    if telemetry:
        header |= {k: f.telemetry[k] for k in ("altitude_m", "heading_deg") if f.telemetry.get(k) is not None}
    return header


async def stream_flight(base_url: str, region_id: str, flight: Flight, telemetry: bool, api_key: str | None = None,
                        on_fix: Callable[[FlightFrame, JSON], None] | None = None,
                        timeout: float = 600.0) -> list[JSON]:
    """Send each frame (header + JPEG), wait for its answer; returns the answers in frame order.

    `base_url` is the server's (http(s):// or ws(s)://); a refused stream raises `app.client.StreamRefused`."""
    answers: list[JSON] = []
    async with AsyncClient(base_url, api_key, timeout) as client, client.stream(region_id) as stream:
        for f in flight:
            answer = await stream.send(frame_header(f, telemetry), flight.jpeg(f))
            answers.append(answer)
            if on_fix is not None:
                on_fix(f, answer)
    return answers


def replay(base_url: str, region_id: str, flight: Flight, telemetry: bool, api_key: str | None) -> list[float]:
    """Print each fix and its error against the flight's truth; returns the errors of tracking fixes."""
    errors: list[float] = []

    def show(f: FlightFrame, fix: JSON) -> None:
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

    asyncio.run(stream_flight(base_url, region_id, flight, telemetry, api_key, show))
    if errors:
        rmse = math.sqrt(sum(e * e for e in errors) / len(errors))
        print(f"tracked {len(errors)}/{len(flight.frames)} frames: RMSE {rmse:.1f} m, max {max(errors):.1f} m")
    return errors
