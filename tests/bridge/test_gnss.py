"""GNSS monitoring: the autopilot's GPS_RAW_INT compared with the visual fixes. Positions 200 m off the flight's
truth are reported (STATUSTEXT, the bridge's log, the session's `gnss` field) within 10 frames; positions
that agree raise no report."""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import httpx
import pytest
from support import ServerThread, free_port

from app.bridge.gnss import GnssMonitor, GnssSample
from app.sim.recording import Flight, to_lonlat

from .autopilot import Autopilot
from .conftest import sessions_in, url
from .feed import FeedRecorder
from .recorded import ALTITUDE_M, FPS, HEADING_DEG, SPEED_MPS, START, Straight, bridge, write_flight

RATE = 4.0  # frames a second the bridge sends
FLIGHT = Straight(28)


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Flight:
    return write_flight(tmp_path_factory.mktemp("gnss"), FLIGHT, telemetry=True)


def truth_now(feed: FeedRecorder, north_offset_m: float) -> Any:
    """Where the flight is at each moment (its frames are replayed at RATE): the GNSS the autopilot reports.

    The replay's clock comes from the service's fixes (their seq and capture time); before the first fix
    the GNSS says nothing."""
    step = SPEED_MPS / FPS

    def position(_: float) -> tuple[float, float] | None:
        fixes = feed.fixes()
        if not fixes:
            return None
        first = fixes[0]
        frame = (time.time() - first["time_usec"] / 1e6) * RATE + first["seq"]
        h = math.radians(HEADING_DEG)
        x, y = START[0] + frame * step * math.sin(h), START[1] + frame * step * math.cos(h) + north_offset_m
        lon, lat = to_lonlat("EPSG:26914", [x], [y])
        return lat[0], lon[0]

    return position


def fly(server: ServerThread, region_id: str, flight: Flight, north_offset_m: float) -> tuple[Any, Autopilot, Any]:
    port = free_port()
    with FeedRecorder(server.ws_url) as feed:
        autopilot = Autopilot(f"udpin:127.0.0.1:{port}", yaw_deg=HEADING_DEG, relative_alt_m=ALTITUDE_M,
                              gnss=truth_now(feed, north_offset_m), gnss_h_acc_mm=2000)
        with autopilot:
            # GPS_INPUT feeds GPS 2 (gps_id 1): GPS_RAW_INT is the autopilot's own receiver
            run = bridge("--server", url(server), "--region", region_id, "--source", str(flight.root),
                         "--mavlink", f"udpout:127.0.0.1:{port}", "--gps-id", "1", "--rate", str(RATE))
        fixes = feed.fixes()
    assert run.returncode == 0, run.stderr
    assert autopilot.messages("GPS_RAW_INT") == []  # (the endpoint sends them; it receives none)
    (session_id,) = sessions_in(run.stderr)
    session = httpx.get(f"{url(server)}/v1/sessions/{session_id}").raise_for_status().json()
    return run, autopilot, (session, [f for f in fixes if f["session_id"] == session_id])


def test_gnss_200_m_off_is_reported_within_10_frames(server: ServerThread, naip_region: Any, flight: Flight) -> None:
    run, autopilot, (session, fixes) = fly(server, naip_region[1].id, flight, 200.0)
    texts = [m.fields["text"] for m in autopilot.messages("STATUSTEXT")]
    warnings = [m for m in autopilot.messages("STATUSTEXT") if "off visual fix" in m.fields["text"]]
    assert warnings and warnings[0].fields["severity"] == 4, texts  # MAV_SEVERITY_WARNING
    assert "GNSS disagrees with the visual fix: gnss=disagree" in run.stderr
    gnss = session["gnss"]
    assert gnss["state"] == "disagree" and gnss["disagreements"] == 1
    last = gnss["last"]
    assert last["source"] == "GPS_RAW_INT" and last["distance_m"] == pytest.approx(200.0, abs=25.0)
    assert last["gnss_uncertainty_m"] == pytest.approx(2.0 * 2.4477, abs=0.01)
    reported_at = next(f["seq"] for f in fixes if f["time_usec"] == gnss["since_usec"])
    assert reported_at < 10  # within 10 frames of the start
    distance = int(warnings[0].fields["text"].split("GNSS ")[1].split("m")[0])
    assert distance == pytest.approx(200, abs=25)


def test_gnss_that_agrees_raises_no_report(server: ServerThread, naip_region: Any, flight: Flight) -> None:
    run, autopilot, (session, fixes) = fly(server, naip_region[1].id, flight, 0.0)
    assert not [m for m in autopilot.messages("STATUSTEXT") if "off visual fix" in m.fields["text"]]
    assert "gnss=disagree" not in run.stderr
    assert session["gnss"]["state"] == "agree" and session["gnss"]["disagreements"] == 0
    assert sum(f["status"] == "tracking" for f in fixes) >= 10


def test_the_monitor_counts_consecutive_frames() -> None:
    monitor = GnssMonitor(report_after=3, clear_after=2, default_radius_m=10.0)
    fix = {"lat": 47.0, "lon": -99.0, "uncertainty_m": 8.0}
    far = GnssSample(0, 47.0 + 100 / 111_195, -99.0, 5.0, "GPS_RAW_INT")  # 100 m north
    near = GnssSample(0, 47.0 + 10 / 111_195, -99.0, 5.0, "GPS_RAW_INT")  # 10 m: within 8 + 5
    unsure = GnssSample(0, 47.0 + 15 / 111_195, -99.0, None, "GLOBAL_POSITION_INT")  # within 8 + 10
    steps = [(far, None), (far, None), (near, None), (far, None), (far, None), (far, "disagree"), (far, None),
             (near, None), (unsure, "agree"), (far, None)]
    for i, (sample, change) in enumerate(steps):
        got = monitor.update({**fix, "time_usec": i * 250_000}, replace(sample, time_usec=i * 250_000))
        assert (got.state if got else None) == change, i
    assert monitor.update({**fix, "time_usec": 0}, GnssSample(5_000_000, 47.0, -99.0, 1.0, "x")) is None  # too old
