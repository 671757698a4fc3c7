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
    """A georeferenced position estimate (x, y in the region's working CRS, metres)."""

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
    method: str | None = None  # the registration that placed it: "orientation" (dense) or "keypoints" (metric)
    candidates: list[Candidate] = field(default_factory=list)
    timing_ms: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return asdict(self)
