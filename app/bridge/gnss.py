"""GNSS monitoring: the autopilot's own GNSS position against the visual fixes.

A frame disagrees when the GNSS position and the visual fix are further apart than the sum of their 95 %
radii (the fix's `uncertainty_m`; the receiver's h_acc x 2.45, or `default_radius_m` when it reports none).
`report_after` consecutive disagreeing frames turn the state to `disagree` (spoofing, jamming or a wrong
visual lock: the report says which two positions and how far apart); `clear_after` consecutive agreeing
frames turn it to `agree`. Only valid visual fixes (what GPS_INPUT sends as a 3-D fix) are compared, with
the GNSS sample nearest in time (within `max_skew_s`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

EARTH_RADIUS_M = 6_371_008.8
State = Literal["unknown", "agree", "disagree"]


@dataclass(frozen=True)
class GnssSample:
    """One position of the autopilot's GNSS: when, where, its 95 % radius (None: unknown), which message."""

    time_usec: int
    lat: float
    lon: float
    radius_m: float | None
    source: str


@dataclass(frozen=True)
class GnssChange:
    """The monitor's state changed at this frame."""

    state: State
    distance_m: float
    frames: int  # consecutive frames in the new state
    sample: GnssSample
    fix_lat: float
    fix_lon: float
    fix_radius_m: float
    gnss_radius_m: float
    time_usec: int

    def report(self) -> dict[str, Any]:
        """The body of `POST /v1/sessions/{id}/gnss`."""
        return {"state": self.state, "time_usec": self.time_usec, "distance_m": round(self.distance_m, 2),
                "gnss_lat": self.sample.lat, "gnss_lon": self.sample.lon,
                "gnss_uncertainty_m": round(self.gnss_radius_m, 2), "fix_uncertainty_m": round(self.fix_radius_m, 2),
                "frames": self.frames, "source": self.sample.source}

    def text(self) -> str:
        """A STATUSTEXT line (at most 50 characters)."""
        if self.state == "disagree":
            return f"VNPS: GNSS {self.distance_m:.0f}m off visual fix"[:50]
        return "VNPS: GNSS agrees with visual fix"


def distance_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Great-circle distance (haversine, mean Earth radius)."""
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    h = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * EARTH_RADIUS_M * math.asin(min(1.0, math.sqrt(h)))


class GnssMonitor:
    """Counts consecutive (dis)agreeing frames and reports each change of state."""

    def __init__(self, report_after: int = 3, clear_after: int = 3, default_radius_m: float = 10.0,
                 max_skew_s: float = 1.0) -> None:
        if report_after < 1 or clear_after < 1 or default_radius_m <= 0 or max_skew_s <= 0:
            raise ValueError("report_after, clear_after >= 1; default_radius_m, max_skew_s > 0")
        self.report_after, self.clear_after = report_after, clear_after
        self.default_radius_m, self.max_skew_us = default_radius_m, int(max_skew_s * 1e6)
        self.state: State = "unknown"
        self._run: tuple[bool, int] = (True, 0)  # (disagreeing?, consecutive frames)
        self.compared = 0

    def update(self, fix: dict[str, Any], sample: GnssSample | None) -> GnssChange | None:
        """Compare a valid visual fix with the GNSS sample of its time; the change of state, if any."""
        time_usec = int(fix["time_usec"])
        if sample is None or abs(sample.time_usec - time_usec) > self.max_skew_us:
            return None
        fix_radius = float(fix["uncertainty_m"])
        gnss_radius = sample.radius_m if sample.radius_m is not None else self.default_radius_m
        apart = distance_m(float(fix["lat"]), float(fix["lon"]), sample.lat, sample.lon)
        disagrees = apart > fix_radius + gnss_radius
        self.compared += 1
        same, count = self._run
        self._run = (disagrees, count + 1 if same == disagrees else 1)
        frames = self._run[1]
        target: State | None = None
        if disagrees and self.state != "disagree" and frames >= self.report_after:
            target = "disagree"
        elif not disagrees and self.state != "agree" and frames >= self.clear_after:
            target = "agree"
        if target is None:
            return None
        self.state = target
        return GnssChange(target, apart, frames, sample, float(fix["lat"]), float(fix["lon"]), fix_radius,
                          gnss_radius, time_usec)
