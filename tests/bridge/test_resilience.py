"""The bridge survives the service restarting mid-flight (it reconnects and resumes, and sends no stale fix
while the service is down) and an autopilot link that goes silent."""

from __future__ import annotations

import time
from typing import Any

from support import ServerThread, free_port

from app.config import Settings
from app.store.models import Region

from .autopilot import Autopilot
from .conftest import sessions_in, url
from .feed import FeedRecorder
from .recorded import ALTITUDE_M, HEADING_DEG, Straight, start_bridge, write_flight

STALE_S = 1.0


def wait_for(condition: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def fixes_3d(autopilot: Autopilot) -> list[Any]:
    return [m for m in autopilot.messages("GPS_INPUT") if m.fields["fix_type"] == 3]


def test_the_service_restarting_mid_flight(naip_region: tuple[Settings, Region], tmp_path: Any) -> None:
    settings, region = naip_region
    flight = write_flight(tmp_path / "flight", Straight(44), telemetry=True)
    port, mav_port = free_port(), free_port()
    with Autopilot(f"udpin:127.0.0.1:{mav_port}", yaw_deg=HEADING_DEG, relative_alt_m=ALTITUDE_M) as autopilot:
        first = ServerThread(settings, port=port).__enter__()
        process = start_bridge("--server", f"http://127.0.0.1:{port}", "--region", region.id, "--source",
                               str(flight.root), "--mavlink", f"udpout:127.0.0.1:{mav_port}", "--rate", "4",
                               "--stale-timeout-s", str(STALE_S))
        try:
            wait_for(lambda: len(fixes_3d(autopilot)) >= 6, 60, "six fixes before the restart")
            down = time.time()
            first.__exit__(None, None, None)  # the service goes away mid-flight
            time.sleep(2.5)
            up = time.time()
            with ServerThread(settings, port=port) as second, FeedRecorder(second.ws_url) as feed:
                _, log = process.communicate(timeout=120)
                resumed = feed.fixes()
        finally:
            if process.poll() is None:
                process.kill()
    assert process.returncode == 0, log
    assert "service unreachable" in log
    sessions = sessions_in(log)
    assert len(sessions) == 2 and {f["session_id"] for f in resumed} == {sessions[1]}  # a new session resumed it
    assert len(resumed) >= 8 and any(f["status"] == "tracking" for f in resumed)
    gps = autopilot.messages("GPS_INPUT")
    valid = [m for m in gps if m.fields["fix_type"] == 3]
    times = [m.fields["time_usec"] for m in valid]
    assert times == sorted(set(times))  # never the same fix twice, never an older one after a newer
    for m in valid:
        captured = m.fields["time_usec"] / 1e6
        assert m.at - captured < STALE_S  # every fix was fresh when it arrived
        assert captured < down + 0.1 or captured > up  # taken while the service was up
    after = [m for m in valid if m.fields["time_usec"] / 1e6 > up]
    assert len(after) >= 5  # resumed
    outage = [m for m in gps if down + STALE_S + 0.5 < m.at < up]
    assert outage and all(m.fields["fix_type"] == 0 for m in outage)  # told "no position" meanwhile, once a second
    assert len(outage) <= 2 * (up - down)


def test_an_autopilot_link_that_goes_silent(naip_region: tuple[Settings, Region], tmp_path: Any) -> None:
    settings, region = naip_region
    flight = write_flight(tmp_path / "flight", Straight(40), telemetry=False)
    mav_port = free_port()
    with ServerThread(settings) as server, FeedRecorder(server.ws_url) as feed, \
            Autopilot(f"udpin:127.0.0.1:{mav_port}", yaw_deg=HEADING_DEG, relative_alt_m=ALTITUDE_M) as autopilot:
        process = start_bridge("--server", url(server), "--region", region.id, "--source", str(flight.root),
                               "--mavlink", f"udpout:127.0.0.1:{mav_port}", "--rate", "4")
        try:
            feed.wait_fixes(12)
            autopilot.silence()  # not a message more from the autopilot
            quiet = time.time()
            _, log = process.communicate(timeout=120)
        finally:
            if process.poll() is None:
                process.kill()
        fixes = feed.fixes()
    assert process.returncode == 0, log
    assert "autopilot telemetry silent" in log
    told = [f for f in fixes if f["time_usec"] / 1e6 < quiet - 0.5 and f["lat"] is not None]
    untold = [f for f in fixes if f["time_usec"] / 1e6 > quiet + 1.5 and f["lat"] is not None]
    assert told and all(f["altitude_m"] == ALTITUDE_M for f in told)
    # once the telemetry is older than --telemetry-age-s, frames go without it (no stale height is sent)...
    assert untold and all(f["altitude_m"] != ALTITUDE_M for f in untold)
    # ...and the bridge kept streaming and feeding the (silent) autopilot to the end of the flight
    assert max(f["seq"] for f in fixes) == 39
    late = [m for m in autopilot.messages("GPS_INPUT") if m.at > quiet + 1.5]
    assert len(late) >= 10 and any(m.fields["fix_type"] == 3 for m in late)
    # at 4 frames/s some frames are superseded while an initializing one is searched (the whole region, and the
    # place hypotheses): none is queued, most are answered
    assert 30 <= len(fixes) <= 40
