"""The autopilot's state as the bridge keeps it: boot clock to Unix time from SYSTEM_TIME, values matched to
frames by time, hostile values refused, over a real loopback link and from synthetic messages."""

from __future__ import annotations

import math
import time

import pytest
from support import free_port

from app.bridge.clock import now_usec
from app.bridge.mavlink import Link, valid_connection
from app.bridge.telemetry import AutopilotState

from .autopilot import Autopilot

T0 = 1_800_000_000_000_000  # Unix microseconds at boot + 10 s
BOOT_MS = 10_000


def state_with_clock(offset_us: int = 0) -> AutopilotState:
    """A state whose autopilot booted at T0 - 10 s, heard with a 20 ms link delay (+ offset_us clock error)."""
    state = AutopilotState(max_age_s=1.0)
    state.handle("SYSTEM_TIME", {"time_unix_usec": T0 + offset_us, "time_boot_ms": BOOT_MS}, T0 + 20_000)
    return state


def attitude(state: AutopilotState, boot_ms: int, yaw_deg: float) -> None:
    state.handle("ATTITUDE", {"time_boot_ms": boot_ms, "yaw": math.radians(yaw_deg)},
                 T0 + (boot_ms - BOOT_MS) * 1000 + 20_000)


def test_values_are_matched_to_the_frame_time_through_system_time() -> None:
    state = state_with_clock()
    attitude(state, BOOT_MS + 0, 350.0)
    attitude(state, BOOT_MS + 200, 10.0)  # across north: 350 -> 10 is a 20 degree turn
    state.handle("GLOBAL_POSITION_INT", {"time_boot_ms": BOOT_MS + 100, "lat": 470_000_000, "lon": -990_000_000,
                                         "relative_alt": 120_500}, T0 + 120_000)
    at = state.at(T0 + 100_000)  # halfway between the two attitudes
    assert at.heading_deg == pytest.approx(0.0, abs=1e-6) or at.heading_deg == pytest.approx(360.0, abs=1e-6)
    assert state.at(T0 + 50_000).heading_deg == pytest.approx(355.0, abs=1e-6)
    assert at.altitude_m == pytest.approx(120.5)
    assert state.at(T0 + 1_500_000).heading_deg is None  # nothing recent: the link went quiet
    assert state.at(T0 + 1_100_000).heading_deg == pytest.approx(10.0)  # the last value, still within max age
    # a downward rangefinder wins over the height above home
    state.handle("DISTANCE_SENSOR", {"time_boot_ms": BOOT_MS + 100, "current_distance": 9_870, "min_distance": 20,
                                     "max_distance": 20_000, "orientation": 25}, T0 + 120_000)
    assert state.at(T0 + 100_000).altitude_m == pytest.approx(98.7)


def test_a_wrong_autopilot_clock_falls_back_to_arrival_times() -> None:
    state = state_with_clock(offset_us=30_000_000)  # its UTC is 30 s off ours
    attitude(state, BOOT_MS + 100, 45.0)
    assert state.at(T0 + 100_000).heading_deg == pytest.approx(45.0)  # matched by arrival (20 ms late), not by UTC
    assert state.clock_note is not None and "+30.0 s" in state.clock_note


