"""`vnps bridge --send-attitude`: the vehicle's roll and pitch from ATTITUDE, turned into the camera's by the
camera yaw offset, go into the frame header (over a real pymavlink endpoint and a real server); without the
flag they do not."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from support import ServerThread, free_port

from app.bridge.telemetry import AutopilotState, camera_attitude
from app.geo.attitude import camera_rotation
from app.localize.frame import Telemetry
from app.localize.session import StreamSession
from app.sim.recording import Flight

from .autopilot import Autopilot
from .conftest import url
from .recorded import HEADING_DEG, Straight, bridge, write_flight
from .test_telemetry import BOOT_MS, T0, state_with_clock

ROLL_DEG, PITCH_DEG = 4.0, -3.0


def image_top_and_axis(heading_deg: float, pitch_deg: float, roll_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """World directions of a camera's image top (-y) and optical axis (z)."""
    rot = camera_rotation(heading_deg, pitch_deg, roll_deg)
    return -rot[:, 1], rot[:, 2]


@pytest.mark.parametrize("offset", [0.0, 30.0, 90.0, -90.0, 180.0, 137.0])
@pytest.mark.parametrize(("roll", "pitch"), [(0.0, 0.0), (10.0, 0.0), (0.0, 10.0), (20.0, -15.0), (-30.0, 25.0)])
def test_the_camera_attitude_is_the_airframe_turned_by_the_offset(offset: float, roll: float, pitch: float) -> None:
    yaw = 250.0
    turn, cam_pitch, cam_roll = camera_attitude(roll, pitch, offset)
    top, axis = image_top_and_axis((yaw + turn) % 360.0, cam_pitch, cam_roll)
    nose, down = image_top_and_axis(yaw, pitch, roll)  # a camera looking down with its top at the nose
    right_wing = camera_rotation(yaw, pitch, roll)[:, 0]
    o = math.radians(offset)
    assert axis == pytest.approx(down, abs=1e-9)  # the camera still looks along the airframe's down axis
    assert top == pytest.approx(math.cos(o) * nose + math.sin(o) * right_wing, abs=1e-9)  # turned clockwise
    assert -180.0 <= turn < 180.0


def test_the_camera_attitude_in_plain_cases() -> None:
    assert camera_attitude(ROLL_DEG, PITCH_DEG, 0.0) == pytest.approx((0.0, PITCH_DEG, ROLL_DEG), abs=1e-9)
    # image top at the right wing: pitching up tilts the view to the image's left (roll), rolling right
    # tilts it to the image's bottom (negative pitch)
    assert camera_attitude(0.0, 10.0, 90.0) == pytest.approx((90.0, 0.0, 10.0), abs=1e-9)
    assert camera_attitude(10.0, 0.0, 90.0) == pytest.approx((90.0, -10.0, 0.0), abs=1e-9)
    assert camera_attitude(ROLL_DEG, PITCH_DEG, 180.0) == pytest.approx((-180.0, -PITCH_DEG, -ROLL_DEG), abs=1e-9)


def attitude(state: AutopilotState, boot_ms: int, roll: float | None, pitch: float | None, yaw: float = 0.0) -> None:
    fields: dict[str, Any] = {"time_boot_ms": boot_ms, "yaw": math.radians(yaw)}
    fields |= {"roll": math.radians(roll) if roll is not None else math.nan,
               "pitch": math.radians(pitch) if pitch is not None else math.nan}
    state.handle("ATTITUDE", fields, T0 + (boot_ms - BOOT_MS) * 1000 + 20_000)


def test_roll_and_pitch_are_matched_to_the_frame_time() -> None:
    state = state_with_clock()
    attitude(state, BOOT_MS, 179.0, -10.0)
    attitude(state, BOOT_MS + 200, -177.0, 10.0)  # across +-180: a 4 degree roll
    at = state.at(T0 + 100_000)
    assert at.roll_deg == pytest.approx(-179.0, abs=1e-6) and at.pitch_deg == pytest.approx(0.0, abs=1e-6)
    assert state.at(T0 + 50_000).pitch_deg == pytest.approx(-5.0, abs=1e-6)
    rejected = state.rejected
    attitude(state, BOOT_MS + 400, None, None, yaw=30.0)  # a NaN tilt: its yaw is used, the tilt is not
    assert state.rejected == rejected + 1
    at = state.at(T0 + 400_000)
    assert at.heading_deg == pytest.approx(30.0) and at.roll_deg == pytest.approx(-177.0)  # the last good one
    assert state.at(T0 + 1_500_000).roll_deg is None  # nothing recent


@pytest.fixture
def seen(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[Telemetry]]:
    """The Telemetry of each stream frame the (in-process) server's engine gets."""
    got: list[Telemetry] = []
    process = StreamSession.process

    def recorded(self: StreamSession, rgb: Any, telemetry: Telemetry, t: float) -> Any:
        got.append(telemetry)
        return process(self, rgb, telemetry, t)

    monkeypatch.setattr(StreamSession, "process", recorded)
    yield got


@pytest.fixture(scope="module")
def short_flight(tmp_path_factory: pytest.TempPathFactory) -> Flight:
    return write_flight(tmp_path_factory.mktemp("short"), Straight(6), telemetry=False)


@pytest.mark.parametrize("send", [True, False])
def test_send_attitude_puts_the_camera_roll_and_pitch_in_the_header(
        send: bool, server: ServerThread, naip_region: Any, short_flight: Flight, seen: list[Telemetry]) -> None:
    port = free_port()
    offset = 90.0
    with Autopilot(f"udpin:127.0.0.1:{port}", yaw_deg=HEADING_DEG, relative_alt_m=430.0, roll_deg=ROLL_DEG,
                   pitch_deg=PITCH_DEG):
        run = bridge("--server", url(server), "--region", naip_region[1].id, "--source", str(short_flight.root),
                     "--mavlink", f"udpout:127.0.0.1:{port}", "--rate", "4", "--camera-yaw-offset-deg", str(offset),
                     *(["--send-attitude"] if send else []))
    assert run.returncode == 0, run.stderr
    told = [t for t in seen if t.heading_deg is not None]
    assert len(told) >= 4, run.stderr  # the first frame may go before the autopilot has spoken
    turn, pitch, roll = camera_attitude(ROLL_DEG, PITCH_DEG, offset)
    for t in told:
        assert t.altitude_m == 430.0
        if send:
            assert (t.roll_deg, t.pitch_deg) == pytest.approx((roll, pitch), abs=1e-3)
            assert (t.roll_deg, t.pitch_deg) == pytest.approx((PITCH_DEG, -ROLL_DEG), abs=0.5)  # about a quarter turn
            assert t.heading_deg == pytest.approx((HEADING_DEG + turn) % 360.0, abs=1e-3)
        else:
            assert (t.roll_deg, t.pitch_deg) == (None, None)
            assert t.heading_deg == pytest.approx((HEADING_DEG + offset) % 360.0, abs=1e-3)
