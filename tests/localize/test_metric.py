"""Metric registration on a real map: known transforms recovered to sub-pixel, evidence-based refusal."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from support import NAIP_2012

from app.localize.config import DEFAULT
from app.localize.features import FrameFeatures, MapFeatures, extract_map_features, frame_features, load_levels, save_levels
from app.localize.metric import _polish, apply, fit, guided_matches, similarity_matrix

CFG = DEFAULT.metric


@pytest.fixture(scope="module")
def naip() -> tuple[MapFeatures, np.ndarray]:
    """Map features of the bundled 2012 NAIP tile (5 m/px, real imagery) and its RGB pixels."""
    import rasterio

    with rasterio.open(NAIP_2012) as ds:
        rgb = np.ascontiguousarray(np.moveaxis(ds.read([1, 2, 3]), 0, -1))
    return extract_map_features(NAIP_2012), rgb


def _frame(rgb: np.ndarray, to_map: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The frame whose pixel (u, v) shows map pixel to_map @ (u, v, 1) (map pixels in corner convention)."""
    corner_to_cv = np.array([[1.0, 0, -0.5], [0, 1.0, -0.5], [0, 0, 1.0]])  # map corner coords -> OpenCV pixels
    m = corner_to_cv @ to_map
    return cv2.warpPerspective(rgb, m, size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REFLECT)


def _saved_and_loaded(level: MapFeatures, tmp_path: Path) -> MapFeatures:
    """One level written by `save_levels` and read back by `load_levels`."""
    path = tmp_path / "g1.features.npz"
    save_levels([level], path)
    (loaded,) = load_levels(path)
    return loaded


def _corner_error(found: np.ndarray, truth: np.ndarray, size: tuple[int, int]) -> float:
    w, h = size
    pts = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1], [(w - 1) / 2, (h - 1) / 2]], np.float64)
    return float(np.max(np.hypot(*(apply(found, pts) - apply(truth, pts)).T)))


@pytest.mark.parametrize("heading, scale", [(0.0, 1.0), (37.0, 0.8), (200.0, 1.25)])
def test_a_known_similarity_is_recovered_to_sub_pixel(naip: tuple[MapFeatures, np.ndarray], heading: float,
                                                      scale: float) -> None:
    features, rgb = naip
    size = (320, 240)
    centre = ((size[0] - 1) / 2, (size[1] - 1) / 2)
    truth = similarity_matrix(centre, heading, scale, (470.3, 361.7))
    frame = frame_features(_frame(rgb, truth, size))
    coarse = similarity_matrix(centre, heading + 4.0, scale * 1.04, (470.3 + 6.0, 361.7 - 5.0))
    result = fit(frame, features, coarse, 4.0, CFG)
    assert result is not None and result.inliers >= 30
    assert _corner_error(result.matrix, truth, size) < 0.5  # map pixels, over the whole frame
    assert math.hypot(result.cx - 470.3, result.cy - 361.7) < 0.3
    assert abs((result.heading_deg - heading + 180) % 360 - 180) < 0.2 and abs(result.scale / scale - 1) < 0.003


def test_a_known_homography_is_recovered_to_sub_pixel(naip: tuple[MapFeatures, np.ndarray]) -> None:
    features, rgb = naip
    size = (320, 240)
    centre = ((size[0] - 1) / 2, (size[1] - 1) / 2)
    tilt = np.array([[1.0, 0.02, 0], [0.01, 1.0, 0], [6e-4, -4e-4, 1.0]])  # a tilted camera's keystone
    truth = similarity_matrix(centre, 20.0, 1.1, (430.0, 380.0)) @ np.linalg.inv(
        np.array([[1, 0, -centre[0]], [0, 1, -centre[1]], [0, 0, 1]])) @ tilt @ np.array(
        [[1, 0, -centre[0]], [0, 1, -centre[1]], [0, 0, 1]])
    truth /= truth[2, 2]
    frame = frame_features(_frame(rgb, truth, size))
    coarse = similarity_matrix(centre, 22.0, 1.1, (433.0, 377.0))
    result = fit(frame, features, coarse, 4.0, CFG)
    assert result is not None and result.model == "homography"
    assert _corner_error(result.matrix, truth, size) < 0.6
    # a similarity cannot explain the keystone: its residuals refuse it, or it is far worse at the corners
    similarity_only = fit(frame, features, coarse, 4.0, replace(CFG, homography_min_inliers=10**6))
    assert similarity_only is None or (
        _corner_error(similarity_only.matrix, truth, size) > 2 * _corner_error(result.matrix, truth, size))


