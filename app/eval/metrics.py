"""Accuracy and cost metrics of one method on one flight (the paper's Table 1 columns and more).

Definitions (errors e_i in metres over the frames that HAVE a fix; frames without one count only in
`fix_rate`):
- rmse = sqrt(mean(e_i^2)); max = max(e_i); std = population standard deviation of e_i (ddof 0);
- mean, median; within_Xm = share of ALL frames with a fix whose error is <= X m (a frame without a fix
  is not within anything), so a method cannot look better by declining to answer;
- fix_rate = frames with a fix / all frames;
- p50_ms / p95_ms: percentiles (linear interpolation) of the per-frame processing time.

Integrity, for a method that states each fix's `uncertainty_m` u_i (its claimed 95 % radius; None for the
baselines, which state none):
- misleading = share of ALL frames with a fix whose error exceeds max(50 m, 3 u_i): a wrong position
  reported as good;
- exceed_3u = share of the fixes whose error exceeds 3 u_i, whatever its size;
- coverage = share of the fixes whose error is within u_i (0.95 for a calibrated radius).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

THRESHOLDS_M = (5.0, 10.0, 25.0)


@dataclass(frozen=True)
class Metrics:
    frames: int
    fixes: int
    fix_rate: float
    rmse_m: float
    max_m: float
    std_m: float
    mean_m: float
    median_m: float
    within_5m: float
    within_10m: float
    within_25m: float
    p50_ms: float
    p95_ms: float
    misleading: float | None = None
    exceed_3u: float | None = None
    coverage: float | None = None

    def to_dict(self) -> dict[str, float | int | None]:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()}


def errors_m(truth_xy: np.ndarray, est_xy: np.ndarray) -> np.ndarray:
    """Per-frame horizontal error; NaN where the estimate is missing (NaN)."""
    return np.hypot(est_xy[:, 0] - truth_xy[:, 0], est_xy[:, 1] - truth_xy[:, 1])


def compute_metrics(errors: np.ndarray | list[float], times_ms: np.ndarray | list[float] | None = None,
                    uncertainty_m: list[float | None] | None = None) -> Metrics:
    """Metrics from per-frame errors (NaN = no fix), per-frame times and, when the method states them, the
    per-frame uncertainty_m (None or NaN where it states none)."""
    e = np.asarray(errors, float)
    n = int(e.size)
    ok = e[np.isfinite(e)]
    k = int(ok.size)
    nan = math.nan
    t = np.asarray(times_ms if times_ms is not None else [], float)
    t = t[np.isfinite(t)]

    def share(x: float) -> float:
        return float(np.count_nonzero(ok <= x) / n) if n else nan

    return Metrics(
        frames=n, fixes=k, fix_rate=k / n if n else nan,
        rmse_m=float(np.sqrt(np.mean(ok**2))) if k else nan,
        max_m=float(ok.max()) if k else nan,
        std_m=float(ok.std()) if k else nan,
        mean_m=float(ok.mean()) if k else nan,
        median_m=float(np.median(ok)) if k else nan,
        within_5m=share(5.0), within_10m=share(10.0), within_25m=share(25.0),
        p50_ms=float(np.percentile(t, 50)) if t.size else nan,
        p95_ms=float(np.percentile(t, 95)) if t.size else nan,
        **integrity(e, uncertainty_m),
    )


def integrity(e: np.ndarray, uncertainty_m: list[float | None] | None) -> dict[str, float | None]:
    """misleading, exceed_3u and coverage (see the module docstring) of per-frame errors (NaN: no fix) and their
    stated radii; empty without uncertainties."""
    if uncertainty_m is None or len(uncertainty_m) != e.size:
        return {}
    u = np.array([math.nan if v is None else float(v) for v in uncertainty_m])
    fixed = np.isfinite(e)
    if not fixed.any():
        return {"misleading": 0.0, "exceed_3u": None, "coverage": None}
    stated = np.where(np.isfinite(u), u, 0.0)  # a fix without a radius claims none: any error exceeds it
    err = e[fixed]
    radius = stated[fixed]
    return {"misleading": float(np.count_nonzero(err > np.maximum(50.0, 3.0 * radius)) / e.size),
            "exceed_3u": float(np.mean(err > 3.0 * radius)), "coverage": float(np.mean(err <= radius))}


def cdf(errors: np.ndarray, grid_m: np.ndarray) -> np.ndarray:
    """Share of all frames with error <= each grid value (missing fixes never count)."""
    e = np.asarray(errors, float)
    ok = np.sort(e[np.isfinite(e)])
    return np.searchsorted(ok, grid_m, side="right") / max(e.size, 1)
