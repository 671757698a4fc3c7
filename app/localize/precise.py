"""The precise pose of a frame: metric (keypoint) registration at the map's registration resolution,
started from a coarse placement (dense orientation registration or the track's prediction), and the
choice between it and the dense placement from the fits' own evidence."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np
from affine import Affine

from app.localize.config import EngineConfig, MetricConfig
from app.localize.context import RegionContext
from app.localize.features import FrameFeatures, nearest_level
from app.localize.fix import Fix
from app.localize.frame import Hypothesis
from app.localize.metric import MetricFit, fit, similarity_matrix

CHI2_95_2D = 5.991  # 95 % quantile of a chi-square with 2 degrees of freedom


@dataclass(frozen=True)
class PrecisePose:
    """A metric fit expressed on the region: position (working CRS and working px), heading, scale."""

    x: float
    y: float
    cx: float  # working px (corner convention), as a Placement's
    cy: float
    heading_deg: float
    scale: float  # working px per frame px, as a Hypothesis's
    cov_m2: np.ndarray  # 2 x 2, east/north metres^2 (inflated to what the fits achieve)
    uncertainty_m: float  # 95 % radius
    fit: MetricFit
    ms: float
    to_crs: Affine  # the fit's registration px -> working CRS


def precise_pose(
    ctx: RegionContext, frame: FrameFeatures, heading_deg: float, scale: float, cx: float, cy: float,
    sigma_m: float, config: EngineConfig,
) -> PrecisePose | None:
    """Metric registration of the frame placed coarsely at working px (cx, cy) with `heading_deg` and
    `scale`; `sigma_m` is the coarse position's 1-sigma error. None when the keypoints do not support it."""
    cfg = config.metric
    if not cfg.enabled or not ctx.features or len(frame.points) < cfg.min_inliers:
        return None
    t0 = time.perf_counter()
    gsd = ctx.grid.gsd_m
    described = min(1.0, config.features.frame_max_side_px / max(frame.width, frame.height))
    level = nearest_level(ctx.features, gsd * scale / described)  # metres per described frame pixel
    to_level = np.asarray(~level.transform @ ctx.grid.transform, np.float64).reshape(3, 3)  # working px -> level px
    centre = ((frame.width - 1) / 2.0, (frame.height - 1) / 2.0)
    coarse = to_level @ similarity_matrix(centre, heading_deg, scale, (cx, cy))
    result = fit(frame, level, coarse, sigma_m / level.gsd_m, cfg)
    if result is None:
        return None
    x, y = level.transform @ (result.cx, result.cy)
    wx, wy = ~ctx.grid.transform @ (x, y)
    cov = result.cov_px * level.gsd_m**2 * cfg.covariance_inflation**2
    floor = cfg.uncertainty_floor_px * level.gsd_m * result.scale  # a fraction of a frame pixel
    radius = max(math.sqrt(CHI2_95_2D * float(np.linalg.eigvalsh(cov).max())), floor)
    return PrecisePose(float(x), float(y), float(wx), float(wy), result.heading_deg,
                       result.scale * level.gsd_m / gsd, cov, radius, result, (time.perf_counter() - t0) * 1e3,
                       level.transform)


def with_precise(ctx: RegionContext, fix: Fix, pose: PrecisePose) -> Fix:
    """The fix at the precise pose (method `keypoints`), its uncertainty from the fit."""
    lon, lat = ctx.wgs84(pose.x, pose.y)
    inliers = pose.fit.inliers
    confidence = max(fix.confidence if fix.status == "ok" else 0.0, inliers / (inliers + 10.0))
    timing = {**fix.timing_ms, "metric": pose.ms}
    heading = (pose.heading_deg + ctx.convergence_deg(pose.x, pose.y)) % 360.0  # grid -> true north
    return replace(fix, status="ok", x=pose.x, y=pose.y, lat=lat, lon=lon, uncertainty_m=pose.uncertainty_m,
                   heading_deg=heading, confidence=float(confidence), method="keypoints", timing_ms=timing)


def precise_hypothesis(hyp: Hypothesis, pose: PrecisePose, cfg: MetricConfig) -> Hypothesis:
    """The hypothesis with the fit's heading and scale (what the track remembers and predicts from).

    A weak fit (little spread, few agreeing matches) measures the position better than the heading and
    scale: it may move them only a little from the hypothesis it started from."""
    fit = pose.fit
    weak = fit.spread < cfg.pose_min_spread or fit.inliers < cfg.pose_min_ratio * fit.matches
    turn = abs((pose.heading_deg - hyp.heading_deg + 180.0) % 360.0 - 180.0)
    if weak and (turn > cfg.weak_max_turn_deg or abs(math.log(pose.scale / hyp.scale)) > math.log(cfg.weak_max_zoom)):
        return hyp
    return replace(hyp, heading_deg=pose.heading_deg % 360.0, scale=pose.scale)
