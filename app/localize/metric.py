"""Metric registration: a frame's keypoints against the map's, around a coarse placement.

The coarse placement (dense orientation registration, or the track's prediction) says where each
frame keypoint should land on the map within a gate; only map keypoints inside that gate are candidate
matches (guided matching), so repeated structures elsewhere cannot confuse it. A robust fit (a
similarity, or a homography where the inliers support one) then gives the frame's pose at the map's
registration resolution, with a covariance from the inliers' residuals. The fit is kept only when its
own evidence holds: enough inliers, a fair share of the matches, spread over the frame, small residuals,
and a pose close to the coarse one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from app.localize.config import MetricConfig
from app.localize.features import FrameFeatures, MapFeatures, root_sift

Model = Literal["similarity", "homography"]


@dataclass(frozen=True)
class MetricFit:
    """A frame-to-map fit in registration pixels (corner convention) from frame pixels (OpenCV convention)."""

    model: Model
    matrix: np.ndarray  # 3 x 3
    cx: float  # the frame centre on the map, registration px
    cy: float
    heading_deg: float  # bearing the frame's top edge faces (map grid north = up)
    scale: float  # registration px per frame px
    inliers: int
    matches: int
    spread: float  # share of the frame covered by the inliers' convex hull
    residual_px: float  # inlier RMS residual, registration px
    cov_px: np.ndarray  # 2 x 2 covariance of (cx, cy), registration px^2
    all_src: np.ndarray  # every gated match, frame px (n x 2; the camera pose picks its own inliers) ...
    all_dst: np.ndarray  # ... and registration px (n x 2)


def similarity_matrix(centre: tuple[float, float], heading_deg: float, scale: float,
                      target: tuple[float, float]) -> np.ndarray:
    """3 x 3 frame px -> map px: rotate by the heading about the frame `centre`, scale, put it at `target`."""
    m = cv2.getRotationMatrix2D(centre, -heading_deg, scale)
    m[0, 2] += target[0] - centre[0]
    m[1, 2] += target[1] - centre[1]
    return np.vstack([m, [0.0, 0.0, 1.0]])


def apply(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (n x 2) through a 3 x 3 matrix."""
    ph = np.hstack([points.astype(np.float64), np.ones((len(points), 1))]) @ matrix.T
    return ph[:, :2] / ph[:, 2:3]


def guided_matches(
    frame: FrameFeatures, features: MapFeatures, coarse: np.ndarray, gate_px: float, cfg: MetricConfig
) -> tuple[np.ndarray, np.ndarray]:
    """(frame points, map points) of matches whose map keypoint lies within `gate_px` of where the
    coarse placement puts the frame keypoint, passing the ratio test among those candidates."""
    if len(frame.points) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2))
    predicted = apply(coarse, frame.points)
    x0, y0 = predicted.min(axis=0) - gate_px
    x1, y1 = predicted.max(axis=0) + gate_px
    idx = features.inside(x0, y0, x1, y1)
    if len(idx) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2))
    map_pts = features.points[idx].astype(np.float64)
    # hash the map keypoints into cells of the gate's size; a frame keypoint's candidates lie in the 3 x 3 cells
    cell = (np.floor((map_pts - (x0, y0)) / gate_px)).astype(np.int64)
    cols = int(cell[:, 0].max()) + 3
    keys = (cell[:, 1] + 1) * cols + (cell[:, 0] + 1)
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    fcell = np.floor((predicted - (x0, y0)) / gate_px).astype(np.int64)
    spans = []
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            k = (fcell[:, 1] + 1 + dy) * cols + (fcell[:, 0] + 1 + dx)
            lo, hi = np.searchsorted(sorted_keys, k, "left"), np.searchsorted(sorted_keys, k, "right")
            spans.append((lo, hi - lo))
    if sum(int(counts.sum()) for _, counts in spans) > cfg.max_pairs:
        return np.zeros((0, 2)), np.zeros((0, 2))  # bounded work whatever the map's keypoint density
    queries, candidates = [], []
    for lo, counts in spans:
        q = np.repeat(np.arange(len(lo)), counts)
        starts = np.repeat(lo - np.cumsum(counts) + counts, counts)
        queries.append(q)
        candidates.append(order[np.arange(len(q)) + starts])
    q = np.concatenate(queries)
    c = np.concatenate(candidates)
    near = np.hypot(*(map_pts[c] - predicted[q]).T) <= gate_px
    q, c = q[near], c[near]
    if len(q) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2))
    # each map keypoint described once however many frame keypoints it is a candidate for
    unique_c, which = np.unique(c, return_inverse=True)
    md = root_sift(features.descriptors[idx[unique_c]])
    dot = np.einsum("ij,ij->i", frame.descriptors[q], md[which])
    dist = np.sqrt(np.maximum(0.0, 2.0 - 2.0 * dot))  # RootSIFT vectors have unit L2 norm
    by_query = np.lexsort((dist, q))
    q, c, dist = q[by_query], c[by_query], dist[by_query]
    first = np.r_[True, q[1:] != q[:-1]]
    starts = np.flatnonzero(first)
    best = dist[starts]
    has_second = np.r_[starts[1:], len(q)] - starts > 1
    second = np.where(has_second, dist[np.minimum(starts + 1, len(q) - 1)], np.inf)
    keep = best < cfg.ratio * second
    chosen = starts[keep]
    if cfg.unique_matches:
        # one frame keypoint per map keypoint (the closest descriptor): SIFT gives a corner several keypoints (one
        # per dominant orientation), which would otherwise all match one map keypoint and fit any model exactly
        chosen = chosen[np.argsort(dist[chosen], kind="stable")]
        _, first_of_map = np.unique(c[chosen], return_index=True)
        chosen = chosen[np.sort(first_of_map)]
    return frame.points[q[chosen]].astype(np.float64), map_pts[c[chosen]]


