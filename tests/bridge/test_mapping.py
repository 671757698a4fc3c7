"""The pieces of the bridge on their own: GPS time, GPS_INPUT's fields, the stale-fix rules, backoff,
image metadata."""

from __future__ import annotations

import datetime as dt
import math
import random
from typing import Any

import pytest

from app.bridge.gps_input import (
    IGNORE_ALT,
    IGNORE_SPEED_ACCURACY,
    IGNORE_VEL_HORIZ,
    degE7,
    fix_is_valid,
    gps_input_of,
    gps_utc_offset_s,
    gps_week,
    yaw_cdeg,
)
from app.bridge.metadata import image_telemetry
from app.bridge.outputs import Outputs
from app.client import Backoff


def usec(*when: int) -> int:
    return int(dt.datetime(*when, tzinfo=dt.UTC).timestamp()) * 1_000_000


def fix(**fields: Any) -> dict[str, Any]:
    base = {"type": "fix", "seq": 3, "status": "tracking", "match": "ok", "lat": 47.0123456789, "lon": -99.16429115,
            "uncertainty_m": 12.2385, "time_usec": usec(2026, 6, 1, 12), "velocity_mps": {"east": -20.0, "north": 10.5},
            "speed_accuracy_mps": 3.5, "altitude_msl_m": None, "yaw_deg": 90.0}
    return base | fields


def test_gps_time_counts_leap_seconds() -> None:
    assert gps_week(usec(1980, 1, 6)) == (0, 0)
    assert gps_week(usec(2017, 1, 1)) == (1930, 18_000)  # a Sunday: the week began; 18 leap seconds
    assert gps_week(usec(2016, 12, 31, 23, 59, 59)) == (1930, 16_000)  # GPS runs 17 s ahead: 16 s into week 1930
    assert gps_utc_offset_s(usec(2016, 12, 31, 23, 59, 59)) == 17 and gps_utc_offset_s(usec(2017, 1, 1)) == 18
    assert gps_utc_offset_s(usec(1985, 1, 1)) == 3
    assert gps_week(usec(2026, 12, 16, 12) + 250_000)[1] % 1000 == 250
    with pytest.raises(ValueError):
        gps_week(usec(1979, 1, 1))


def test_yaw_and_degrees_as_mavlink_wants_them() -> None:
    assert yaw_cdeg(None) == 0 and yaw_cdeg(math.nan) == 0  # 0: not available
    assert yaw_cdeg(0.0) == 36000 and yaw_cdeg(360.0) == 36000 and yaw_cdeg(359.999) == 36000  # north
    assert yaw_cdeg(90.0) == 9000 and yaw_cdeg(-90.0) == 27000 and yaw_cdeg(0.004) == 36000 and yaw_cdeg(0.006) == 1
    assert degE7(47.01234565) == 470123457 and degE7(-99.16429115) == -991642911 and degE7(-99.16429116) == -991642912


def test_which_answers_are_3d_fixes() -> None:
    assert fix_is_valid(fix(), 50.0)
    for bad in (fix(status="initializing"), fix(status="lost"), fix(match="ambiguous"), fix(lat=None),
                fix(uncertainty_m=50.01), fix(uncertainty_m=math.nan), fix(uncertainty_m=None), fix(lat=91.0),
                fix(lat=math.inf), fix(type="error"), fix(lat=True)):
        assert not fix_is_valid(bad, 50.0), bad
    assert fix_is_valid(fix(match="no_match"), 50.0)  # a coasting frame of the track


