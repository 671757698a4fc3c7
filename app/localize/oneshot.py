"""One-shot localization: retrieve candidate cells, verify them densely, refine the best."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from app.localize.context import RegionContext
from app.localize.correlate import Peak
from app.localize.fix import Candidate, Fix
from app.localize.frame import Hypothesis, north_up
from app.localize.register import Placement, place, place_global, refine, template_of
from app.runtime.encoder import OnnxEncoder
from app.runtime.pca import project
from app.store.regions import SqliteRegionStore


@dataclass(frozen=True)
class OneShotConfig:
    """Knobs of the one-shot search (defaults measured on cross-year NAIP)."""

    k: int = 10  # neighbours retrieved per hypothesis
    verify: int = 12  # candidate cells verified densely (all hypotheses together)
    accept_score: float = 0.16  # orientation NCC at or above this is a match...
    accept_psr: float = 6.0  # ... and so is a weaker peak that stands this far out of its response
    min_score: float = 0.04  # (but never below this): low-texture imagery gives low but sharp peaks

    def accepts(self, peak: Peak) -> bool:
        """Whether a correlation peak counts as a match."""
        return peak.score >= self.accept_score or (peak.psr >= self.accept_psr and peak.score >= self.min_score)
    global_fallback: bool = True  # small maps: also try a whole-map correlation when retrieval is weak
    global_max_hypotheses: int = 4
    ambiguous_ratio: float = 0.94  # a distinct second place this close to the best is ambiguous
    refine: bool = True
    keypoints: bool = True  # without heading or altitude, let map keypoints propose them


UNCERTAINTY_SCALE = 0.6


def retrieval_crop(img: np.ndarray, cell_px: int) -> np.ndarray:
    """Centre crop of a normalised frame covering one cell (the whole frame when smaller)."""
    side = img.shape[0]
    if side <= cell_px:
        return img
    o = (side - cell_px) // 2
    return img[o : o + cell_px, o : o + cell_px]


def retrieve(
    ctx: RegionContext,
    store: SqliteRegionStore,
    encoder: OnnxEncoder,
    hyps: list[Hypothesis],
    k: int,
    box: tuple[tuple[int, int], tuple[int, int]] | None = None,
) -> list[tuple[float, int, Candidate]]:
    """(similarity, hypothesis index, candidate) for every retrieved cell, best first."""
    vectors = encoder.encode([retrieval_crop(h.image, ctx.grid.cell_px) for h in hyps])
    queries = project(ctx.pca, vectors)
    hits = []
    for i, q in enumerate(queries):
        rows, cols = box if box is not None else (None, None)
        for n in store.search(ctx.region.id, q, k, rows=rows, cols=cols):
            c = n.cell
            hits.append((1.0 - n.distance, i, Candidate(c.lat, c.lon, 1.0 - n.distance, c.x, c.y)))
    hits.sort(key=lambda h: -h[0])
    return hits


def prior_box(ctx: RegionContext, x: float, y: float, radius_m: float) -> tuple[tuple[int, int], tuple[int, int]]:
    """Grid row/col ranges of cells whose centres may lie within `radius_m` of (x, y)."""
    r, c = ctx.grid.crs_to_cell(x, y)
    span = radius_m / (ctx.grid.stride_px * ctx.grid.gsd_m)
    return (math.floor(r - span), math.ceil(r + span)), (math.floor(c - span), math.ceil(c + span))


def localize_once(
    ctx: RegionContext,
    store: SqliteRegionStore,
    encoder: OnnxEncoder,
    rgb: np.ndarray,
    hyps: list[Hypothesis],
    conf: OneShotConfig,
    prior: tuple[float, float, float] | None = None,
) -> tuple[Fix, Placement | None]:
    """Localize one frame given its hypotheses; `prior` is (x, y, radius_m) in the working CRS."""
    t0 = time.perf_counter()
    grid = ctx.grid
    box = prior_box(ctx, *prior) if prior is not None else None
    hits = retrieve(ctx, store, encoder, hyps, conf.k, box)
    t_retrieve = time.perf_counter()
    templates = [template_of(h) for h in hyps]
    radius = grid.cell_px / 2.0 + grid.stride_px
    placements: list[Placement] = []
    seen: set[tuple[int, int, int]] = set()
    for _, i, cand in hits:
        if len(seen) >= conf.verify:
            break
        px, py = grid.crs_to_px(cand.x, cand.y)
        key = (i, int(px) // max(1, grid.stride_px), int(py) // max(1, grid.stride_px))
        if key in seen:
            continue
        seen.add(key)
        placed = place(ctx, hyps[i], templates[i], float(px), float(py), radius)
        if placed is not None:
            placements.append(placed)
    if conf.keypoints and not (hyps[0].heading_known and hyps[0].scale_known):
        guessed = keypoint_placement(ctx, rgb, hyps[0], prior)
        if guessed is not None:
            placements.append(guessed)
    best = max(placements, key=lambda p: (conf.accepts(p.peak), p.peak.score), default=None)
    weak = best is None or best.peak.score < conf.accept_score * 1.5
    if conf.global_fallback and ctx.global_field is not None and weak and prior is None:
        order = sorted({i for _, i, _ in hits[: conf.global_max_hypotheses * 3]} or {0})
        for i in order[: conf.global_max_hypotheses]:
            placed = place_global(ctx, hyps[i], templates[i])
            if placed is not None:
                placements.append(placed)
        best = max(placements, key=lambda p: p.peak.score, default=None)
    t_verify = time.perf_counter()
    if best is not None and conf.refine and conf.accepts(best.peak):
        best = refine(ctx, rgb, best)
    t_refine = time.perf_counter()
    candidates = [c for _, _, c in hits[: conf.k]]
    timing = {
        "retrieve": (t_retrieve - t0) * 1e3, "verify": (t_verify - t_retrieve) * 1e3,
        "refine": (t_refine - t_verify) * 1e3, "total": (t_refine - t0) * 1e3,
    }
    return fix_from(ctx, best, placements, candidates, timing, conf), best


def keypoint_placement(
    ctx: RegionContext, rgb: np.ndarray, like: Hypothesis, prior: tuple[float, float, float] | None
) -> Placement | None:
    """A placement from the keypoint similarity, verified densely (None when keypoints disagree)."""
    index = ctx.keypoints()
    guess = index.guess(rgb) if index is not None else None
    if guess is None:
        return None
    if prior is not None:
        px, py = ctx.grid.crs_to_px(prior[0], prior[1])
        if math.hypot(guess.cx - float(px), guess.cy - float(py)) * ctx.grid.gsd_m > prior[2]:
            return None
    hyp = Hypothesis(north_up(rgb, guess.heading_deg, guess.scale), guess.heading_deg, guess.scale,
                     like.heading_known, like.scale_known)
    return place(ctx, hyp, template_of(hyp), guess.cx, guess.cy, 6.0)


def fix_from(
    ctx: RegionContext,
    best: Placement | None,
    placements: list[Placement],
    candidates: list[Candidate],
    timing: dict[str, float],
    conf: OneShotConfig,
) -> Fix:
    """Turn the best placement into a Fix with status, confidence and uncertainty."""
    region = ctx.region
    crs = ctx.crs.to_string()
    if best is None or not conf.accepts(best.peak):
        return Fix("no_match", region.id, crs, candidates=candidates, timing_ms=timing,
                   score=best.peak.score if best else 0.0)
    gsd = ctx.grid.gsd_m
    x, y, lat, lon = ctx.px_to_world(best.cx, best.cy)
    far = max(4.0, best.side / 4.0)
    rivals = [p.peak.score for p in placements if math.hypot(p.cx - best.cx, p.cy - best.cy) > far]
    second = max([best.peak.second, *rivals])
    distinct = (best.peak.score - second) / max(best.peak.score, 1e-6)
    confidence = _confidence(best.peak.score, best.peak.psr, distinct)
    status = "ok" if distinct >= 1.0 - conf.ambiguous_ratio else "ambiguous"
    # radius expected to hold the truth: grows with the peak's width and shrinks with its lead over rivals;
    # scale measured on cross-year NAIP one-shots (of fixes with confidence >= 0.9, all within it)
    uncertainty = UNCERTAINTY_SCALE * gsd * (0.5 + best.peak.width_px * 0.5) * (1.0 + 4.0 * max(0.0, 0.3 - distinct))
    return Fix(
        status, region.id, crs, lat=lat, lon=lon, x=x, y=y, confidence=confidence,
        uncertainty_m=float(uncertainty), heading_deg=float(best.hypothesis.heading_deg % 360.0),
        score=float(best.peak.score), candidates=candidates, timing_ms=timing,
    )


def _confidence(score: float, psr: float, distinct: float) -> float:
    """0..1 from the peak's height (or, for low-texture imagery, its sharpness) and its lead over rivals."""
    height = 1.0 / (1.0 + math.exp(-(score - 0.22) / 0.04))
    sharpness = 1.0 / (1.0 + math.exp(-(psr - 8.0) / 1.0))
    lead = 1.0 / (1.0 + math.exp(-(distinct - 0.12) / 0.04))
    return float(max(height, sharpness) * lead)