def test_a_same_source_frame_registers_within_a_third_of_a_pixel(naip: tuple[MapFeatures, np.ndarray]) -> None:
    """A frame cut from the map at its own resolution (north up) lands within 0.3 px of where it was cut."""
    features, rgb = naip
    size = (256, 192)
    centre = ((size[0] - 1) / 2, (size[1] - 1) / 2)
    errors = []
    for cx, cy in ((300.25, 250.5), (600.75, 420.0), (200.0, 500.4)):
        truth = similarity_matrix(centre, 0.0, 1.0, (cx, cy))
        result = fit(frame_features(_frame(rgb, truth, size)), features,
                     similarity_matrix(centre, 0.0, 1.0, (cx + 3, cy + 2)), 3.0, CFG)
        assert result is not None
        errors.append(math.hypot(result.cx - cx, result.cy - cy))
    assert max(errors) <= 0.3


def test_no_fit_without_evidence(naip: tuple[MapFeatures, np.ndarray]) -> None:
    """A textureless frame, a frame from elsewhere, and a coarse placement far off all give no fit."""
    features, rgb = naip
    size = (256, 192)
    centre = ((size[0] - 1) / 2, (size[1] - 1) / 2)
    flat = np.full((size[1], size[0], 3), 120, np.uint8)
    assert fit(frame_features(flat), features, similarity_matrix(centre, 0, 1, (400, 300)), 3.0, CFG) is None
    truth = similarity_matrix(centre, 0.0, 1.0, (300.0, 250.0))
    frame = frame_features(_frame(rgb, truth, size))
    assert fit(frame, features, similarity_matrix(centre, 0.0, 1.0, (700.0, 500.0)), 3.0, CFG) is None
    noise = np.random.default_rng(0).integers(0, 255, (size[1], size[0], 3), dtype=np.uint8)
    assert fit(frame_features(noise), features, similarity_matrix(centre, 0, 1, (400, 300)), 3.0, CFG) is None


def test_levels_round_trip_and_window_queries(naip: tuple[MapFeatures, np.ndarray], tmp_path: Path) -> None:
    features, _ = naip
    path = tmp_path / "g1.features.npz"
    save_levels([features, features], path)
    (a, b) = load_levels(path)
    assert len(a) == len(features) > 1000 and a.transform == features.transform
    np.testing.assert_array_equal(b.descriptors, features.descriptors)
    idx = a.inside(100, 150, 300, 260)
    pts = a.points[idx]
    brute = np.flatnonzero((a.points[:, 0] >= 100) & (a.points[:, 0] < 300) & (a.points[:, 1] >= 150)
                           & (a.points[:, 1] < 260))
    assert sorted(idx.tolist()) == brute.tolist() and len(pts) > 20


def test_frame_features_of_a_large_frame_are_in_its_own_pixels() -> None:
    big = cv2.resize(cv2.imread(str(NAIP_2012))[:400, :600], (1800, 1200))
    small = frame_features(big[:, :, ::-1].copy())
    assert isinstance(small, FrameFeatures) and small.width == 1800 and small.height == 1200
    assert small.points[:, 0].max() > 1500 and len(small.points) > 100


def test_loaded_levels_are_memory_mapped_and_query_like_the_originals(
    naip: tuple[MapFeatures, np.ndarray], tmp_path: Path
) -> None:
    features, _ = naip
    loaded = _saved_and_loaded(features, tmp_path)
    assert isinstance(loaded.points, np.memmap) and isinstance(loaded.descriptors, np.memmap)
    np.testing.assert_array_equal(np.asarray(loaded.points), features.points)
    rng = np.random.default_rng(3)
    for _ in range(20):
        x0, y0 = rng.uniform(-50, features.width, 2)
        x1, y1 = x0 + rng.uniform(1, 400), y0 + rng.uniform(1, 400)
        np.testing.assert_array_equal(loaded.inside(x0, y0, x1, y1), features.inside(x0, y0, x1, y1))
    idx = loaded.inside(0, 0, features.width, features.height)
    assert len(idx) == len(features)
    np.testing.assert_array_equal(loaded.descriptors[idx[:50]], features.descriptors[idx[:50]])


def test_levels_out_of_bucket_order_are_sorted_on_load(naip: tuple[MapFeatures, np.ndarray], tmp_path: Path) -> None:
    features, _ = naip
    shuffled = MapFeatures(features.points, features.descriptors, features.transform, features.width,
                           features.height, features.bucket_px)
    order = np.random.default_rng(5).permutation(len(features))
    shuffled.points, shuffled.descriptors = features.points[order], features.descriptors[order]
    loaded = _saved_and_loaded(shuffled, tmp_path)
    assert not isinstance(loaded.points, np.memmap)  # sorted in memory instead
    mine = loaded.points[loaded.inside(100, 150, 300, 260)]
    theirs = features.points[features.inside(100, 150, 300, 260)]
    assert len(mine) == len(theirs) > 20
    np.testing.assert_array_equal(np.unique(mine, axis=0), np.unique(theirs, axis=0))


