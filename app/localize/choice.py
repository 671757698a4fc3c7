"""One answer from the answers of several regions: the most confident claim, unless two regions claim
different places (then none: a region mismatch must not become a confident wrong fix)."""

from __future__ import annotations

import math

from app.localize.fix import Fix
from app.localize.regions import EARTH_RADIUS_M


def ground_distance_m(a: Fix, b: Fix) -> float:
    """Great-circle distance between two fixes' positions (inf when either has none)."""
    if a.lat is None or a.lon is None or b.lat is None or b.lon is None:
        return math.inf
    p1, p2 = math.radians(a.lat), math.radians(b.lat)
    h = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(math.radians(b.lon - a.lon) / 2) ** 2
    return 2 * EARTH_RADIUS_M * math.asin(min(1.0, math.sqrt(h)))


def same_place(a: Fix, b: Fix, agree_m: float) -> bool:
    """Whether two fixes put the frame at one place: within `agree_m` or either's uncertainty."""
    reach = max(agree_m, float(a.uncertainty_m or 0.0), float(b.uncertainty_m or 0.0))
    return ground_distance_m(a, b) <= reach


def conflict(claims: list[Fix], agree_m: float) -> str | None:
    """Why these claimed fixes cannot all be right (None when every one of another region agrees with the
    most confident)."""
    if not claims:
        return None
    best = max(claims, key=lambda f: f.confidence)
    rivals = [f for f in claims if f.region_id != best.region_id and not same_place(best, f, agree_m)]
    if not rivals:
        return None
    rival = max(rivals, key=lambda f: f.confidence)
    return (f"regions {best.region_id} and {rival.region_id} both place the frame (confidence "
            f"{best.confidence:.2f} and {rival.confidence:.2f}), {ground_distance_m(best, rival):.0f} m apart: "
            "give region_id or a prior")


def best_fix(fixes: list[Fix], agree_m: float) -> Fix:
    """The answer of a search over several regions (`fixes`: one per region, at least one).

    The most confident claimed (`ok`) fix when no other region claims a different place; a `no_match`
    carrying the reason when one does; without any claim, the most confident of the rest as it is."""
    claims = [f for f in fixes if f.status == "ok"]
    reason = conflict(claims, agree_m)
    if reason is not None:
        best = max(claims, key=lambda f: f.confidence)
        return Fix("no_match", best.region_id, best.crs, reason=reason, timing_ms=dict(best.timing_ms))
    pool = claims or fixes
    return max(pool, key=lambda f: (f.confidence, f.score))
