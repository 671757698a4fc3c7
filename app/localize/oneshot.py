"""One-shot localization: retrieve candidate cells, verify them densely, refine the best."""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from app.localize.cancel import checkpoint
from app.localize.config import EngineConfig, FixConfig, OneShotConfig
from app.localize.context import RegionContext
from app.localize.features import FrameFeatures, frame_features
from app.localize.fix import Candidate, Fix, FixStatus
from app.localize.frame import Hypothesis, clamp_scale, north_up, scale_limits
from app.localize.keypoints import PoseGuess
from app.localize.precise import PrecisePose, precise_hypothesis, precise_pose, with_precise
from app.localize.register import Placement, evidence, place, place_global, refine, template_of, weighed_score
from app.runtime.encoder import OnnxEncoder
from app.runtime.pca import project

__all__ = ["OneShotConfig", "fix_from", "keypoint_guess", "keypoint_placement", "localize_once", "placed_guess",
           "prior_box", "retrieval_crop", "retrieve"]


def retrieval_crop(img: np.ndarray, cell_px: int) -> np.ndarray:
    """Centre crop of a normalised frame covering one cell (the whole frame when smaller)."""
    side = img.shape[0]
    if side <= cell_px:
        return img
    o = (side - cell_px) // 2
    return img[o : o + cell_px, o : o + cell_px]


def retrieve(
    ctx: RegionContext,
    encoder: OnnxEncoder,
    hyps: list[Hypothesis],
    k: int,
    box: tuple[tuple[int, int], tuple[int, int]] | None = None,
) -> list[tuple[float, int, Candidate]]:
    """(similarity, hypothesis index, candidate) for every retrieved cell of the context's generation, best first."""
    vectors = encoder.encode([retrieval_crop(h.image, ctx.grid.cell_px) for h in hyps])
    queries = project(ctx.pca, vectors)
    hits = []
    for i, q in enumerate(queries):
        rows, cols = box if box is not None else (None, None)
        for n in ctx.search(q, k, rows=rows, cols=cols):
            c = n.cell
            hits.append((1.0 - n.distance, i, Candidate(c.lat, c.lon, 1.0 - n.distance, c.x, c.y)))
    hits.sort(key=lambda h: -h[0])
    return hits


def prior_box(ctx: RegionContext, x: float, y: float, radius_m: float) -> tuple[tuple[int, int], tuple[int, int]]:
    """Grid row/col ranges of cells whose centres may lie within `radius_m` of (x, y)."""
    grid = ctx.grid
    r, c = grid.crs_to_cell(x, y)
    span = radius_m / (grid.stride_px * grid.gsd_m)

    def clip(lo: float, hi: float, n: int) -> tuple[int, int]:  # inside the grid (and finite) whatever the prior
        return int(np.clip(math.floor(lo), -1, n)), int(np.clip(math.ceil(hi), -1, n))

    return clip(r - span, r + span, grid.rows), clip(c - span, c + span, grid.cols)