def test_the_bucket_index_of_a_mapped_level_is_read_in_chunks_alike(
    naip: tuple[MapFeatures, np.ndarray], tmp_path: Path
) -> None:
    from app.localize.features import _bucket_index

    features, _ = naip
    loaded = _saved_and_loaded(features, tmp_path)
    whole = _bucket_index(np.asarray(features.points), features.bucket_px)
    chunked = _bucket_index(loaded.points, features.bucket_px, chunk=97)
    assert whole[:2] == chunked[:2] and whole[2] is not None and chunked[2] is not None
    np.testing.assert_array_equal(whole[2], chunked[2])
    assert int(chunked[2][-1]) == len(features)


def test_one_frame_keypoint_per_map_keypoint(naip: tuple[MapFeatures, np.ndarray]) -> None:
    """SIFT gives one corner several keypoints (one per orientation): copies of a frame keypoint all find the
    same map keypoint, and only the closest descriptor keeps the match (else they fit any model exactly)."""
    features, rgb = naip
    size = (256, 192)
    centre = ((size[0] - 1) / 2, (size[1] - 1) / 2)
    truth = similarity_matrix(centre, 0.0, 1.0, (420.0, 330.0))
    frame = frame_features(_frame(rgb, truth, size))
    copies = FrameFeatures(np.concatenate([frame.points] * 3), np.concatenate([frame.descriptors] * 3),
                           frame.width, frame.height)
    unique = replace(CFG, unique_matches=True)
    src, dst = guided_matches(copies, features, truth, 12.0, unique)
    once, _ = guided_matches(frame, features, truth, 12.0, unique)
    assert len(guided_matches(copies, features, truth, 12.0, CFG)[0]) > 2 * len(once)  # without: every copy matches
    assert len(src) > 20
    locations, used = np.unique(dst, axis=0, return_counts=True)
    on_map = {tuple(p): n for p, n in zip(*np.unique(features.points.astype(np.float64), axis=0, return_counts=True),
                                           strict=True)}
    assert all(n <= on_map[tuple(p)] for p, n in zip(locations, used, strict=True))  # no map keypoint twice
    assert len(src) <= len(once) * 1.05  # the copies add nothing


def test_the_polish_follows_the_residual_spread_of_real_imagery(naip: tuple[MapFeatures, np.ndarray]) -> None:
    """Matches scattered by 1 px (lens, relief, an orthophoto's seams) keep most of their inliers through the
    polish: a fixed 1 px polish would drop about 40 % of them and, with them, the fit."""
    features, rgb = naip
    size = (320, 240)
    centre = ((size[0] - 1) / 2, (size[1] - 1) / 2)
    truth = similarity_matrix(centre, 25.0, 1.0, (470.0, 360.0))
    frame = frame_features(_frame(rgb, truth, size))
    jitter = np.random.default_rng(4).normal(0.0, 1.0, frame.points.shape).astype(np.float32)
    noisy = FrameFeatures(frame.points + jitter, frame.descriptors, frame.width, frame.height)
    coarse = similarity_matrix(centre, 27.0, 1.02, (474.0, 357.0))
    adaptive = fit(noisy, features, coarse, 4.0, replace(CFG, polish_sigmas=2.5))
    fixed = fit(noisy, features, coarse, 4.0, CFG)  # polish_sigmas 0: the fixed floor
    assert adaptive is not None and math.hypot(adaptive.cx - 470.0, adaptive.cy - 360.0) < 0.5
    assert fixed is None or adaptive.inliers >= 1.3 * fixed.inliers


def test_the_polish_keeps_the_robust_fit_when_its_inliers_sit_on_one_frame_point() -> None:
    """SIFT describes a keypoint at several orientations: when only such copies of one frame point lie within
    the polish threshold, no similarity is defined by them (a stream's frame failed with a division by zero)."""
    truth = similarity_matrix((64.0, 48.0), 30.0, 0.5, (500.0, 400.0))
    rng = np.random.default_rng(4)
    spread = rng.uniform(0, 128, (20, 2))
    src = np.vstack([np.full((8, 2), 10.0), spread])  # eight copies of one frame point ...
    dst = np.vstack([apply(truth, src[:8]), apply(truth, spread) + rng.uniform(40, 80, (20, 2))])  # ... the rest far off
    matrix, inlier = _polish("similarity", truth, src, dst, 2.0)
    assert np.allclose(matrix, truth)
    assert inlier.sum() == 8
