"""A fix as the fields of MAVLink GPS_INPUT, and GPS time from a UTC timestamp.

The mapping (the README's "Connecting an autopilot" has it as a table):
- fix_type 3 while the stream is `tracking` (coasting frames included: their growing uncertainty shows in
  horiz_accuracy), 0 otherwise: initializing, lost, an ambiguous match, no position, or a 95 % radius
  (`uncertainty_m`) beyond the gate;
- horiz_accuracy = uncertainty_m / 2.45 (the 95 % radius of a 2-D Gaussian is 2.45 sigma): a 1-sigma;
- hdop = horiz_accuracy / UERE_M with a user-equivalent range error of 1 m, so hdop reads as the 1-sigma in
  metres (ArduPilot's GPS_HDOP_GOOD of 1.4 then asks for 1.4 m); vdop is unknown (UINT16_MAX, ignored);
- vn, ve from the fix's velocity (true north), vd unknown (0, ignored); speed_accuracy its 1-sigma;
- alt from altitude_msl_m, ignored when unknown; vert_accuracy unknown (ignored);
- yaw in centidegrees (36000 = north, 0 = unknown) only when the engine measured the heading (a heading the
  bridge took from the autopilot is not sent back to it);
- time_usec is the frame's capture time; time_week and time_week_ms the same instant in GPS time;
- satellites_visible = SATELLITES_SENTINEL (255, MAVLink's "unknown" count) with a fix, 0 without.
Fields marked ignored also carry values a receiver that disregards the flags would not trust
(UNTRUSTED_ACCURACY for an accuracy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

IGNORE_ALT = 1
IGNORE_HDOP = 2
IGNORE_VDOP = 4
IGNORE_VEL_HORIZ = 8
IGNORE_VEL_VERT = 16
IGNORE_SPEED_ACCURACY = 32
IGNORE_HORIZONTAL_ACCURACY = 64
IGNORE_VERTICAL_ACCURACY = 128
IGNORE_ALL = 255

SIGMA_95 = 2.4477  # a 2-D Gaussian's 95 % radius in sigmas: uncertainty_m / SIGMA_95 is the 1-sigma
UERE_M = 1.0  # user-equivalent range error behind hdop: hdop = 1-sigma / UERE_M
MAX_DOP = 99.99
UNKNOWN_DOP = 65535.0  # MAVLink: "If unknown, set to: UINT16_MAX"
UNTRUSTED_ACCURACY = 9999.0  # metres or m/s, in fields flagged as ignored
SATELLITES_SENTINEL = 255  # not a satellite count; >= every autopilot's minimum
FIX_3D, NO_FIX = 3, 0

GPS_EPOCH_UNIX_S = 315_964_800  # 1980-01-06 00:00:00 UTC
WEEK_US = 604_800 * 1_000_000
# (first Unix second it applies from, GPS - UTC seconds): every leap second since the GPS epoch
LEAP_SECONDS: tuple[tuple[int, int], ...] = (
    (362_793_600, 1), (394_329_600, 2), (425_865_600, 3), (489_024_000, 4), (567_993_600, 5), (631_152_000, 6),
    (662_688_000, 7), (709_948_800, 8), (741_484_800, 9), (773_020_800, 10), (820_454_400, 11),
    (867_715_200, 12), (915_148_800, 13), (1_136_073_600, 14), (1_230_768_000, 15), (1_341_100_800, 16),
    (1_435_708_800, 17), (1_483_228_800, 18),
)


def gps_utc_offset_s(time_usec: int) -> int:
    """GPS - UTC in whole seconds at a UTC instant (leap seconds since 1980)."""
    seconds = time_usec // 1_000_000
    return next((offset for start, offset in reversed(LEAP_SECONDS) if seconds >= start), 0)


def gps_week(time_usec: int) -> tuple[int, int]:
    """(GPS week, milliseconds into the week) of a UTC instant in microseconds since the Unix epoch."""
    gps_us = time_usec - GPS_EPOCH_UNIX_S * 1_000_000 + gps_utc_offset_s(time_usec) * 1_000_000
    if gps_us < 0:
        raise ValueError("before the GPS epoch (1980-01-06)")
    return gps_us // WEEK_US, (gps_us % WEEK_US) // 1000


@dataclass(frozen=True)
class GpsInput:
    """The fields of one GPS_INPUT message, in the order `mav.gps_input_send` takes them."""

    time_usec: int
    gps_id: int
    ignore_flags: int
    time_week_ms: int
    time_week: int
    fix_type: int
    lat: int
    lon: int
    alt: float
    hdop: float
    vdop: float
    vn: float
    ve: float
    vd: float
    speed_accuracy: float
    horiz_accuracy: float
    vert_accuracy: float
    satellites_visible: int
    yaw: int

    def args(self) -> tuple[Any, ...]:
        """Positional arguments of `gps_input_send`."""
        return tuple(getattr(self, name) for name in self.__dataclass_fields__)


def degE7(degrees: float) -> int:
    """Degrees as MAVLink's int32 1e-7 degrees, rounded to the nearest unit."""
    return int(math.floor(degrees * 1e7 + 0.5))


