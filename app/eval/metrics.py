"""Accuracy and cost metrics of one method on one flight (the paper's Table 1 columns and more).

Definitions (errors e_i in metres over the frames that HAVE a fix; frames without one count only in
`fix_rate`):
- rmse = sqrt(mean(e_i^2)); max = max(e_i); std = population standard deviation of e_i (ddof 0);
- mean, median; within_Xm = share of ALL frames with a fix whose error is <= X m (a frame without a fix
  is not within anything), so a method cannot look better by declining to answer;
- fix_rate = frames with a fix / all frames;
- p50_ms / p95_ms: percentiles (linear interpolation) of the per-frame processing time.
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

    def to_dict(self) -> dict[str, float | int | None]:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()}


def errors_m(truth_xy: np.ndarray, est_xy: np.ndarray) -> np.ndarray:
    """Per-frame horizontal error; NaN where the estimate is missing (NaN)."""
    return np.hypot(est_xy[:, 0] - truth_xy[:, 0], est_xy[:, 1] - truth_xy[:, 1])


def compute_metrics(errors: np.ndarray | list[float], times_ms: np.ndarray | list[float] | None = None) -> Metrics:
    """Metrics from per-frame errors (NaN = no fix) and per-frame times."""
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
    )


def cdf(errors: np.ndarray, grid_m: np.ndarray) -> np.ndarray:
    """Share of all frames with error <= each grid value (missing fixes never count)."""
    e = np.asarray(errors, float)
    ok = np.sort(e[np.isfinite(e)])
    return np.searchsorted(ok, grid_m, side="right") / max(e.size, 1)