def fit(
    frame: FrameFeatures, features: MapFeatures, coarse: np.ndarray, sigma_px: float, cfg: MetricConfig
) -> MetricFit | None:
    """The metric pose of the frame near the `coarse` 3 x 3 frame -> registration px matrix, or None
    when the keypoints do not support one. `sigma_px`: 1-sigma error of the coarse centre."""
    w, h = frame.width, frame.height
    coarse_scale = math.sqrt(abs(np.linalg.det(coarse[:2, :2])))
    footprint = coarse_scale * max(w, h)
    gate = max(cfg.gate_min_px, cfg.gate_frame_fraction * footprint, cfg.gate_sigmas * sigma_px)
    if gate > max(cfg.gate_min_px, cfg.gate_max_frame_fraction * footprint):
        return None  # the coarse placement is too loose to guide the matching
    src, dst = guided_matches(frame, features, coarse, gate, cfg)
    if len(src) < cfg.min_inliers:
        return None
    threshold = max(cfg.ransac_px, cfg.ransac_frame_px * coarse_scale)
    sim, sim_mask = cv2.estimateAffinePartial2D(
        src.astype(np.float32), dst.astype(np.float32), method=cv2.RANSAC, ransacReprojThreshold=threshold,
        maxIters=cfg.ransac_iterations, confidence=cfg.ransac_confidence, refineIters=10)
    if sim is None or sim_mask is None:
        return None
    model: Model = "similarity"
    matrix = np.vstack([sim, [0.0, 0.0, 1.0]])
    inlier = sim_mask.ravel().astype(bool)
    if inlier.sum() >= cfg.homography_min_inliers:
        hom, hom_mask = cv2.findHomography(src, dst, cv2.USAC_MAGSAC, threshold,
                                           maxIters=cfg.ransac_iterations, confidence=cfg.ransac_confidence)
        if hom is not None and hom_mask is not None and _plausible_homography(hom, w, h, matrix):
            h_in = hom_mask.ravel().astype(bool)
            if h_in.sum() >= cfg.homography_gain * inlier.sum():
                model, matrix, inlier = "homography", hom / hom[2, 2], h_in
    if inlier.sum() < cfg.min_inlier_ratio * len(src):
        return None  # most matches disagree with the best fit: not one consistent place
    # the polish keeps matches within a few sigmas of the robust fit's own residual spread (median of the 2-D
    # residual = 1.1774 sigma), never tighter than the floor nor looser than the robust threshold: real frames
    # (lens, relief, an orthophoto's seams) scatter more than a rendered one
    spread_px = float(np.median(np.hypot(*(apply(matrix, src[inlier]) - dst[inlier]).T))) / 1.1774
    polish = min(threshold, max(cfg.polish_px, cfg.polish_frame_px * coarse_scale, cfg.polish_sigmas * spread_px))
    matrix, inlier = _polish(model, matrix, src, dst, polish)
    n = int(inlier.sum())
    if n < cfg.min_inliers:
        return None
    residual = np.hypot(*(apply(matrix, src[inlier]) - dst[inlier]).T)
    rms = float(np.sqrt(np.mean(residual**2)))
    spread = _hull_share(src[inlier], w, h)
    if rms > max(cfg.max_residual_px, cfg.max_residual_frame_px * coarse_scale) or spread < cfg.min_spread:
        return None
    centre_f = ((w - 1) / 2.0, (h - 1) / 2.0)
    cx, cy = apply(matrix, np.array([centre_f]))[0]
    local = _local_similarity(matrix, centre_f)
    scale = math.hypot(local[0, 0], local[1, 0])
    heading = math.degrees(math.atan2(local[1, 0], local[0, 0])) % 360.0
    coarse_local = _local_similarity(coarse, centre_f)
    coarse_heading = math.degrees(math.atan2(coarse_local[1, 0], coarse_local[0, 0]))
    turn = abs((heading - coarse_heading + 180.0) % 360.0 - 180.0)
    if not (1.0 / cfg.max_scale_change <= scale / coarse_scale <= cfg.max_scale_change) \
            or turn > cfg.max_heading_change_deg:
        return None
    cov = _centre_covariance(src[inlier], residual, centre_f)
    return MetricFit(model, matrix, float(cx), float(cy), heading, scale, n, len(src), spread, rms, cov, src, dst)


