"""The tilted camera: its geometry, rectification, and the pose recovered from the metric fit alone."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import rasterio
from affine import Affine

from app.config import REPO_DIR
from app.geo.attitude import (
    Attitude,
    angles_of,
    attitude_problem,
    camera_matrix,
    camera_rotation,
    camera_rotations,
    ground_point,
    ground_to_image,
    image_centre_offset_m,
    rectification,
)
from app.localize.config import DEFAULT
from app.localize.features import MapFeatures, extract_map_features, frame_features
from app.localize.metric import fit, similarity_matrix
from app.localize.pose import CameraPose, _jacobian, _residuals, camera_pose, undistort
from app.localize.tilt import TiltTrack
from app.localize.view import frame_view, fused_with_view, pose_estimate

GSD = 0.2  # the NAIP crop's pixels, labelled as a 0.2 m/px map (the geometry only sees pixels)
ORIGIN = (500000.0, 5000000.0)
W, H, HFOV = 512, 384, 60.0


@pytest.fixture(scope="module")
def hires(tmp_path_factory: pytest.TempPathFactory) -> tuple[np.ndarray, Affine, MapFeatures]:
    """A real NAIP image (934 x 723 px) georeferenced at 0.2 m/px, and its map features."""
    with rasterio.open(REPO_DIR / "data" / "naip" / "m_4709963_se_14_1_20120731.tif") as ds:
        rgb = np.ascontiguousarray(ds.read([1, 2, 3]).transpose(1, 2, 0))
    transform = Affine(GSD, 0.0, ORIGIN[0], 0.0, -GSD, ORIGIN[1])
    path = Path(tmp_path_factory.mktemp("hires")) / "map.tif"
    with rasterio.open(path, "w", driver="GTiff", width=rgb.shape[1], height=rgb.shape[0], count=3, dtype="uint8",
                       crs="EPSG:32633", transform=transform) as out:
        out.write(rgb.transpose(2, 0, 1))
    return rgb, transform, extract_map_features(path)


def _render(rgb: np.ndarray, transform: Affine, centre: np.ndarray, heading: float, attitude: Attitude) -> np.ndarray:
    """The frame a pinhole camera at world point `centre` with this attitude sees of the map."""
    k = camera_matrix(W, H, HFOV)
    to_image = ground_to_image(k, camera_rotation(heading, attitude.pitch_deg, attitude.roll_deg), centre)
    # map pixel centres (x + 0.5, y + 0.5 corner convention) -> world -> frame
    px_to_world = np.array([[transform.a, 0.0, transform.c + 0.5 * transform.a],
                            [0.0, transform.e, transform.f + 0.5 * transform.e], [0.0, 0.0, 1.0]])
    warp = to_image @ px_to_world
    return cv2.warpPerspective(rgb, warp, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def test_the_rotation_and_its_angles_invert_each_other() -> None:
    for heading, pitch, roll in ((0.0, 0.0, 0.0), (37.0, 12.0, -7.0), (300.0, -20.0, 25.0)):
        h, p, r = angles_of(camera_rotation(heading, pitch, roll))
        assert (h - heading + 180) % 360 - 180 == pytest.approx(0.0, abs=1e-9)
        assert (p, r) == pytest.approx((pitch, roll), abs=1e-9)


def test_rotations_of_many_attitudes_are_each_attitudes_rotation() -> None:
    rng = np.random.default_rng(5)
    angles = rng.uniform((-180.0, -30.0, -30.0), (360.0, 30.0, 30.0), (20, 3))
    many = camera_rotations(angles[:, 0], angles[:, 1], angles[:, 2])
    for (heading, pitch, roll), rotation in zip(angles, many, strict=True):
        np.testing.assert_allclose(rotation, camera_rotation(heading, pitch, roll), atol=1e-12)


def test_the_pose_jacobian_is_each_parameters_central_difference() -> None:
    rng = np.random.default_rng(6)
    k = camera_matrix(W, H, HFOV)
    ground = rng.uniform(-40.0, 40.0, (60, 2))
    params = np.array([1.5, -2.0, 33.0, 1.0, -2.0, 90.0, -0.02])
    src = rng.uniform(0.0, (W, H), (60, 2))
    jac = _jacobian(params, src, ground, k, (W, H))
    assert jac.shape == (120, 7)
    for i, h in enumerate((1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-5)):
        step = np.zeros(7)
        step[i] = h
        column = (_residuals(params + step, src, ground, k, (W, H)) - _residuals(params - step, src, ground, k, (W, H)))
        np.testing.assert_allclose(jac[:, i], column / (2 * h), rtol=1e-7, atol=1e-7)
    # and the residuals themselves: observations (undistorted) minus the pinhole projection of the ground
    rotation = camera_rotation(33.0, -2.0, 1.5).T
    cam = (np.column_stack([ground, np.zeros(60)]) - (1.0, -2.0, 90.0)) @ rotation.T @ k.T
    want = undistort(src, -0.02, W, H) - cam[:, :2] / cam[:, 2:3]
    np.testing.assert_allclose(_residuals(params, src, ground, k, (W, H)), want.ravel(), atol=1e-9)


def test_pitch_looks_ahead_and_roll_looks_left() -> None:
    east, north = image_centre_offset_m(100.0, 0.0, Attitude(0.0, 10.0))
    assert (east, north) == pytest.approx((0.0, 100.0 * math.tan(math.radians(10.0))))
    east, north = image_centre_offset_m(100.0, 90.0, Attitude(10.0, 0.0))  # facing east, right side down
    assert (east, north) == pytest.approx((0.0, 100.0 * math.tan(math.radians(10.0))))  # looks north: left


def test_rectification_makes_a_nadir_view_of_uniform_scale() -> None:
    attitude = Attitude(-6.0, 14.0)
    k = camera_matrix(W, H, HFOV)
    centre = np.array([0.0, 0.0, 120.0])
    to_image = ground_to_image(k, camera_rotation(30.0, attitude.pitch_deg, attitude.roll_deg), centre)
    rect = rectification(W, H, HFOV, attitude)
    ground = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [-25.0, 18.0]])
    img = np.column_stack([ground, np.ones(4)]) @ to_image.T
    out = (img / img[:, 2:3]) @ rect.matrix.T
    out = out[:, :2] / out[:, 2:3]
    assert out[0] == pytest.approx(rect.nadir_px, abs=1e-6)  # the ground below the camera: nadir_px
    per_m = k[0, 0] / 120.0
    for g, o in zip(ground[1:], out[1:], strict=True):
        assert np.hypot(*(o - out[0])) == pytest.approx(np.hypot(*g) * per_m, rel=1e-9)
    centre_ground = ground_point(k, camera_rotation(30.0, 14.0, -6.0), centre, ((W - 1) / 2, (H - 1) / 2))
    img_c = to_image @ np.array([*centre_ground, 1.0])
    rc = rect.matrix @ (img_c / img_c[2])
    assert rc[:2] / rc[2] == pytest.approx(rect.centre_px, abs=1e-6)  # the image centre stays the centre


@pytest.mark.parametrize(("heading", "roll", "pitch"), [(20.0, 4.0, -9.0), (250.0, -11.0, 6.0), (120.0, 2.0, 3.0)])
def test_tilt_and_nadir_are_recovered_from_the_homography_alone(
        hires: tuple[np.ndarray, Affine, MapFeatures], heading: float, roll: float, pitch: float) -> None:
    rgb, transform, features = hires
    attitude = Attitude(roll, pitch)
    nadir = np.array([transform.c + 467 * GSD, transform.f - 362 * GSD, 100.0])
    frame = _render(rgb, transform, nadir, heading, attitude)
    east, north = image_centre_offset_m(100.0, heading, attitude)
    cx, cy = ~transform @ (nadir[0] + east, nadir[1] + north)
    scale = (100.0 / camera_matrix(W, H, HFOV)[0, 0]) / GSD  # map px per frame px (at the nadir)
    # a coarse placement 2 m and 3 degrees off, as a tracked frame's prediction would be
    coarse = similarity_matrix(((W - 1) / 2, (H - 1) / 2), heading + 3.0, scale * 1.03, (cx + 8.0, cy - 5.0))
    result = fit(frame_features(frame, DEFAULT.features), features, coarse, 10.0, DEFAULT.metric)
    assert result is not None and result.model == "homography"
    pose = camera_pose(result, transform, None, W, H, HFOV, DEFAULT.attitude)
    assert pose is not None
    assert abs(pose.attitude.roll_deg - roll) < 0.3 and abs(pose.attitude.pitch_deg - pitch) < 0.3
    assert math.hypot(pose.x - nadir[0], pose.y - nadir[1]) < 0.6
    assert pose.height_m == pytest.approx(100.0, rel=0.01)
    assert (pose.heading_deg - heading + 180) % 360 - 180 == pytest.approx(0.0, abs=0.3)


def test_a_frame_rectified_with_its_attitude_is_placed_at_its_nadir(
        hires: tuple[np.ndarray, Affine, MapFeatures]) -> None:
    rgb, transform, features = hires
    attitude, heading = Attitude(7.0, 12.0), 60.0
    nadir = np.array([transform.c + 467 * GSD, transform.f - 362 * GSD, 100.0])
    view = frame_view(_render(rgb, transform, nadir, heading, attitude), HFOV, attitude, "telemetry", 0.5,
                      DEFAULT.attitude)
    metres_per_px = 100.0 / camera_matrix(W, H, HFOV)[0, 0]
    east, north = image_centre_offset_m(100.0, heading, attitude)
    cx, cy = ~transform @ (nadir[0] + east, nadir[1] + north)
    coarse = similarity_matrix(((W - 1) / 2, (H - 1) / 2), heading, metres_per_px / GSD, (cx, cy))
    result = fit(frame_features(view.rgb, DEFAULT.features, view.mask), features, coarse, 10.0, DEFAULT.metric)
    assert result is not None
    placed = np.array(transform @ (result.cx, result.cy))
    assert np.hypot(*(placed - (nadir[0] + east, nadir[1] + north))) < 0.3  # the frame centre's ground point
    found = placed + view.nadir_offset_m(result.heading_deg, result.scale * GSD)
    assert np.hypot(*(found - nadir[:2])) < 0.4


def test_attitudes_out_of_range_are_refused() -> None:
    assert attitude_problem(5.0, -8.0, 60.0) is None
    assert "finite" in (attitude_problem(float("nan"), 0.0, 60.0) or "")
    assert "finite" in (attitude_problem(0.0, float("inf"), 60.0) or "")
    assert "between" in (attitude_problem(46.0, 0.0, 60.0) or "")
    assert "horizon" in (attitude_problem(35.0, 35.0, 60.0) or "")  # 48 degrees of tilt + 30 of half-HFOV
    assert attitude_problem(None, None, 120.0) is None


def _distorted(frame: np.ndarray, k1: float) -> np.ndarray:
    """The frame through a lens with radial distortion k1 (app/localize/pose.py's model)."""
    h, w = frame.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    src = undistort(np.column_stack([xx.ravel(), yy.ravel()]), k1, w, h)
    maps = src.reshape(h, w, 2).astype(np.float32)
    return cv2.remap(frame, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def test_lens_distortion_is_estimated_with_the_tilt(hires: tuple[np.ndarray, Affine, MapFeatures]) -> None:
    """Barrel distortion bends the edges as a tilt does: the pose recovers both, not a wrong tilt."""
    rgb, transform, features = hires
    heading, attitude = 75.0, Attitude(-8.0, 5.0)
    nadir = np.array([transform.c + 467 * GSD, transform.f - 362 * GSD, 100.0])
    frame = _distorted(_render(rgb, transform, nadir, heading, attitude), -0.05)
    east, north = image_centre_offset_m(100.0, heading, attitude)
    cx, cy = ~transform @ (nadir[0] + east, nadir[1] + north)
    scale = (100.0 / camera_matrix(W, H, HFOV)[0, 0]) / GSD
    coarse = similarity_matrix(((W - 1) / 2, (H - 1) / 2), heading, scale, (cx, cy))
    result = fit(frame_features(frame, DEFAULT.features), features, coarse, 10.0, DEFAULT.metric)
    assert result is not None
    pose = camera_pose(result, transform, None, W, H, HFOV, DEFAULT.attitude)
    assert pose is not None
    assert pose.k1 == pytest.approx(-0.05, abs=0.01)
    assert abs(pose.attitude.roll_deg - attitude.roll_deg) < 0.3 and abs(pose.attitude.pitch_deg - attitude.pitch_deg) < 0.3
    assert math.hypot(pose.x - nadir[0], pose.y - nadir[1]) < 0.6
    blind = replace(DEFAULT.attitude, lens_prior_sigma=1e-6)  # a pinhole assumed: the distortion reads as tilt
    wrong = camera_pose(result, transform, None, W, H, HFOV, blind)
    assert wrong is not None and math.hypot(wrong.attitude.roll_deg - attitude.roll_deg,
                                            wrong.attitude.pitch_deg - attitude.pitch_deg) > 1.0  # about 2 degrees off


def test_a_stream_tilt_relaxes_towards_level_between_estimates() -> None:
    track = TiltTrack(tau_s=4.0, sigma_deg=5.0)
    assert track.predict(0.0) is None
    attitude, sigma = track.update(Attitude(10.0, -6.0), np.diag([0.04, 0.04]), 0.0)
    assert (attitude.roll_deg, attitude.pitch_deg) == pytest.approx((10.0, -6.0), abs=0.02)  # a broad prior
    assert sigma == pytest.approx(0.2, abs=0.01)
    soon, later = track.predict(1.0), track.predict(40.0)
    assert soon is not None and later is not None
    assert soon[0].roll_deg == pytest.approx(attitude.roll_deg * math.exp(-0.25)) and 0.2 < soon[1] < 5.0
    assert abs(later[0].roll_deg) < 0.01 and later[1] == pytest.approx(5.0, abs=1e-3)
    fused, sigma = track.update(Attitude(4.0, 0.0), np.diag([soon[1] ** 2, soon[1] ** 2]), 1.0)
    assert fused.roll_deg == pytest.approx((soon[0].roll_deg + 4.0) / 2, abs=1e-6)  # equal weights
    assert sigma == pytest.approx(soon[1] / math.sqrt(2), rel=1e-6)


def test_the_station_attitude_and_the_frame_estimate_are_weighed(
        hires: tuple[np.ndarray, Affine, MapFeatures]) -> None:
    rgb = hires[0][:H, :W]
    view = frame_view(np.ascontiguousarray(rgb), HFOV, Attitude(2.0, 1.0), "telemetry", 0.6, DEFAULT.attitude)
    cov = np.diag([0.09, 0.09, 0.01, 0.1, 0.1, 0.1, 1e-6]) * 4.0  # roll, pitch sigma 0.6
    agree = CameraPose(0.0, 0.0, 100.0, 0.0, Attitude(3.0, 0.0), 0.0, cov, 0.5, 80)
    fused = fused_with_view(view, agree)
    assert fused is not None and fused.source == "fused"
    assert (fused.attitude.roll_deg, fused.attitude.pitch_deg) == pytest.approx((2.5, 0.5))
    assert fused.sigma_deg == pytest.approx(0.6 / math.sqrt(2))
    odd = CameraPose(0.0, 0.0, 100.0, 0.0, Attitude(6.0, 1.0), 0.0, cov, 0.5, 80)  # 4 degrees off: 4.7 sigmas
    assert fused_with_view(view, odd) is None


def test_a_one_shot_tilt_estimate_is_weighed_against_the_assumed_level_camera(
        hires: tuple[np.ndarray, Affine, MapFeatures]) -> None:
    """Without the station's attitude the view's prior is a level camera with `assumed_sigma_deg` (2): a frame's
    estimate of 1.5 degrees moves the nadir by part of it; one of 8 degrees (measured to 1.5) and the prior refute
    each other, and the uncertainty then covers the 8 degrees."""
    rgb = np.ascontiguousarray(hires[0][:H, :W])
    view = frame_view(rgb, HFOV, None, "assumed", DEFAULT.attitude.assumed_sigma_deg, DEFAULT.attitude)
    cov = np.diag([2.25, 2.25, 0.01, 0.1, 0.1, 0.1, 1e-6])  # roll, pitch sigma 1.5
    mild = CameraPose(0.0, 0.0, 40.0, 0.0, Attitude(0.0, 1.5), 0.0, cov, 0.5, 80)
    estimate = pose_estimate(mild, view)
    assert estimate is not None and estimate.source == "estimated"
    assert estimate.attitude.pitch_deg == pytest.approx(1.5 * 4.0 / 6.25)
    assert estimate.sigma_deg == pytest.approx(math.sqrt(1.0 / (1 / 4.0 + 1 / 2.25)))
    steep = CameraPose(0.0, 0.0, 40.0, 0.0, Attitude(1.9, 7.9), 0.0, cov, 0.5, 80)
    refuted = pose_estimate(steep, view)  # the camera stays level, its sigma as wide as the 7.9 degrees measured
    assert refuted is not None and refuted.source == "assumed"
    assert (refuted.attitude.roll_deg, refuted.attitude.pitch_deg) == (0.0, 0.0) and refuted.sigma_deg == 7.9
    declared = frame_view(rgb, HFOV, None, "assumed", 8.0, DEFAULT.attitude)  # a camera fixed to the airframe
    tilted = pose_estimate(steep, declared)
    assert tilted is not None and tilted.attitude.pitch_deg == pytest.approx(7.9 * 64.0 / 66.25)
