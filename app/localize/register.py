"""Verification and fine registration of a normalised frame against the working raster."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from app.localize.cancel import checkpoint
from app.localize.config import DEFAULT, EngineConfig
from app.localize.context import RegionContext
from app.localize.correlate import Peak, match, orientation_field
from app.localize.frame import Hypothesis, north_up


@dataclass(frozen=True)
class Placement:
    """Where a hypothesis lands on the map: frame centre in working pixels, with its peak."""

    cx: float
    cy: float
    peak: Peak
    hypothesis: Hypothesis
    side: int


def evidence(placement: Placement, config: EngineConfig = DEFAULT) -> float:
    """A placement's score weighed by its template's size, for comparing matches made at different scales.

    A correlation over fewer pixels reaches a given score by chance more often: with no match its spread falls
    as one over the template's side (the square root of its samples). Without an altitude the smallest scale's
    template would win on look-alikes (measured on cross-year NAIP: wrong sightings sat mostly at the smallest
    scale, true ones at the true scale). With the station's altitude every template of a frame has one scale:
    the score itself is the evidence."""
    return weighed_score(placement.peak.score, placement.side, placement.hypothesis.scale_known, config)


def weighed_score(score: float, side: int, scale_known: bool, config: EngineConfig = DEFAULT) -> float:
    """A correlation score of a template `side` px wide, weighed by its size when the scale was searched (see
    `evidence`)."""
    return score if scale_known else score * side / config.register.evidence_side_px


def template_side(hyp: Hypothesis, config: EngineConfig = DEFAULT) -> int:
    """The side of a hypothesis's orientation template, px (its image, capped at `register.max_template_px`)."""
    return min(hyp.image.shape[0], config.register.max_template_px)


def template_of(hyp: Hypothesis, config: EngineConfig = DEFAULT) -> np.ndarray:
    """Orientation template of a hypothesis (centre crop capped at `register.max_template_px`)."""
    img = hyp.image
    side, cap = img.shape[0], template_side(hyp, config)
    if side > cap:
        o = (side - cap) // 2
        img = img[o : o + cap, o : o + cap]
    return orientation_field(img, config.correlate)


def place(
    ctx: RegionContext, hyp: Hypothesis, template: np.ndarray, cx: float, cy: float, radius: float,
    config: EngineConfig = DEFAULT,
) -> Placement | None:
    """Best placement of the frame centre within `radius` px of (cx, cy).

    Large templates over wide windows are matched on a coarser level first (the doubled-angle field
    averages correctly), then at full resolution within a few pixels of the coarse peak.
    """
    cfg = config.register
    side = template.shape[0]
    checkpoint()
    radius = min(radius, max(1.0, (math.sqrt(cfg.max_window_px) - side) / 2.0 - 1.0))  # the window's pixel budget
    factor = side / cfg.coarse_template_px
    if side > cfg.coarse_above_px and radius > cfg.coarse_radius_px:
        return _place_coarse_to_fine(ctx, hyp, template, cx, cy, radius, factor, config)
    field, ox, oy = _window(ctx, cx, cy, radius, side, config)
    peak = match(field, template, cfg=config.correlate)
    if peak is None:
        return None
    return Placement(ox + peak.x + side / 2.0, oy + peak.y + side / 2.0, peak, hyp, side)


def _window(
    ctx: RegionContext, cx: float, cy: float, radius: float, side: int, config: EngineConfig
) -> tuple[np.ndarray, int, int]:
    half = side / 2.0
    x0, y0 = int(math.floor(cx - radius - half)), int(math.floor(cy - radius - half))
    x1, y1 = int(math.ceil(cx + radius + half)) + 1, int(math.ceil(cy + radius + half)) + 1
    return ctx.field(x0, y0, x1, y1, config)