def _polish(model: Model, matrix: np.ndarray, src: np.ndarray, dst: np.ndarray,
            threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares refits on the matches within `threshold` of the robust fit (twice: the inlier set
    settles); returns the matrix and its inlier mask."""
    for _ in range(2):
        inlier = np.hypot(*(apply(matrix, src) - dst).T) <= threshold
        if inlier.sum() < 6:
            break
        if model == "similarity":
            refit_sim = _similarity_lsq(src[inlier], dst[inlier])
            if refit_sim is None:
                break  # the inliers sit on one frame point (a keypoint described at several orientations)
            matrix = refit_sim
        else:
            refit, _ = cv2.findHomography(src[inlier], dst[inlier], 0)
            if refit is None:
                break
            matrix = refit / refit[2, 2]
    return matrix, np.hypot(*(apply(matrix, src) - dst).T) <= threshold


def _similarity_lsq(src: np.ndarray, dst: np.ndarray) -> np.ndarray | None:
    """The least-squares similarity from src to dst (closed form, as 3 x 3); None when the src points coincide
    (no rotation or scale is defined)."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    norm = float(np.sum(a * a))
    if norm <= 1e-9 * len(src):
        return None
    c = float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])) / norm
    d = float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])) / norm
    rot = np.array([[c, -d], [d, c]])
    t = md - rot @ ms
    return np.array([[c, -d, t[0]], [d, c, t[1]], [0.0, 0.0, 1.0]])


def _local_similarity(matrix: np.ndarray, at: tuple[float, float]) -> np.ndarray:
    """The 2 x 2 Jacobian of the map at a frame point (for a similarity, its linear part)."""
    x, y = at
    denom = matrix[2, 0] * x + matrix[2, 1] * y + matrix[2, 2]
    u = matrix[0, 0] * x + matrix[0, 1] * y + matrix[0, 2]
    v = matrix[1, 0] * x + matrix[1, 1] * y + matrix[1, 2]
    j = np.array([[matrix[0, 0], matrix[0, 1]], [matrix[1, 0], matrix[1, 1]]]) / denom
    j -= np.outer([u, v], [matrix[2, 0], matrix[2, 1]]) / denom**2
    return j


def _plausible_homography(hom: np.ndarray, w: int, h: int, similarity: np.ndarray) -> bool:
    """A homography that keeps the frame convex and near the similarity (no fold, no runaway perspective)."""
    corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float64)
    ph = np.hstack([corners, np.ones((4, 1))]) @ hom.T
    if np.any(ph[:, 2] <= 0):
        return False
    warped = ph[:, :2] / ph[:, 2:3]
    edges = [warped[(i + 1) % 4] - warped[i] for i in range(4)]
    cross = [edges[i][0] * edges[(i + 1) % 4][1] - edges[i][1] * edges[(i + 1) % 4][0] for i in range(4)]
    if not (all(c > 0 for c in cross) or all(c < 0 for c in cross)):
        return False
    ref = apply(similarity, corners)
    side = math.sqrt(abs(np.linalg.det(similarity[:2, :2]))) * max(w, h)
    return float(np.max(np.hypot(*(warped - ref).T))) <= 0.5 * side


def _hull_share(points: np.ndarray, w: int, h: int) -> float:
    """Area of the points' convex hull over the frame's area."""
    if len(points) < 3:
        return 0.0
    hull = cv2.convexHull(points.astype(np.float32))
    return float(cv2.contourArea(hull)) / float(w * h)


def _centre_covariance(src: np.ndarray, residual: np.ndarray, centre: tuple[float, float]) -> np.ndarray:
    """Covariance (registration px^2) of where a least-squares similarity puts the frame centre,
    given the inlier positions and residuals (a conservative stand-in for the homography too)."""
    n = len(src)
    p = src - np.asarray(centre)
    jac = np.zeros((2 * n, 4))
    jac[0::2] = np.column_stack([p[:, 0], -p[:, 1], np.ones(n), np.zeros(n)])
    jac[1::2] = np.column_stack([p[:, 1], p[:, 0], np.zeros(n), np.ones(n)])
    sigma2 = float(np.sum(residual**2)) / max(1, 2 * n - 4)
    cov_params = sigma2 * np.linalg.pinv(jac.T @ jac)
    return cov_params[2:, 2:]  # at the centre, the position is the translation itself
