"""A fix as NMEA 0183 sentences: GGA (position), RMC (position, speed, course) and GST (error ellipse).

Talker `GP`. GGA: quality 1 with a fix, 0 without; satellites NMEA_SATELLITES (a sentinel: NMEA's classic
two-digit maximum, not a count); HDOP as in GPS_INPUT (the 1-sigma in metres); altitude above mean sea level
when known (else empty). RMC: status A / V and mode A / N; speed over ground in knots and course from true
north from the fix's velocity (empty when unknown). GST: the error ellipse from the fix's covariance
(1-sigma semi-major and semi-minor axes, the major axis' bearing from true north) and the latitude and
longitude 1-sigmas; the range-residual RMS and the altitude sigma are unknown (empty).
"""

from __future__ import annotations

import datetime as dt
import math
from typing import Any

from app.bridge.gps_input import SIGMA_95, UERE_M, fix_is_valid

TALKER = "GP"
NMEA_SATELLITES = 12
KNOTS_PER_MPS = 3600.0 / 1852.0


def checksum(body: str) -> str:
    """The two hex digits of a sentence body (between `$` and `*`): XOR of its bytes."""
    value = 0
    for byte in body.encode("ascii"):
        value ^= byte
    return f"{value:02X}"


def sentence(body: str) -> str:
    """`$body*CS` with its line ending."""
    return f"${body}*{checksum(body)}\r\n"


def _utc(time_usec: int) -> dt.datetime:
    return dt.datetime.fromtimestamp(time_usec / 1e6, tz=dt.UTC)


def _hms(stamp: dt.datetime) -> str:
    return stamp.strftime("%H%M%S.") + f"{stamp.microsecond // 10000:02d}"


def _lat(lat: float) -> tuple[str, str]:
    value = abs(lat)
    degrees = int(value)
    return f"{degrees:02d}{(value - degrees) * 60.0:010.7f}", "N" if lat >= 0 else "S"


def _lon(lon: float) -> tuple[str, str]:
    value = abs(lon)
    degrees = int(value)
    return f"{degrees:03d}{(value - degrees) * 60.0:010.7f}", "E" if lon >= 0 else "W"


def _velocity(fix: dict[str, Any]) -> tuple[float, float] | None:
    v = fix.get("velocity_mps")
    if not isinstance(v, dict):
        return None
    east, north = v.get("east"), v.get("north")
    if not isinstance(east, int | float) or not isinstance(north, int | float):
        return None
    if not math.isfinite(east) or not math.isfinite(north):
        return None
    return float(east), float(north)


def gga(fix: dict[str, Any], valid: bool) -> str:
    """The GGA sentence of a stream answer (quality 0 and no position when not `valid`)."""
    time = _hms(_utc(int(fix["time_usec"])))
    if not valid:
        return sentence(f"{TALKER}GGA,{time},,,,,0,00,,,M,,M,,")
    lat, ns = _lat(float(fix["lat"]))
    lon, ew = _lon(float(fix["lon"]))
    hdop = min(float(fix["uncertainty_m"]) / SIGMA_95 / UERE_M, 99.9)
    alt = fix.get("altitude_msl_m")
    alt_text = f"{float(alt):.2f}" if isinstance(alt, int | float) and math.isfinite(alt) else ""
    return sentence(f"{TALKER}GGA,{time},{lat},{ns},{lon},{ew},1,{NMEA_SATELLITES:02d},{hdop:.2f},{alt_text},M,,M,,")


def rmc(fix: dict[str, Any], valid: bool) -> str:
    """The RMC sentence of a stream answer (status V, mode N when not `valid`)."""
    stamp = _utc(int(fix["time_usec"]))
    time, date = _hms(stamp), stamp.strftime("%d%m%y")
    if not valid:
        return sentence(f"{TALKER}RMC,{time},V,,,,,,,{date},,,N")
    lat, ns = _lat(float(fix["lat"]))
    lon, ew = _lon(float(fix["lon"]))
    speed = course = ""
    velocity = _velocity(fix)
    if velocity is not None:
        east, north = velocity
        speed = f"{math.hypot(east, north) * KNOTS_PER_MPS:.2f}"
        course = f"{math.degrees(math.atan2(east, north)) % 360.0:.2f}"
    return sentence(f"{TALKER}RMC,{time},A,{lat},{ns},{lon},{ew},{speed},{course},{date},,,A")


def ellipse(cov: dict[str, float]) -> tuple[float, float, float]:
    """(semi-major sigma, semi-minor sigma, major axis bearing from true north in [0, 180)) of an east/north
    covariance {"ee", "en", "nn"}."""
    ee, en, nn = float(cov["ee"]), float(cov["en"]), float(cov["nn"])
    mean, half = (ee + nn) / 2.0, math.hypot((ee - nn) / 2.0, en)
    major, minor = math.sqrt(max(mean + half, 0.0)), math.sqrt(max(mean - half, 0.0))
    # the major axis' angle from east is atan2(2 en, ee - nn) / 2; a bearing is measured from north
    angle_from_east = 0.5 * math.atan2(2.0 * en, ee - nn)
    return major, minor, (90.0 - math.degrees(angle_from_east)) % 180.0


def gst(fix: dict[str, Any], valid: bool) -> str | None:
    """The GST sentence of a stream answer (None without a valid fix)."""
    if not valid:
        return None
    cov = fix.get("covariance_m2")
    numbers = isinstance(cov, dict) and all(isinstance(cov.get(k), int | float) and math.isfinite(cov[k])
                                             for k in ("ee", "en", "nn"))
    if not numbers or not isinstance(cov, dict):  # missing or malformed: the circle of the 95 % radius
        sigma = float(fix["uncertainty_m"]) / SIGMA_95
        cov = {"ee": sigma**2, "en": 0.0, "nn": sigma**2}
    major, minor, bearing = ellipse(cov)
    time = _hms(_utc(int(fix["time_usec"])))
    lat_sigma, lon_sigma = math.sqrt(max(float(cov["nn"]), 0.0)), math.sqrt(max(float(cov["ee"]), 0.0))
    return sentence(f"{TALKER}GST,{time},,{major:.2f},{minor:.2f},{bearing:.1f},{lat_sigma:.2f},{lon_sigma:.2f},")


def sentences(fix: dict[str, Any], max_uncertainty_m: float) -> list[str]:
    """GGA, RMC and (with a fix) GST for one stream answer."""
    valid = fix_is_valid(fix, max_uncertainty_m)
    out = [gga(fix, valid), rmc(fix, valid)]
    error = gst(fix, valid)
    return out + ([error] if error else [])