def test_hostile_values_are_refused() -> None:
    state = state_with_clock()
    before = state.rejected
    bad = [("ATTITUDE", {"time_boot_ms": BOOT_MS, "yaw": math.nan}),
           ("ATTITUDE", {"time_boot_ms": BOOT_MS, "yaw": 1e9}),
           ("ATTITUDE", {"time_boot_ms": -5, "yaw": 0.1}),
           ("ATTITUDE", {"time_boot_ms": "soon", "yaw": 0.1}),
           ("GLOBAL_POSITION_INT", {"time_boot_ms": BOOT_MS, "lat": 1, "lon": 1, "relative_alt": math.inf}),
           ("GLOBAL_POSITION_INT", {"time_boot_ms": BOOT_MS, "lat": 1, "lon": 1, "relative_alt": 10**12}),
           ("DISTANCE_SENSOR", {"time_boot_ms": BOOT_MS, "current_distance": 500, "min_distance": 20,
                                "max_distance": 400, "orientation": 25}),  # beyond its own range
           ("DISTANCE_SENSOR", {"time_boot_ms": BOOT_MS, "current_distance": 300, "min_distance": 20,
                                "max_distance": 400, "orientation": 0}),  # looking forward
           ("GPS_RAW_INT", {"time_usec": T0, "fix_type": 2, "lat": 470_000_000, "lon": -990_000_000, "h_acc": 900}),
           ("GPS_RAW_INT", {"time_usec": T0, "fix_type": 3, "lat": 0, "lon": 0, "h_acc": 900}),
           ("GPS_RAW_INT", {"time_usec": T0, "fix_type": 3, "lat": 1_000_000_000, "lon": 0, "h_acc": 900}),
           ("SYSTEM_TIME", {"time_unix_usec": 5, "time_boot_ms": BOOT_MS})]  # an unset clock
    for kind, fields in bad:
        state.handle(kind, fields, T0)
    assert state.rejected - before == len(bad)
    assert state.at(T0).heading_deg is None and state.at(T0).altitude_m is None
    assert state.gnss_at(T0, ("GPS_RAW_INT",)) is None
    state.handle("GPS_RAW_INT", {"time_usec": T0, "fix_type": 3, "lat": 470_000_000, "lon": -990_000_000,
                                 "h_acc": 1500}, T0)
    sample = state.gnss_at(T0 + 100_000, ("GPS2_RAW", "GPS_RAW_INT"))
    assert sample is not None and sample.source == "GPS_RAW_INT" and sample.radius_m == pytest.approx(1.5 * 2.4477)
    state.handle("GLOBAL_POSITION_INT", {"time_boot_ms": BOOT_MS, "lat": 470_000_000, "lon": -990_000_000,
                                         "relative_alt": 200}, T0)
    assert state.at(T0).altitude_m is None  # 0.2 m: on the ground, no height to send


def test_a_reboot_forgets_the_old_clock() -> None:
    state = state_with_clock()
    attitude(state, BOOT_MS + 100, 45.0)
    state.handle("ATTITUDE", {"time_boot_ms": 300, "yaw": 0.5}, T0 + 200_000)  # booted again
    assert state.at(T0 + 100_000).heading_deg != pytest.approx(45.0)


def test_a_real_loopback_link_feeds_the_state() -> None:
    port = free_port()
    with Autopilot(f"udpin:127.0.0.1:{port}", yaw_deg=123.0, relative_alt_m=250.0) as autopilot:
        link = Link(f"udpout:127.0.0.1:{port}", 1, 191, "test").open()
        state = AutopilotState(max_age_s=1.0)
        link.start(state.handle)
        try:
            deadline = time.monotonic() + 10
            while state.at(now_usec()).heading_deg is None:
                assert time.monotonic() < deadline, "no telemetry over the loopback link"
                link.send_heartbeat()  # how the listening autopilot learns where we are
                time.sleep(0.1)
            at = state.at(now_usec())
            assert at.heading_deg == pytest.approx(123.0, abs=1e-4) and at.altitude_m == pytest.approx(250.0)
            assert link.send_statustext("warning", "x" * 80)  # cut to 50 characters
            deadline = time.monotonic() + 5
            while not autopilot.messages("STATUSTEXT"):
                assert time.monotonic() < deadline
                time.sleep(0.05)
            assert autopilot.messages("STATUSTEXT")[0].fields["text"] == "x" * 50
        finally:
            link.close()


@pytest.mark.parametrize(("conn", "ok"), [
    ("udpin:0.0.0.0:14550", True), ("udpout:127.0.0.1:14551", True), ("tcp:10.0.0.2:5760", True),
    ("/dev/ttyACM0,57600", True), ("serial:/dev/ttyUSB0,921600", True), ("COM3", True),
    ("flight.tlog", False), ("udpin:0.0.0.0", False), ("csv:log.csv", False), ("/etc/passwd; rm", False), ("", False),
])
def test_connection_strings(conn: str, ok: bool) -> None:
    assert valid_connection(conn) is ok