def localize_once(
    ctx: RegionContext,
    encoder: OnnxEncoder,
    rgb: np.ndarray,
    hyps: list[Hypothesis],
    config: EngineConfig,
    prior: tuple[float, float, float] | None = None,
    hfov_deg: float = 60.0,
    mask: np.ndarray | None = None,
    seen_out: list[Placement] | None = None,
    metric: bool = True,
) -> tuple[Fix, Placement | None, PrecisePose | None]:
    """Localize one frame given its hypotheses; `prior` is (x, y, radius_m) in the working CRS, `hfov_deg` the
    frame's field of view (it bounds the scales keypoints may propose), `mask` its valid pixels (a rectified
    frame's). Returns the fix (at the frame centre's ground point), the placement and the metric pose if any;
    every verified placement (the rivals of the best) is appended to `seen_out` when given. `metric=False`: no
    keypoint fit of the dense winner unless keypoints also proposed the pose (a stream where they never fit)."""
    t0 = time.perf_counter()
    conf = config.oneshot
    grid = ctx.grid
    box = prior_box(ctx, *prior) if prior is not None else None
    hits = retrieve(ctx, encoder, hyps, conf.k, box)
    t_retrieve = time.perf_counter()
    templates = [template_of(h, config) for h in hyps]
    radius = grid.cell_px / 2.0 + grid.stride_px * conf.verify_strides
    placements: list[Placement] = []
    seen: set[tuple[int, int, int]] = set()
    for _, i, cand in hits:
        if len(seen) >= conf.verify:
            break
        checkpoint()
        px, py = grid.crs_to_px(cand.x, cand.y)
        key = (i, int(px) // max(1, grid.stride_px), int(py) // max(1, grid.stride_px))
        if key in seen:
            continue
        seen.add(key)
        placed = place(ctx, hyps[i], templates[i], float(px), float(py), radius, config)
        if placed is not None:
            placements.append(placed)
    guess, guessed = None, None
    if conf.keypoints and not (hyps[0].heading_known and hyps[0].scale_known):
        guess = keypoint_guess(ctx, rgb, prior, config, hfov_deg)
        guessed = placed_guess(ctx, rgb, guess, hyps[0], config) if guess is not None else None
        if guessed is not None:
            placements.append(guessed)
    best = max(placements, key=lambda p: (conf.accepts(p.peak), evidence(p, config)), default=None)
    weak = best is None or best.peak.score < conf.accept_score * conf.weak_factor
    if conf.global_fallback and ctx.global_field is not None and weak and prior is None:
        order = sorted({i for _, i, _ in hits[: conf.global_max_hypotheses * conf.global_hits_per_hypothesis]} or {0})
        for i in order[: conf.global_max_hypotheses]:
            placed = place_global(ctx, hyps[i], templates[i], config)
            if placed is not None:
                placements.append(placed)
        best = max(placements, key=lambda p: evidence(p, config), default=None)
    t_verify = time.perf_counter()
    if seen_out is not None:
        seen_out.extend(placements)
    if best is not None and conf.refine and conf.accepts(best.peak):
        best = refine(ctx, rgb, best, config)
    t_refine = time.perf_counter()
    candidates = [c for _, _, c in hits[: conf.k]]
    timing = {
        "retrieve": (t_retrieve - t0) * 1e3, "verify": (t_verify - t_retrieve) * 1e3,
        "refine": (t_refine - t_verify) * 1e3,
    }
    fix = fix_from(ctx, best, placements, candidates, timing, config)
    pose = None
    keyed = guess is not None and guessed is not None and _distinct(guess, conf)  # a guess worth a metric fit
    features = frame_features(rgb, config.features, mask) if keyed or (metric and fix.status == "ok") else None
    if features is not None and best is not None and fix.status == "ok" and fix.uncertainty_m is not None:
        pose = precise_pose(ctx, features, best.hypothesis.heading_deg,
                            best.hypothesis.scale, best.cx, best.cy, fix.uncertainty_m / 2.45, config)
    dense = with_precise(ctx, fix, pose) if pose is not None else fix  # the dense winner, at its metric pose
    if features is not None and keyed and guess is not None and guessed is not None:
        fix, best, pose = _with_keypoint_evidence(ctx, features, guess, guessed, dense, best, pose, placements,
                                                  candidates, config)
    else:
        fix = dense
    if pose is not None and best is not None:
        best = replace(best, cx=pose.cx, cy=pose.cy,
                       hypothesis=precise_hypothesis(best.hypothesis, pose, config.metric))
    fix.timing_ms["total"] = (time.perf_counter() - t0) * 1e3
    return fix, best, pose


def _with_keypoint_evidence(
    ctx: RegionContext, features: FrameFeatures, guess: PoseGuess, guessed: Placement, dense: Fix,
    best: Placement | None, pose: PrecisePose | None, placements: list[Placement], candidates: list[Candidate],
    config: EngineConfig,
) -> tuple[Fix, Placement | None, PrecisePose | None]:
    """The choice between the dense winner (`dense`, at its metric `pose` when it has one) and the keypoint
    guess (one with no runner-up nearly as strong: `_distinct`), from each one's own evidence.

    A similarity that many keypoints agree on, with no second one nearly as strong among the other matches
    (repeated structure), confirmed by the metric fit seeded from it, places the frame even where the dense
    correlation is weak or prefers another place: the dense score measures the hypothesis grid's heading and
    scale as much as the place. When the dense winner would be claimed (its own metric fit holds, or its
    confidence reaches `claim_min_confidence`) and lies elsewhere, the two disagree and the fix is `ambiguous`."""
    conf = config.oneshot
    gsd = ctx.grid.gsd_m
    # a fit on the keypoints' word alone: one frame keypoint per map keypoint (duplicates of one corner fit any
    # model with no residual) and a polish that follows the residuals (real frames: lens, relief, seams)
    strict = replace(config, metric=replace(config.metric, unique_matches=True,
                                            polish_sigmas=conf.keypoint_polish_sigmas))
    kp = precise_pose(ctx, features, guess.heading_deg, guessed.hypothesis.scale, guess.cx, guess.cy,
                      conf.keypoint_radius_px * gsd / 2.45, strict)
    if kp is None or kp.fit.inliers < conf.keypoint_min_inliers:
        return dense, best, pose
    claimed = dense.status == "ok" and (pose is not None or dense.confidence >= conf.claim_min_confidence)
    if claimed and dense.x is not None and dense.y is not None:
        apart = math.hypot(dense.x - kp.x, dense.y - kp.y)
        if apart > conf.keypoint_agree_factor * max(float(dense.uncertainty_m or 0.0), kp.uncertainty_m, gsd):
            # a position, not one to fly on: below the claim confidence too (a caller that reads only it must not
            # confirm a track on a place the keypoints contradict)
            return replace(dense, status="ambiguous", confidence=min(dense.confidence, conf.ambiguous_confidence),
                           reason=f"keypoints place the frame {apart:.0f} m from the dense registration"), best, pose
        return dense, best, pose
    keyed = fix_from(ctx, guessed, placements, candidates, dict(dense.timing_ms), config)
    return with_precise(ctx, keyed, kp), guessed, kp


def _distinct(guess: PoseGuess, conf: OneShotConfig) -> bool:
    """Whether a keypoint guess stands alone: no runner-up similarity nearly as strong (repeated structure)."""
    return guess.rival_inliers <= conf.keypoint_rival_share * guess.inliers


def keypoint_placement(
    ctx: RegionContext, rgb: np.ndarray, like: Hypothesis, prior: tuple[float, float, float] | None,
    config: EngineConfig, hfov_deg: float = 60.0,
) -> Placement | None:
    """A placement from the keypoint similarity, verified densely (None when keypoints disagree)."""
    guess = keypoint_guess(ctx, rgb, prior, config, hfov_deg)
    return placed_guess(ctx, rgb, guess, like, config) if guess is not None else None


def keypoint_guess(
    ctx: RegionContext, rgb: np.ndarray, prior: tuple[float, float, float] | None, config: EngineConfig,
    hfov_deg: float = 60.0,
) -> PoseGuess | None:
    """The map keypoints' similarity for the frame, inside the prior and with its scale clamped to the region's
    altitudes (None when keypoints find none, or a degenerate one)."""
    checkpoint()
    index = ctx.keypoints(config.keypoints)
    guess = index.guess(rgb) if index is not None else None
    if guess is None:
        return None
    if prior is not None:
        px, py = ctx.grid.crs_to_px(prior[0], prior[1])
        if math.hypot(guess.cx - float(px), guess.cy - float(py)) * ctx.grid.gsd_m > prior[2]:
            return None
    # keypoints propose any similarity: a scale outside what the region's altitudes allow is clamped to them,
    # and a degenerate one (zero, not finite) is no proposal at all
    limits = scale_limits(rgb.shape, hfov_deg, ctx.grid.gsd_m, ctx.altitude_range_m, config.frame)
    scale = clamp_scale(guess.scale, limits)
    if scale is None or not math.isfinite(guess.heading_deg):
        return None
    return replace(guess, scale=scale)


def placed_guess(ctx: RegionContext, rgb: np.ndarray, guess: PoseGuess, like: Hypothesis,
                 config: EngineConfig) -> Placement | None:
    """The keypoint guess verified densely within `keypoint_radius_px` of where it puts the frame."""
    hyp = Hypothesis(north_up(rgb, guess.heading_deg, guess.scale, cfg=config.frame), guess.heading_deg, guess.scale,
                     like.heading_known, like.scale_known)
    return place(ctx, hyp, template_of(hyp, config), guess.cx, guess.cy, config.oneshot.keypoint_radius_px, config)


def fix_from(
    ctx: RegionContext,
    best: Placement | None,
    placements: list[Placement],
    candidates: list[Candidate],
    timing: dict[str, float],
    config: EngineConfig,
) -> Fix:
    """Turn the best placement into a Fix with status, confidence and uncertainty."""
    conf, f = config.oneshot, config.fix
    region = ctx.region
    crs = ctx.crs_name
    if best is None or not conf.accepts(best.peak):
        return Fix("no_match", region.id, crs, candidates=candidates, timing_ms=timing,
                   score=best.peak.score if best else 0.0)
    gsd = ctx.grid.gsd_m
    x, y, lat, lon = ctx.px_to_world(best.cx, best.cy)
    far = max(f.rival_min_px, best.side / f.rival_side_divisor)
    # the lead over rivals in evidence: a rival at another scale (no altitude sent) is weighed by its own size
    rivals = [evidence(p, config) for p in placements if math.hypot(p.cx - best.cx, p.cy - best.cy) > far]
    own = evidence(best, config)
    second = max([weighed_score(best.peak.second, best.side, best.hypothesis.scale_known, config), *rivals])
    distinct = (own - second) / max(own, 1e-6)
    confidence = _confidence(best.peak.score, best.peak.psr, distinct, f)
    status: FixStatus = "ok" if distinct >= 1.0 - conf.ambiguous_ratio else "ambiguous"
    # radius expected to hold the truth: grows with the peak's width and shrinks with its lead over rivals;
    # scale measured on cross-year NAIP one-shots (of fixes with confidence >= 0.9, all within it)
    spread = f.uncertainty_base_px + best.peak.width_px * f.uncertainty_per_width
    lead = 1.0 + f.uncertainty_lead_gain * max(0.0, f.uncertainty_lead_knee - distinct)
    uncertainty = f.uncertainty_scale * gsd * spread * lead
    return Fix(
        status, region.id, crs, lat=lat, lon=lon, x=x, y=y, confidence=confidence,
        uncertainty_m=float(uncertainty),
        heading_deg=float((best.hypothesis.heading_deg + ctx.convergence_deg(x, y)) % 360.0),  # grid -> true north
        score=float(best.peak.score), candidates=candidates, timing_ms=timing, method="orientation",
    )


def _confidence(score: float, psr: float, distinct: float, f: FixConfig) -> float:
    """0..1 from the peak's height (or, for low-texture imagery, its sharpness) and its lead over rivals."""
    height = 1.0 / (1.0 + math.exp(-(score - f.score_mid) / f.score_width))
    sharpness = 1.0 / (1.0 + math.exp(-(psr - f.psr_mid) / f.psr_width))
    lead = 1.0 / (1.0 + math.exp(-(distinct - f.lead_mid) / f.lead_width))
    return float(max(height, sharpness) * lead)
