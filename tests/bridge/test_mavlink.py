"""`vnps bridge` end to end with MAVLink: a real pymavlink endpoint on loopback plays the autopilot (ATTITUDE,
GLOBAL_POSITION_INT, SYSTEM_TIME), the bridge streams a recorded flight to a real server, and the endpoint's
GPS_INPUT messages are checked against the fixes the service sent (read from its live feed)."""

from __future__ import annotations

import math
from typing import Any

import pytest
from support import ServerThread, free_port

from app.sim.recording import Flight

from .autopilot import Autopilot, Received
from .conftest import sessions_in, url
from .feed import FeedRecorder
from .recorded import ALTITUDE_M, HEADING_DEG, bridge

SIGMA_95 = 2.4477
GPS_EPOCH = 315_964_800
VDOP, VEL_VERT, VERT_ACC, ALT, VEL_HORIZ, SPEED_ACC, HDOP, HORIZ_ACC = 4, 16, 128, 1, 8, 32, 2, 64


def gps_time(time_usec: int) -> tuple[int, int]:
    """GPS week and milliseconds into it (18 leap seconds since 2017)."""
    ms = (time_usec - GPS_EPOCH * 1_000_000) // 1000 + 18_000
    return ms // 604_800_000, ms % 604_800_000


def by_time(messages: list[Received]) -> dict[int, dict[str, Any]]:
    return {m.fields["time_usec"]: m.fields for m in messages}


def test_gps_input_carries_the_service_fixes(server: ServerThread, naip_region: Any, untold_flight: Flight) -> None:
    port = free_port()
    with FeedRecorder(server.ws_url) as feed, \
            Autopilot(f"udpin:127.0.0.1:{port}", yaw_deg=HEADING_DEG, relative_alt_m=ALTITUDE_M) as autopilot:
        run = bridge("--server", url(server), "--region", naip_region[1].id, "--source", str(untold_flight.root),
                     "--mavlink", f"udpout:127.0.0.1:{port}", "--rate", "4", "--max-uncertainty-m", "50")
        assert run.returncode == 0, run.stderr
        (session_id,) = sessions_in(run.stderr)
        fixes = feed.wait_fixes(1)
    fixes = [f for f in fixes if f["session_id"] == session_id]
    gps = by_time(autopilot.messages("GPS_INPUT"))
    assert len(fixes) >= 52  # a frame may be dropped while a slow one is matched; none is queued
    states = {"initializing": 0, "tracking": 0, "lost": 0, "coasting": 0}
    for fix in fixes:
        g = gps.pop(fix["time_usec"])  # one GPS_INPUT per fix, at the frame's capture time
        if fix["lat"] is not None:  # the height came from GLOBAL_POSITION_INT (the flight file has none)
            assert fix["altitude_m"] == ALTITUDE_M
        assert (g["time_week"], g["time_week_ms"]) == gps_time(fix["time_usec"])
        assert g["gps_id"] == 0 and g["yaw"] == 0  # the heading came from the autopilot: not sent back
        tracking = fix["status"] == "tracking" and fix["match"] != "ambiguous" and fix["uncertainty_m"] <= 50
        if not tracking:
            states[fix["status"]] += 1
            assert (g["fix_type"], g["lat"], g["lon"], g["satellites_visible"]) == (0, 0, 0, 0), fix
            continue
        states["tracking"] += 1
        states["coasting"] += fix["match"] == "no_match"
        assert g["fix_type"] == 3 and g["satellites_visible"] == 255
        for field in ("lat", "lon"):
            assert abs(g[field] - fix[field] * 1e7) <= 0.5  # round to nearest: within one degE7 unit
            assert g[field] == math.floor(fix[field] * 1e7 + 0.5)
        sigma = fix["uncertainty_m"] / SIGMA_95
        assert g["horiz_accuracy"] == pytest.approx(sigma, rel=1e-6) and g["hdop"] == pytest.approx(sigma, rel=1e-6)
        flags = g["ignore_flags"]
        assert flags & (VDOP | VEL_VERT | VERT_ACC | ALT) == VDOP | VEL_VERT | VERT_ACC | ALT  # unknown here
        assert flags & (HDOP | HORIZ_ACC) == 0
        velocity = fix["velocity_mps"]
        if velocity is None:
            assert flags & (VEL_HORIZ | SPEED_ACC) == VEL_HORIZ | SPEED_ACC
        else:
            assert flags & (VEL_HORIZ | SPEED_ACC) == 0
            assert (g["vn"], g["ve"]) == pytest.approx((velocity["north"], velocity["east"]), abs=1e-4)
            assert g["speed_accuracy"] == pytest.approx(fix["speed_accuracy_mps"], rel=1e-6)
    assert states["initializing"] >= 1 and states["lost"] >= 3 and states["tracking"] >= 12 and states["coasting"] >= 2
    assert all(g["fix_type"] == 0 for g in gps.values())  # the rest: keepalives saying "no position"
    # coasting frames keep fix_type 3 while their uncertainty grows, frame after frame
    runs: list[list[float]] = [[]]
    for f in fixes:
        if f["status"] == "tracking" and f["match"] == "no_match":
            runs[-1].append(f["uncertainty_m"])
        elif runs[-1]:
            runs.append([])
    assert any(len(run) >= 2 for run in runs) and all(run == sorted(run) for run in runs)
    beats = autopilot.messages("HEARTBEAT")
    assert beats and all(b.fields["type"] == 18 for b in beats)  # an onboard controller
    asked = {int(m.fields["param1"]) for m in autopilot.messages("COMMAND_LONG") if m.fields["command"] == 511}
    assert {30, 33, 2} <= asked  # ATTITUDE, GLOBAL_POSITION_INT, SYSTEM_TIME rates requested


def test_separate_telemetry_and_output_links(server: ServerThread, naip_region: Any, told_flight: Flight) -> None:
    telemetry_port, out_port = free_port(), free_port()
    with FeedRecorder(server.ws_url) as feed, \
            Autopilot(f"udpin:127.0.0.1:{telemetry_port}", yaw_deg=(HEADING_DEG + 90.0) % 360, relative_alt_m=300.0) \
            as telemetry, Autopilot(f"udpin:127.0.0.1:{out_port}") as receiver:
        run = bridge("--server", url(server), "--region", naip_region[1].id, "--source", str(told_flight.root),
                     "--mavlink-in", f"udpout:127.0.0.1:{telemetry_port}", "--mavlink-out",
                     f"udpout:127.0.0.1:{out_port}", "--rate", "8", "--camera-yaw-offset-deg", "-90", "--gps-id", "2")
        assert run.returncode == 0, run.stderr
        (session_id,) = sessions_in(run.stderr)
        fixes = [f for f in feed.wait_fixes(1) if f["session_id"] == session_id]
    # --mavlink-in replaces the flight's telemetry: the autopilot's height, its yaw plus the camera offset
    assert fixes and all(f["altitude_m"] == 300.0 for f in fixes if f["lat"] is not None)
    headings = [f["heading_deg"] for f in fixes if f["heading_deg"] is not None]
    assert headings and all(abs((h - HEADING_DEG + 180) % 360 - 180) < 6.0 for h in headings)  # refined +-3
    assert all(f["yaw_deg"] == pytest.approx((f["heading_deg"] + 90.0) % 360.0, abs=1e-3)
               for f in fixes if f["heading_deg"] is not None)
    gps = receiver.messages("GPS_INPUT")
    assert len(gps) >= len(fixes) and all(g.fields["gps_id"] == 2 for g in gps)
    assert not telemetry.messages("GPS_INPUT")  # GPS_INPUT goes out on --mavlink-out only