def yaw_cdeg(yaw_deg: float | None) -> int:
    """Yaw as GPS_INPUT wants it: centidegrees 1..36000 (36000 = north), 0 = not available."""
    if yaw_deg is None or not math.isfinite(yaw_deg):
        return 0
    cdeg = round((yaw_deg % 360.0) * 100.0) % 36000
    return cdeg or 36000


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value) \
        else None


def fix_is_valid(fix: dict[str, Any], max_uncertainty_m: float) -> bool:
    """Whether a stream answer may be sent as a 3-D fix (see the module docstring)."""
    lat, lon, radius = _number(fix.get("lat")), _number(fix.get("lon")), _number(fix.get("uncertainty_m"))
    return (fix.get("type") == "fix" and fix.get("status") == "tracking" and fix.get("match") != "ambiguous"
            and lat is not None and lon is not None and -90 <= lat <= 90 and -180 <= lon <= 180
            and radius is not None and 0 < radius <= max_uncertainty_m)


def no_fix(time_usec: int, gps_id: int) -> GpsInput:
    """A GPS_INPUT that says "no position" (fix_type 0; every field flagged ignored)."""
    week, week_ms = gps_week(time_usec)
    return GpsInput(time_usec, gps_id, IGNORE_ALL, week_ms, week, NO_FIX, 0, 0, 0.0, UNKNOWN_DOP, UNKNOWN_DOP,
                    0.0, 0.0, 0.0, UNTRUSTED_ACCURACY, UNTRUSTED_ACCURACY, UNTRUSTED_ACCURACY, 0, 0)


def gps_input_of(fix: dict[str, Any], gps_id: int, max_uncertainty_m: float, send_yaw: bool) -> GpsInput:
    """The GPS_INPUT of a stream answer (`fix_is_valid` false: a "no position" message at its capture time)."""
    time_usec = int(fix["time_usec"])
    if not fix_is_valid(fix, max_uncertainty_m):
        return no_fix(time_usec, gps_id)
    flags = IGNORE_VDOP | IGNORE_VEL_VERT | IGNORE_VERTICAL_ACCURACY
    sigma = float(fix["uncertainty_m"]) / SIGMA_95
    alt = _number(fix.get("altitude_msl_m"))
    if alt is None:
        flags |= IGNORE_ALT
    velocity = fix.get("velocity_mps") if isinstance(fix.get("velocity_mps"), dict) else None
    vn = _number(velocity.get("north")) if velocity else None
    ve = _number(velocity.get("east")) if velocity else None
    if vn is None or ve is None:
        flags |= IGNORE_VEL_HORIZ
    speed_sigma = _number(fix.get("speed_accuracy_mps"))
    if speed_sigma is None or vn is None or ve is None:
        flags |= IGNORE_SPEED_ACCURACY
    week, week_ms = gps_week(time_usec)
    yaw = yaw_cdeg(_number(fix.get("yaw_deg"))) if send_yaw else 0
    return GpsInput(
        time_usec, gps_id, flags, week_ms, week, FIX_3D, degE7(float(fix["lat"])), degE7(float(fix["lon"])),
        alt if alt is not None else 0.0, min(sigma / UERE_M, MAX_DOP), UNKNOWN_DOP,
        vn if vn is not None and ve is not None else 0.0, ve if vn is not None and ve is not None else 0.0, 0.0,
        speed_sigma if not flags & IGNORE_SPEED_ACCURACY else UNTRUSTED_ACCURACY,  # type: ignore[arg-type]
        sigma, UNTRUSTED_ACCURACY, SATELLITES_SENTINEL, yaw,
    )
