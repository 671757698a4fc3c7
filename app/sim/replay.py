"""Stream a flight directory (vnps-flight/1) to a running server over /v1/stream: `vnps replay`.

The station's telemetry is the flight's: hfov, altitude and heading, and roll / pitch when the flight
has them (the stream header takes them as `roll_deg` / `pitch_deg`).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from typing import Any

from app.client import JSON, AsyncClient
from app.sim.recording import Flight, FlightFrame, from_lonlat, to_lonlat

TELEMETRY = ("altitude_m", "heading_deg")
ATTITUDE = ("roll_deg", "pitch_deg")


def frame_telemetry(f: FlightFrame, telemetry: bool, attitude: bool = True) -> dict[str, float]:
    """What a frame's station sends: the hfov; with `telemetry` its altitude and heading, and (unless
    `attitude` is off) its roll and pitch; each only where the flight has it."""
    keys = ("hfov_deg",) + (TELEMETRY + (ATTITUDE if attitude else ()) if telemetry else ())
    return {k: v for k in keys if (v := f.telemetry.get(k)) is not None}


def frame_header(f: FlightFrame, telemetry: bool, attitude: bool = True) -> dict[str, Any]:
    """The stream header of a recorded frame: its seq and time and `frame_telemetry`."""
    return {"type": "frame", "seq": f.seq, "t": f.t, **frame_telemetry(f, telemetry, attitude)}


async def stream_flight(base_url: str, region_id: str, flight: Flight, telemetry: bool, api_key: str | None = None,
                        on_fix: Callable[[FlightFrame, JSON], None] | None = None,
                        timeout: float = 600.0, attitude: bool = True,
                        declared: dict[str, float] | None = None) -> list[JSON]:
    """Send each frame (header + JPEG), wait for its answer; returns the answers in frame order.

    `base_url` is the server's (http(s):// or ws(s)://); a refused stream raises `app.client.StreamRefused`.
    `attitude` False withholds the roll / pitch telemetry while sending the rest; `declared` goes with every
    frame (what the station knows of its camera, e.g. `tilt_sigma_deg`)."""
    answers: list[JSON] = []
    async with AsyncClient(base_url, api_key, timeout) as client, client.stream(region_id) as stream:
        for f in flight:
            answer = await stream.send(frame_header(f, telemetry, attitude) | (declared or {}), flight.jpeg(f))
            answers.append(answer)
            if on_fix is not None:
                on_fix(f, answer)
    return answers


def fix_center_lonlat(fix: JSON) -> tuple[float, float] | None:
    """(lon, lat) of a fix's image centre: its `image_center` when it has one, else its position (a fix
    without one treats the frame as nadir, so its position is its image centre); None without a position."""
    c = fix.get("image_center")
    if isinstance(c, dict):
        if c.get("lat") is not None and c.get("lon") is not None:
            return float(c["lon"]), float(c["lat"])
        if c.get("x") is not None and c.get("y") is not None and fix.get("crs"):
            lon, lat = to_lonlat(str(fix["crs"]), [float(c["x"])], [float(c["y"])])
            return lon[0], lat[0]
    if fix.get("lat") is None or fix.get("lon") is None:
        return None
    return float(fix["lon"]), float(fix["lat"])


def replay(base_url: str, region_id: str, flight: Flight, telemetry: bool, api_key: str | None,
           attitude: bool = True) -> list[float]:
    """Print each fix's error against the flight's truth (the nadir) and its image centre's error against
    the truth's image centre; returns the nadir errors of tracking fixes."""
    errors: list[float] = []

    def show(f: FlightFrame, fix: JSON) -> None:
        if fix.get("type") != "fix":
            print(f"  {f.seq:5d}  error: {fix.get('message')}")
            return
        err = centre_err = math.nan
        if fix.get("lat") is not None and f.truth.get("x") is not None:
            x, y = from_lonlat(flight.crs, [fix["lon"]], [fix["lat"]])
            err = math.hypot(x[0] - f.truth["x"], y[0] - f.truth["y"])
            if fix["status"] == "tracking":
                errors.append(err)
        centre, truth_centre = fix_center_lonlat(fix), f.image_center
        if centre is not None and truth_centre is not None:
            x, y = from_lonlat(flight.crs, [centre[0]], [centre[1]])
            centre_err = math.hypot(x[0] - truth_centre[0], y[0] - truth_centre[1])
        print(f"  {f.seq:5d}  {fix['status']:12} {fix['match']:9} {err:8.1f} m  centre {centre_err:8.1f} m"
              f"  conf {fix['confidence']:.2f}  {fix['latency_ms']:7.1f} ms")

    asyncio.run(stream_flight(base_url, region_id, flight, telemetry, api_key, show, attitude=attitude))
    if errors:
        rmse = math.sqrt(sum(e * e for e in errors) / len(errors))
        print(f"tracked {len(errors)}/{len(flight.frames)} frames: RMSE {rmse:.1f} m, max {max(errors):.1f} m")
    return errors
