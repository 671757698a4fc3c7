"""`WS /v1/stream` across regions, against a real uvicorn server: a stream without region_id picks the region
that holds the flight and hands its track over to the neighbouring region (another UTM zone) at the border."""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import websockets
from neighbours import TILE_CRS, WEST_COLS, tile_x
from support import NAIP_2020, ServerThread

from app.client import Client
from app.config import Settings
from app.geo.grid import from_wgs84, to_wgs84
from app.sim.flight import Camera, SimFrame, load_rgb, render_flight
from app.sim.route import Pose
from app.store.models import Region

STEP_M = 15.0  # 30 m/s at 2 frames/s
FRAMES = 150  # tile columns 100 -> 547: from 500 m inside the west region to 335 m past its eastern edge
AROUND = 25  # frames either side of the handover that must all be tracked within 30 m


@pytest.fixture(scope="module")
def crossing() -> list[SimFrame]:
    """An eastward flight at 420 m along the tile's middle row, rendered from the 2020 image (the maps are 2012)."""
    image, transform = load_rgb(NAIP_2020)
    y = transform.f + image.shape[0] * transform.e / 2
    poses = [Pose(0.5 * i, tile_x(100) + STEP_M * i, y, 420.0, 90.0) for i in range(FRAMES)]
    return list(render_flight(image, transform, poses, Camera(), seed=3))


@pytest.fixture(scope="module")
def server(neighbour_regions: tuple[Settings, Region, Region]) -> Iterator[ServerThread]:
    """A real server over the two neighbouring regions, auth off."""
    with ServerThread(neighbour_regions[0]) as running:
        yield running


def header(seq: int, frame: SimFrame) -> dict[str, Any]:
    """A frame header with the frame's telemetry."""
    return {"type": "frame", "seq": seq, "t": frame.pose.t, "altitude_m": frame.altitude_m,
            "heading_deg": frame.heading_deg, "hfov_deg": 60.0}


