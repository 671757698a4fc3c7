"""What a frame tells the hypothesis bank: the places it matched (sightings), and the leading hypotheses
searched where odometry puts them."""

from __future__ import annotations

import math

import numpy as np

from app.localize.config import EngineConfig
from app.localize.context import RegionContext
from app.localize.correlate import Peak
from app.localize.fix import Fix
from app.localize.frame import Hypothesis
from app.localize.hypotheses import HypothesisBank, Sighting
from app.localize.register import Placement, evidence, place, template_of
from app.localize.view import FrameView

__all__ = ["counts", "probes", "sightings_of"]


def counts(peak: Peak, engine: EngineConfig, bounded: bool) -> bool:
    """Whether a placement's peak is a sighting: a match by the one-shot's rule, or, in a search bounded to where
    a lost track can be, at least `lock.bounded_min_score`."""
    return engine.oneshot.accepts(peak) or (bounded and peak.score >= engine.lock.bounded_min_score)


def sightings_of(ctx: RegionContext, view: FrameView, seen: list[Placement], fix: Fix, best: Placement | None,
                 engine: EngineConfig, bounded: bool = False) -> list[Sighting]:
    """The places a frame matched: its fix (already at the nadir) and every other placement that counts
    (`counts`; moved from the image centre to the nadir with the frame's view), each with its evidence
    (`register.evidence`). `bounded`: the search looked only where a lost track can be."""
    grid = ctx.grid
    out = []
    if best is not None and fix.x is not None and fix.y is not None:
        out.append(Sighting(fix.x, fix.y, evidence(best, engine), best.hypothesis.heading_deg, best.hypothesis.scale))
    for p in seen:
        if p is best or not counts(p.peak, engine, bounded):
            continue
        x, y = grid.px_to_crs(p.cx, p.cy)
        h = p.hypothesis
        nadir = np.array([float(x), float(y)]) + view.nadir_offset_m(h.heading_deg, h.scale * grid.gsd_m)
        out.append(Sighting(float(nadir[0]), float(nadir[1]), evidence(p, engine), h.heading_deg, h.scale))
    return out


def probes(ctx: RegionContext, view: FrameView, hyps: list[Hypothesis], bank: HypothesisBank,
           sightings: list[Sighting], engine: EngineConfig, bounded: bool = False) -> list[Sighting]:
    """The bank's leading hypotheses searched where odometry puts them (the frame's retrieval may have missed
    the place this time): each is placed densely within its gate, with the frame hypothesis nearest its own
    heading and scale; a hypothesis a sighting already landed on is not searched again."""
    grid = ctx.grid
    out = []
    for h in bank.hypotheses[: engine.lock.probe_top]:
        here, gate = h.predicted(), bank.gate_m(h)
        if h.last is None or any(math.hypot(s.x - here[0], s.y - here[1]) <= gate for s in sightings):
            continue
        last = h.last
        frame = min(hyps, key=lambda f: abs((f.heading_deg - last.heading_deg + 180.0) % 360.0 - 180.0)
                    + 50.0 * abs(math.log(f.scale / last.scale)))
        metres_per_px = frame.scale * grid.gsd_m
        centre = here - view.nadir_offset_m(frame.heading_deg, metres_per_px)
        px, py = grid.crs_to_px(float(centre[0]), float(centre[1]))
        placed = place(ctx, frame, template_of(frame, engine), float(px), float(py), gate / grid.gsd_m, engine)
        if placed is None or not counts(placed.peak, engine, bounded):
            continue
        x, y = grid.px_to_crs(placed.cx, placed.cy)
        nadir = np.array([float(x), float(y)]) + view.nadir_offset_m(frame.heading_deg, metres_per_px)
        out.append(Sighting(float(nadir[0]), float(nadir[1]), evidence(placed, engine), frame.heading_deg,
                            frame.scale))
    return out
