"""Verification and fine registration of a normalised frame against the working raster."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from app.localize.context import RegionContext
from app.localize.correlate import Peak, match, orientation_field
from app.localize.frame import Hypothesis, north_up

MAX_TEMPLATE_PX = 384
COARSE_ABOVE_PX = 160  # larger templates are matched coarse-to-fine
COARSE_TEMPLATE_PX = 80  # template side at the coarse level


@dataclass(frozen=True)
class Placement:
    """Where a hypothesis lands on the map: frame centre in working pixels, with its peak."""

    cx: float
    cy: float
    peak: Peak
    hypothesis: Hypothesis
    side: int


def template_of(hyp: Hypothesis) -> np.ndarray:
    """Orientation template of a hypothesis (centre crop capped at MAX_TEMPLATE_PX)."""
    img = hyp.image
    side = img.shape[0]
    if side > MAX_TEMPLATE_PX:
        o = (side - MAX_TEMPLATE_PX) // 2
        img = img[o : o + MAX_TEMPLATE_PX, o : o + MAX_TEMPLATE_PX]
    return orientation_field(img)


def place(
    ctx: RegionContext, hyp: Hypothesis, template: np.ndarray, cx: float, cy: float, radius: float
) -> Placement | None:
    """Best placement of the frame centre within `radius` px of (cx, cy).

    Large templates over wide windows are matched on a coarser level first (the doubled-angle field
    averages correctly), then at full resolution within a few pixels of the coarse peak.
    """
    side = template.shape[0]
    factor = side / COARSE_TEMPLATE_PX
    if side > COARSE_ABOVE_PX and radius > 2 * factor:
        return _place_coarse_to_fine(ctx, hyp, template, cx, cy, radius, factor)
    field, ox, oy = _window(ctx, cx, cy, radius, side)
    peak = match(field, template)
    if peak is None:
        return None
    return Placement(ox + peak.x + side / 2.0, oy + peak.y + side / 2.0, peak, hyp, side)


def _window(ctx: RegionContext, cx: float, cy: float, radius: float, side: int) -> tuple[np.ndarray, int, int]:
    half = side / 2.0
    x0, y0 = int(math.floor(cx - radius - half)), int(math.floor(cy - radius - half))
    x1, y1 = int(math.ceil(cx + radius + half)) + 1, int(math.ceil(cy + radius + half)) + 1
    return ctx.field(x0, y0, x1, y1)


def _place_coarse_to_fine(
    ctx: RegionContext, hyp: Hypothesis, template: np.ndarray, cx: float, cy: float, radius: float, factor: float
) -> Placement | None:
    side = template.shape[0]
    field, ox, oy = _window(ctx, cx, cy, radius, side)
    small = max(8, round(side / factor))
    coarse_t = cv2.resize(template, (small, small), interpolation=cv2.INTER_AREA)
    fh, fw = field.shape[:2]
    coarse_f = cv2.resize(field, (max(1, round(fw / factor)), max(1, round(fh / factor))), interpolation=cv2.INTER_AREA)
    coarse = match(coarse_f, coarse_t)
    if coarse is None:
        return None
    sx, sy = fw / coarse_f.shape[1], fh / coarse_f.shape[0]
    gx, gy = ox + (coarse.x + small / 2.0) * sx, oy + (coarse.y + small / 2.0) * sy
    fine_field, fx, fy = _window(ctx, gx, gy, 2.0 * factor, side)
    fine = match(fine_field, template)
    if fine is None:
        return None
    # distinctness comes from the coarse search, which saw the whole window
    second = fine.score * coarse.second / max(coarse.score, 1e-6)
    peak = Peak(fine.x, fine.y, fine.score, second, fine.width_px, fine.curvature, coarse.psr)
    return Placement(fx + fine.x + side / 2.0, fy + fine.y + side / 2.0, peak, hyp, side)


def place_global(ctx: RegionContext, hyp: Hypothesis, template: np.ndarray) -> Placement | None:
    """Best placement anywhere on the map (small regions only)."""
    h, w = ctx.rgb.shape[:2]
    return place(ctx, hyp, template, w / 2.0, h / 2.0, max(w, h))


def refine(ctx: RegionContext, rgb: np.ndarray, best: Placement) -> Placement:
    """Polish heading and scale around a placement (coordinate descent, parabolic in each)."""
    current = best
    steps = [(4.0 if not best.hypothesis.heading_known else 2.0, 0.04 if not best.hypothesis.scale_known else 0.02)]
    steps.append((steps[0][0] / 2, steps[0][1] / 2))
    for dh, ds in steps:
        for axis in ("heading", "scale"):
            trials = [current]
            for sign in (-1.0, 1.0):
                hyp = current.hypothesis
                heading = hyp.heading_deg + (sign * dh if axis == "heading" else 0.0)
                scale = hyp.scale * ((1.0 + sign * ds) if axis == "scale" else 1.0)
                trial_hyp = Hypothesis(north_up(rgb, heading, scale), heading % 360.0, scale,
                                       hyp.heading_known, hyp.scale_known)
                placed = place(ctx, trial_hyp, template_of(trial_hyp), current.cx, current.cy, 4.0)
                if placed is not None:
                    trials.append(placed)
            current = max(trials, key=lambda p: p.peak.score)
    return current