def fly(server: ServerThread, frames: list[SimFrame], region_id: str | None = None,
        **options: Any) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Stream the frames through one session; returns its hello and the fixes."""
    with Client(f"http://127.0.0.1:{server.port}", timeout=60.0) as vnps, \
            vnps.stream(region_id, **options) as stream:
        fixes = list(stream.send_all((header(seq, f), f.jpeg) for seq, f in enumerate(frames)))
        return stream.hello, fixes


def error_m(fix: dict[str, Any], pose: Pose) -> float:
    """Ground distance (m) of a fix from the true nadir, through lat/lon (each region has its own CRS)."""
    if fix.get("lat") is None:
        return math.inf
    x, y = from_wgs84(TILE_CRS, [fix["lon"]], [fix["lat"]])
    return math.hypot(float(x[0]) - pose.x, float(y[0]) - pose.y)


def test_a_flight_crossing_into_the_neighbour_region_keeps_tracking(
    server: ServerThread, neighbour_regions: tuple[Settings, Region, Region], crossing: list[SimFrame]
) -> None:
    _, west, east = neighbour_regions
    hello, fixes = fly(server, crossing)
    assert hello["handover"] is True and sorted(hello["regions"]) == sorted([west.id, east.id])
    assert [f["type"] for f in fixes] == ["fix"] * FRAMES
    assert {f["session_id"] for f in fixes} == {hello["session_id"]}
    states = [f["status"] for f in fixes]
    regions = [f["region_id"] for f in fixes]
    locked = states.index("tracking")
    moved = next(i for i in range(locked, FRAMES) if regions[i] == east.id)
    errors = [error_m(f, frame.pose) for f, frame in zip(fixes, crossing, strict=True)]
    around = errors[moved - AROUND : moved + AROUND]
    rmse = math.sqrt(float(np.mean(np.square(errors[locked:]))))
    print(f"locked at frame {locked} in {regions[locked]}, handed over to {east.id} at frame {moved} (tile column "
          f"{(crossing[moved].pose.x - tile_x(0)) / 5:.0f}); errors around it max {max(around):.1f} m; "
          f"tracking RMSE {rmse:.1f} m, max {max(errors[locked:]):.1f} m over {FRAMES - locked} frames")
    assert locked <= 25 and regions[locked] == west.id  # the flight starts where only the west region reaches
    assert states[locked:] == ["tracking"] * (FRAMES - locked)  # never loses its track, across the border too
    assert regions[locked:moved] == [west.id] * (moved - locked) and regions[moved:] == [east.id] * (FRAMES - moved)
    border = tile_x(WEST_COLS[1])
    assert crossing[moved].pose.x < border - 250.0  # handed over while the frame still lay inside the west map
    assert crossing[-1].pose.x > border + 300.0  # ... and tracked on until its frames (480 m wide) lie past its edge
    assert {f["crs"] for f in fixes[moved:]} == {"EPSG:32613"} and fixes[moved - 1]["crs"] == "EPSG:26914"
    assert max(around) < 30.0 and max(errors[locked:]) < 30.0
    with Client(f"http://127.0.0.1:{server.port}") as vnps:
        listed = vnps.session(hello["session_id"])  # closed now, kept for the viewer
    assert listed["region_id"] == east.id and listed["state"] == "tracking" and listed["frames"] == FRAMES
    lon, lat = to_wgs84(TILE_CRS, [crossing[-1].pose.x], [crossing[-1].pose.y])
    x, y = from_wgs84(fixes[-1]["crs"], lon, lat)  # x / y are in the east region's own CRS
    assert math.hypot(fixes[-1]["x"] - float(x[0]), fixes[-1]["y"] - float(y[0])) < 30.0


def test_a_stream_opened_on_a_region_stays_on_it(
    server: ServerThread, neighbour_regions: tuple[Settings, Region, Region], crossing: list[SimFrame]
) -> None:
    _, west, _ = neighbour_regions
    hello, pinned = fly(server, crossing[:110], west.id)  # past where a roaming stream hands over (frame ~100)
    assert hello["handover"] is False and hello["regions"] == [west.id]
    assert {f["region_id"] for f in pinned} == {west.id} and {f["crs"] for f in pinned} == {"EPSG:26914"}
    assert pinned[-1]["status"] == "tracking"  # today's single-region stream, unchanged


def test_an_explicit_handover_option_lets_a_pinned_stream_move(
    server: ServerThread, neighbour_regions: tuple[Settings, Region, Region], crossing: list[SimFrame]
) -> None:
    _, west, east = neighbour_regions
    hello, fixes = fly(server, crossing[:110], west.id, handover=True)
    assert hello["handover"] is True and hello["regions"] == [west.id] and hello["region_id"] == west.id
    assert fixes[-1]["region_id"] == east.id and fixes[-1]["status"] == "tracking"


def test_a_prior_chooses_the_candidate_regions(server: ServerThread,
                                               neighbour_regions: tuple[Settings, Region, Region]) -> None:
    _, west, east = neighbour_regions
    far_east = east.bounds.east - 0.002  # type: ignore[union-attr]  # a few hundred metres inside the east edge
    mid = (east.bounds.south + east.bounds.north) / 2  # type: ignore[union-attr]
    with Client(f"http://127.0.0.1:{server.port}", timeout=30.0) as vnps:
        with vnps.stream(None, prior=(mid, far_east, 300.0)) as narrow:
            pass
        with vnps.stream(None, prior=(mid, far_east, 20_000.0)) as wide:
            pass
    assert narrow.hello["regions"] == [east.id] and narrow.hello["region_id"] == east.id
    assert wide.hello["regions"] == [east.id, west.id]  # nearest first


@pytest.mark.parametrize(("query", "words"), [
    ("prior_lat=47.02&prior_lon=-99.15", "needs all of prior_lat, prior_lon and prior_radius_m"),
    ("prior_lat=47.02&prior_lon=-99.15&prior_radius_m=-5", "prior_radius_m must be a positive"),
    ("prior_lat=47.02&prior_lon=-99.15&prior_radius_m=nan", "prior_radius_m must be a positive"),
    ("prior_lat=95&prior_lon=-99.15&prior_radius_m=100", "prior_lat and prior_lon must be finite degrees"),
    ("prior_lat=10&prior_lon=10&prior_radius_m=1000", "no ready region lies within 1000 m of the prior"),
    ("region_id={west}&prior_lat=47.02&prior_lon=-99.15&prior_radius_m=100", "a stream given region_id takes no prior"),
])
def test_bad_search_options_are_refused(server: ServerThread, neighbour_regions: tuple[Settings, Region, Region],
                                        query: str, words: str) -> None:
    _, west, _ = neighbour_regions
    message, code = asyncio.run(refusal(f"{server.ws_url}/v1/stream?{query.format(west=west.id)}"))
    assert message["type"] == "error" and message["code"] == "invalid_input" and words in message["message"]
    assert code == 1008


def test_more_candidate_regions_than_allowed_are_refused(neighbour_regions: tuple[Settings, Region, Region]) -> None:
    settings, _, _ = neighbour_regions
    with ServerThread(settings.model_copy(update={"max_search_regions": 1})) as running:
        message, code = asyncio.run(refusal(f"{running.ws_url}/v1/stream"))
    assert message["code"] == "invalid_input" and code == 1008
    assert "there are 2 ready regions, more than VNPS_MAX_SEARCH_REGIONS (1)" in message["message"]


async def refusal(url: str) -> tuple[dict[str, Any], int | None]:
    """The error message a refused stream sends, and its close code."""
    async with websockets.connect(url) as ws:
        message = json.loads(await asyncio.wait_for(ws.recv(), 10))
        with pytest.raises(websockets.ConnectionClosed) as closed:
            await asyncio.wait_for(ws.recv(), 10)
    return message, closed.value.rcvd.code if closed.value.rcvd else None
