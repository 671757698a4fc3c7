"""The result of localizing one frame."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Literal

FixStatus = Literal["ok", "ambiguous", "no_match"]


@dataclass(frozen=True)
class Candidate:
    """A place the frame may be: a retrieved cell, with its similarity (cosine, -1..1)."""

    lat: float
    lon: float
    score: float
    x: float
    y: float


@dataclass
class Fix:
    """A georeferenced position estimate (x, y in the region's working CRS, metres).

    `lat`, `lon`, `x`, `y` are the camera's nadir: the ground point vertically below the camera centre.
    `image_center` is the ground point under the image's principal point ({lat, lon, x, y}); `attitude`
    the camera's roll, pitch and yaw ({roll_deg, pitch_deg, yaw_deg}, yaw = heading_deg) as used or
    estimated, with `attitude_source` saying which: "telemetry" (sent by the station), "fused" (the station's
    weighted with the frame's own estimate), "estimated" (from the frame's perspective against the map) or
    "assumed" (neither: treated as nadir, the uncertainty widened for the tilt it may have).

    Headings and velocities are relative to true north (the working CRS's grid convergence is applied);
    `covariance_m2` is the 1-sigma position covariance (east/north, m^2) scaled so that its major axis
    times 2.45 (the 95 % radius of a 2-D Gaussian) equals `uncertainty_m`.
    """

    status: FixStatus
    region_id: str
    crs: str
    lat: float | None = None
    lon: float | None = None
    x: float | None = None
    y: float | None = None
    confidence: float = 0.0
    uncertainty_m: float | None = None
    heading_deg: float | None = None
    altitude_m: float | None = None
    score: float = 0.0
    method: str | None = None  # the registration that placed it: "orientation" (dense), "keypoints" (metric),
    # or on a stream "odometry" (a tracked frame the filter carried between registrations)
    velocity_mps: dict[str, float] | None = None  # {"east", "north"} from the track's filter
    speed_accuracy_mps: float | None = None  # 1-sigma of each velocity component
    covariance_m2: dict[str, float] | None = None  # {"ee", "en", "nn"}
    time_usec: int | None = None  # capture time, microseconds since the Unix epoch (UTC)
    altitude_msl_m: float | None = None  # above mean sea level
    yaw_deg: float | None = None  # vehicle yaw: heading_deg minus the session's camera yaw offset
    image_center: dict[str, float] | None = None  # {"lat", "lon", "x", "y"}
    attitude: dict[str, float | None] | None = None  # {"roll_deg", "pitch_deg", "yaw_deg"}
    attitude_source: str | None = None  # "telemetry", "fused", "estimated" or "assumed"
    reason: str | None = None  # why conflicting evidence gave no claim (regions, or keypoints against dense)
    candidates: list[Candidate] = field(default_factory=list)
    timing_ms: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return asdict(self)