def test_gps_input_fields() -> None:
    g = gps_input_of(fix(), gps_id=1, max_uncertainty_m=50.0, send_yaw=True)
    assert (g.fix_type, g.gps_id, g.lat, g.lon, g.satellites_visible, g.yaw) == (3, 1, 470123457, -991642911, 255, 9000)
    assert g.horiz_accuracy == pytest.approx(5.0, rel=1e-4) and g.hdop == pytest.approx(5.0, rel=1e-4)
    assert (g.vn, g.ve, g.speed_accuracy) == (10.5, -20.0, 3.5)
    assert g.ignore_flags & IGNORE_ALT and not g.ignore_flags & (IGNORE_VEL_HORIZ | IGNORE_SPEED_ACCURACY)
    assert (g.time_week, g.time_week_ms) == gps_week(fix()["time_usec"])
    high = gps_input_of(fix(altitude_msl_m=812.5, velocity_mps=None), 0, 50.0, send_yaw=False)
    assert high.alt == 812.5 and not high.ignore_flags & IGNORE_ALT and high.yaw == 0
    assert high.ignore_flags & IGNORE_VEL_HORIZ and high.ignore_flags & IGNORE_SPEED_ACCURACY and high.vn == 0.0
    assert high.speed_accuracy >= 9999  # ignored, and untrustworthy to a receiver that disregards the flag
    hostile = gps_input_of(fix(velocity_mps={"east": math.nan, "north": "fast"}, speed_accuracy_mps=-1.0), 0, 50, True)
    assert hostile.ignore_flags & IGNORE_VEL_HORIZ and (hostile.vn, hostile.ve) == (0.0, 0.0)
    none = gps_input_of(fix(status="lost"), 0, 50.0, True)
    assert (none.fix_type, none.lat, none.lon, none.satellites_visible, none.ignore_flags) == (0, 0, 0, 0, 255)
    assert len(g.args()) == 19


class Recorder:
    """An NMEA destination that keeps what it is sent."""

    def __init__(self) -> None:
        self.batches: list[list[str]] = []

    def send(self, lines: list[str]) -> None:
        self.batches.append(lines)

    def close(self) -> None:
        pass


def test_no_old_fix_goes_out_as_new() -> None:
    nmea = Recorder()
    out = Outputs(None, nmea, 0, 50.0, stale_timeout_s=2.0)
    t = fix()["time_usec"]
    assert out.send_answer(fix(time_usec=t), True, now_usec=t + 100_000)
    assert not out.send_answer(fix(time_usec=t), True, now_usec=t + 200_000)  # the same fix again
    assert not out.send_answer(fix(time_usec=t - 1), True, now_usec=t + 300_000)  # an older one, late
    assert not out.send_answer(fix(time_usec=t + 1_000_000), True, now_usec=t + 3_100_000)  # 2.1 s old
    assert out.send_answer(fix(time_usec=t + 2_000_000), True, now_usec=t + 2_500_000)
    assert (out.counts.fixes, out.counts.stale) == (2, 3)
    quality = [b[0].split(",")[6] for b in nmea.batches]  # GGA fix quality
    assert quality == ["1", "0", "0", "0", "1"]
    assert not out.keepalive(t + 3_000_000)  # something fresh went out 0.5 s ago
    assert out.keepalive(t + 5_000_000) and not out.keepalive(t + 5_500_000) and out.keepalive(t + 6_000_001)
    assert nmea.batches[-1][0].split(",")[6] == "0"  # the keepalive says "no position"


def test_backoff_doubles_to_a_ceiling_and_resets() -> None:
    b = Backoff(0.5, 4.0, jitter=0.0)
    assert [b.next() for _ in range(6)] == [0.5, 1.0, 2.0, 4.0, 4.0, 4.0]
    b.reset()
    assert b.next() == 0.5
    jittered = Backoff(1.0, 10.0, jitter=0.2, rng=random.Random(1))
    assert all(0.8 <= jittered.next() / base <= 1.2 for base in (1.0, 2.0, 4.0, 8.0))
    with pytest.raises(ValueError):
        Backoff(0.0)


def test_xmp_metadata_gives_height_and_heading_but_no_position() -> None:
    xmp = (b'\xff\xd8<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:Description drone-dji:RelativeAltitude="+120.50" '
           b'drone-dji:GimbalYawDegree="-45.3" drone-dji:GpsLatitude="47.1"/></x:xmpmeta>')
    assert image_telemetry(xmp) == pytest.approx({"altitude_m": 120.5, "heading_deg": 314.7})
    element = b"<x:xmpmeta><drone-dji:FlightYawDegree>10</drone-dji:FlightYawDegree></x:xmpmeta>"
    assert image_telemetry(element) == {"heading_deg": 10.0}
    silly = b'<x:xmpmeta drone-dji:RelativeAltitude="nan" drone-dji:GimbalYawDegree="1e9"></x:xmpmeta>'
    assert image_telemetry(silly) == {} and image_telemetry(b"\xff\xd8 no xmp") == {}