def _place_coarse_to_fine(
    ctx: RegionContext, hyp: Hypothesis, template: np.ndarray, cx: float, cy: float, radius: float, factor: float,
    config: EngineConfig,
) -> Placement | None:
    cfg = config.register
    side = template.shape[0]
    field, ox, oy = _window(ctx, cx, cy, radius, side, config)
    if field.shape[0] < side or field.shape[1] < side:
        return None  # the window lies (mostly) off the map: the frame cannot be placed there
    small = max(cfg.coarse_min_template_px, round(side / factor))
    coarse_t = cv2.resize(template, (small, small), interpolation=cv2.INTER_AREA)
    fh, fw = field.shape[:2]
    coarse_f = cv2.resize(field, (max(1, round(fw / factor)), max(1, round(fh / factor))), interpolation=cv2.INTER_AREA)
    coarse = match(coarse_f, coarse_t, cfg=config.correlate)
    if coarse is None:
        return None
    sx, sy = fw / coarse_f.shape[1], fh / coarse_f.shape[0]
    gx, gy = ox + (coarse.x + small / 2.0) * sx, oy + (coarse.y + small / 2.0) * sy
    fine_field, fx, fy = _window(ctx, gx, gy, cfg.fine_radius_factor * factor, side, config)
    fine = match(fine_field, template, cfg=config.correlate)
    if fine is None:
        return None
    # distinctness comes from the coarse search, which saw the whole window
    second = fine.score * coarse.second / max(coarse.score, 1e-6)
    peak = Peak(fine.x, fine.y, fine.score, second, fine.width_px, fine.curvature, coarse.psr)
    return Placement(fx + fine.x + side / 2.0, fy + fine.y + side / 2.0, peak, hyp, side)


def place_global(
    ctx: RegionContext, hyp: Hypothesis, template: np.ndarray, config: EngineConfig = DEFAULT
) -> Placement | None:
    """Best placement anywhere on the map (small regions only)."""
    h, w = ctx.grid.height, ctx.grid.width
    return place(ctx, hyp, template, w / 2.0, h / 2.0, max(w, h), config)


def refine(ctx: RegionContext, rgb: np.ndarray, best: Placement, config: EngineConfig = DEFAULT) -> Placement:
    """Polish heading and scale around a placement (coordinate descent on a central crop), then re-place."""
    cfg = config.register
    known_h, known_s = best.hypothesis.heading_known, best.hypothesis.scale_known

    def trial(heading: float, scale: float, cx: float, cy: float) -> tuple[float, float, Placement | None]:
        hyp = Hypothesis(north_up(rgb, heading, scale, crop=cfg.refine_template_px, cfg=config.frame),
                         heading % 360.0, scale, known_h, known_s)
        template = orientation_field(hyp.image, config.correlate)
        return heading, scale, place(ctx, hyp, template, cx, cy, cfg.refine_radius_px, config)

    current = trial(best.hypothesis.heading_deg, best.hypothesis.scale, best.cx, best.cy)
    if current[2] is None:
        return best
    dh = cfg.refine_heading_step_known_deg if known_h else cfg.refine_heading_step_deg
    ds = cfg.refine_scale_step_known if known_s else cfg.refine_scale_step
    for step_h, step_s in ((dh / 2**r, ds / 2**r) for r in range(cfg.refine_rounds)):
        for axis in ("heading", "scale"):
            h0, s0, p0 = current
            trials = [current]
            for sign in (-1.0, 1.0):
                heading = h0 + (sign * step_h if axis == "heading" else 0.0)
                scale = s0 * ((1.0 + sign * step_s) if axis == "scale" else 1.0)
                trials.append(trial(heading, scale, p0.cx, p0.cy))  # type: ignore[union-attr]
            current = max((t for t in trials if t[2] is not None), key=lambda t: t[2].peak.score)  # type: ignore[union-attr]
    heading, scale, placed = current
    final_hyp = Hypothesis(north_up(rgb, heading, scale, cfg=config.frame), heading % 360.0, scale, known_h, known_s)
    final = place(ctx, final_hyp, template_of(final_hyp, config), placed.cx, placed.cy,  # type: ignore[union-attr]
                  cfg.final_radius_px, config)
    return final if final is not None and final.peak.score >= best.peak.score * cfg.keep_ratio else best
