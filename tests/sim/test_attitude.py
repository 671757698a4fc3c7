"""The simulated camera attitude: its tilt stays within its bounds, its telemetry has the stated noise."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from affine import Affine

from app.geo.attitude import Attitude, tilt_deg
from app.sim.attitude import GIMBAL, LEVEL, TILTED, AttitudeModel, attitude_telemetry, clip_tilt, turn_roll_deg
from app.sim.flight import Camera, TelemetryNoise, render_flight
from app.sim.route import Pose, RouteSpec, make_route, paper_route
from app.sim.simulate import SimConfig

SEEDS = 100


def r1_poses() -> list[Pose]:
    """Route R1 at half length over a Turku-sized box: 40 frames at 10 m/s, 1 frame/s."""
    poses, _ = paper_route("R1", (0.0, 600.0), (0.0, 340.0), 0.135, 10.0, 1.0, 60.0, 0.5, (60.0, 150.0))
    return poses


def tracks(model: AttitudeModel, poses: list[Pose]) -> list[list[Attitude]]:
    return [model.track(poses, np.random.default_rng(seed)) for seed in range(SEEDS)]


def test_the_default_is_a_gimbal_residual_of_about_one_and_a_half_degrees() -> None:
    poses = r1_poses()
    att = [a for t in tracks(GIMBAL, poses) for a in t]
    rolls, pitches = np.array([a.roll_deg for a in att]), np.array([a.pitch_deg for a in att])
    tilts = np.array([a.tilt_deg for a in att])
    assert rolls.std() == pytest.approx(1.5, abs=0.2) and pitches.std() == pytest.approx(1.5, abs=0.2)
    assert abs(rolls.mean()) < 0.3 and abs(pitches.mean()) < 0.3
    assert tilts.max() <= GIMBAL.max_tilt_deg + 1e-9
    assert 1.2 < float(np.median(tilts)) < 2.3


def test_the_tilted_preset_spreads_over_0_to_20_degrees_and_never_beyond() -> None:
    poses = r1_poses()
    runs = tracks(TILTED, poses)
    tilts = np.array([a.tilt_deg for t in runs for a in t])
    assert tilts.max() <= 20.0 + 1e-9
    p5, p50, p95 = np.percentile(tilts, [5, 50, 95])
    assert p5 < 4.0 and 7.0 < p50 < 12.0 and p95 > 16.0
    assert (tilts >= 20.0 - 1e-6).mean() < 0.1  # the clip shapes the tail, not the bulk
    # smooth: the frame-to-frame change is mostly small (OU over 4 s plus 0.5 deg jitter)
    steps = np.array([abs(b.roll_deg - a.roll_deg) for t in runs for a, b in zip(t, t[1:], strict=False)])
    assert float(np.median(steps)) < 4.0


def test_a_coordinated_turn_banks_into_the_turn() -> None:
    # a right-hand circle at 10 m/s, 12 deg/s: bank atan(v w / g) = 12.1 deg, right side down (positive)
    w = math.radians(12.0)
    radius = 10.0 / w
    poses = [Pose(t, radius * (1 - math.cos(w * t)), radius * math.sin(w * t), 100.0, math.degrees(w * t) % 360)
             for t in np.arange(0.0, 20.0, 1.0)]
    bank = turn_roll_deg(poses)
    assert bank[2:-2] == pytest.approx(math.degrees(math.atan(10.0 * w / 9.81)), abs=0.3)
    body_fixed = replace(LEVEL, turn_gain=1.0, max_tilt_deg=20.0)
    assert [a.roll_deg for a in body_fixed.track(poses, np.random.default_rng(0))][2:-2] == pytest.approx(bank[2:-2])
    left = [Pose(p.t, -p.x, p.y, p.altitude_m, (-p.heading_deg) % 360) for p in poses]
    assert turn_roll_deg(left)[2:-2] == pytest.approx(-bank[2:-2])


def test_level_is_zero_and_clipping_keeps_the_direction() -> None:
    assert all(a.is_nadir for a in LEVEL.track(r1_poses(), np.random.default_rng(1)))
    assert LEVEL.sample(np.random.default_rng(1)).is_nadir
    clipped = clip_tilt(30.0, -20.0, 20.0)
    assert clipped.tilt_deg == pytest.approx(20.0, abs=1e-6)
    assert clipped.pitch_deg / clipped.roll_deg == pytest.approx(-20.0 / 30.0)
    assert clip_tilt(3.0, 4.0, 20.0) == Attitude(3.0, 4.0)
    assert tilt_deg(3.0, 4.0) < 20.0


def test_attitude_telemetry_has_the_stated_noise() -> None:
    rng = np.random.default_rng(7)
    truth = [Attitude(float(r), float(p)) for r, p in rng.uniform(-15, 15, (5000, 2))]
    told = np.array(attitude_telemetry(truth, 0.5, rng))
    err = told - np.array([[a.roll_deg, a.pitch_deg] for a in truth])
    assert err.std(axis=0) == pytest.approx([0.5, 0.5], abs=0.03)  # 5000 samples: the std is good to ~1 %
    assert np.abs(err.mean(axis=0)).max() < 0.03
    assert abs(float(np.corrcoef(err[:, 0], err[:, 1])[0, 1])) < 0.05


def test_simulated_frames_carry_the_attitude_and_its_telemetry() -> None:
    # a small camera over a small random raster: 300 frames of a tilted flight
    rng = np.random.default_rng(3)
    image = rng.integers(0, 255, (600, 600, 3), dtype=np.uint8)
    transform = Affine(1.0, 0.0, 0.0, 0.0, -1.0, 600.0)
    poses = make_route(RouteSpec((150.0, 450.0), (150.0, 450.0), 3000.0, 10.0, 1.0, (40.0, 60.0), seed=2))[:300]
    camera = Camera(width_px=48, height_px=32, attitude=TILTED)
    frames = list(render_flight(image, transform, poses, camera, seed=4, noise=TelemetryNoise(), occluders=None))
    assert len(frames) == 300
    truth = np.array([[f.attitude.roll_deg, f.attitude.pitch_deg] for f in frames])
    told = np.array([[f.roll_deg, f.pitch_deg] for f in frames], float)
    err = told - truth
    assert err.std(axis=0) == pytest.approx([0.5, 0.5], abs=0.06)
    assert max(f.attitude.tilt_deg for f in frames) <= 20.0 + 1e-9
    assert np.percentile([f.attitude.tilt_deg for f in frames], 90) > 10.0
    for f in frames[:20]:  # the truth's image centre: altitude x tan(tilt) from the nadir
        assert f.image_center is not None
        off = math.hypot(f.image_center[0] - f.pose.x, f.image_center[1] - f.pose.y)
        assert off == pytest.approx(f.pose.altitude_m * math.tan(math.radians(f.attitude.tilt_deg)), rel=1e-6, abs=1e-6)
    quiet = list(render_flight(image, transform, poses[:5], camera, seed=4,
                               noise=TelemetryNoise(send_attitude=False), occluders=None))
    assert all(f.roll_deg is None and f.pitch_deg is None for f in quiet)
    # withheld, not changed (a shorter flight draws the same attitudes; the last frame's turn rate differs)
    assert [f.attitude for f in quiet][:4] == [f.attitude for f in frames[:4]]


def test_a_camera_without_an_attitude_model_keeps_the_former_centred_view() -> None:
    rng = np.random.default_rng(3)
    image = rng.integers(0, 255, (400, 400, 3), dtype=np.uint8)
    transform = Affine(1.0, 0.0, 0.0, 0.0, -1.0, 400.0)
    poses = make_route(RouteSpec((150.0, 250.0), (150.0, 250.0), 50.0, 10.0, 1.0, (40.0, 60.0), seed=2))[:3]
    frames = list(render_flight(image, transform, poses, Camera(width_px=48), seed=4, noise=TelemetryNoise()))
    assert all(f.attitude is None and f.roll_deg is None and f.pitch_deg is None for f in frames)
    assert [f.image_center for f in frames] == [(p.x, p.y) for p in poses]
    assert Camera().attitude is None and SimConfig().camera.attitude == GIMBAL
