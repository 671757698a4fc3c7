"""The whole-map keypoint guess of a frame's similarity, and its runner-up over repeated structure."""

from __future__ import annotations

import numpy as np
import pytest
from affine import Affine
from support import NAIP_2012, naip_rgb

from app.localize.config import DEFAULT
from app.localize.keypoints import MapKeypoints
from app.sim.flight import Camera, render_frame
from app.sim.route import Pose

GSD = 5.0
PATCH = 260  # px, the repeated square
A, B = (40, 120), (600, 120)  # its top-left corners (col, row): the original and a near copy
TRANSFORM = Affine(GSD, 0, 500_000.0, 0, -GSD, 5_200_000.0)
CAMERA = Camera(width_px=400, hfov_deg=60.0)
ALTITUDE = 1000.0  # a footprint of 1.15 km, inside the 1.3 km patch


def _map(copy_noise: float) -> np.ndarray:
    """Real NAIP imagery with patch A copied over B, plus noise of `copy_noise` grey levels on the copy."""
    rgb = naip_rgb((0, 100, 934, 500), NAIP_2012).astype(np.float64)
    (ac, ar), (bc, br) = A, B
    noise = np.random.default_rng(1).normal(0.0, copy_noise, (3, PATCH, PATCH))
    rgb[:, br:br + PATCH, bc:bc + PATCH] = rgb[:, ar:ar + PATCH, ac:ac + PATCH] + noise
    return np.ascontiguousarray(np.clip(rgb, 0, 255).astype(np.uint8).transpose(1, 2, 0))


def _frame(rgb: np.ndarray, col: float, row: float) -> np.ndarray:
    pose = Pose(0.0, TRANSFORM.c + col * GSD, TRANSFORM.f - row * GSD, ALTITUDE, 20.0)
    return render_frame(rgb, TRANSFORM, pose, CAMERA, np.random.default_rng(3))


@pytest.mark.parametrize("copy_noise", [1.0, 2.0])
def test_a_near_copy_shows_as_a_strong_runner_up(copy_noise: float) -> None:
    """A frame over the original of a near copy: the best similarity is right, and the other matches agree on a
    second one at the copy with more than `keypoint_rival_share` of its inliers (the one-shot then does not take
    the keypoints' word for the place). Over ground seen once the runner-up is nothing."""
    rgb = _map(copy_noise)
    index = MapKeypoints(rgb, DEFAULT.keypoints)
    share = DEFAULT.oneshot.keypoint_rival_share
    twin = index.guess(_frame(rgb, A[0] + PATCH / 2, A[1] + PATCH / 2))
    assert twin is not None and abs(twin.cx - (A[0] + PATCH / 2)) < 3 and abs(twin.cy - (A[1] + PATCH / 2)) < 3
    assert twin.rival_inliers > share * twin.inliers
    lone = index.guess(_frame(rgb, 450, 330))
    assert lone is not None and abs(lone.cx - 450) < 3 and abs(lone.cy - 330) < 3
    assert lone.inliers >= 40 and lone.rival_inliers <= share * lone.inliers
    assert abs((lone.heading_deg - 20.0 + 180) % 360 - 180) < 1.0


def test_an_exact_copy_gives_no_guess() -> None:
    """Two identical patches: every keypoint has two equally good matches, which Lowe's ratio test refuses."""
    rgb = _map(0.0)
    assert MapKeypoints(rgb, DEFAULT.keypoints).guess(_frame(rgb, A[0] + PATCH / 2, A[1] + PATCH / 2)) is None
