"""The choice between dense orientation registration and metric (keypoint) registration, by evidence."""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from app.localize.config import LockConfig
from app.localize.engine import Engine
from app.localize.frame import Telemetry, decode_image
from app.sim.attitude import GIMBAL
from app.sim.flight import Camera, render_flight
from app.sim.route import RouteSpec, make_route

from .imagery import FRAME_ALTITUDES, HFOV_DEG, Raster

LOCKED = LockConfig().min_support  # frames before a track can lock (then at most one more)


def _flight(raster: Raster, seed: int, frames: int = 10) -> list[tuple]:
    """(rgb, nadir x, nadir y, altitude, heading, roll, pitch) of a short simulated flight rendered from `raster`
    by a gimbal camera (about 1.5 degrees of tilt; its IMU's roll and pitch are sent with each frame)."""
    t = raster.transform
    w, h = raster.rgb.shape[1] * t.a, raster.rgb.shape[0] * -t.e
    spec = RouteSpec((t.c + 700, t.c + w - 700), (t.f - h + 700, t.f - 700), length_m=frames * 15.0,
                     speed_mps=30.0, fps=2.0, altitude_m=FRAME_ALTITUDES, seed=seed)
    out = []
    camera = Camera(width_px=256, hfov_deg=HFOV_DEG, attitude=GIMBAL)
    for f in render_flight(raster.rgb, t, make_route(spec)[:frames], camera, seed=seed):
        out.append((decode_image(f.jpeg), f.pose.x, f.pose.y, f.altitude_m, f.heading_deg, f.roll_deg, f.pitch_deg))
    return out


def _stream(engine: Engine, region_id: str, shots: list, heading_error: float = 0.0,
            blur_from: int | None = None) -> list:
    session_id, session = engine.open_session(region_id)
    results = []
    try:
        for i, (rgb, _, _, alt, heading, roll, pitch) in enumerate(shots):
            if blur_from is not None and i >= blur_from:
                rgb = cv2.GaussianBlur(rgb, (0, 0), 6.0)  # no keypoint survives; the dense field still does
            locked = any(r.state == "tracking" for r in results)  # the heading goes wrong once it tracks
            telemetry = Telemetry(alt, heading + (heading_error if locked else 0.0), HFOV_DEG, roll_deg=roll,
                                  pitch_deg=pitch)
            results.append(session.process(rgb, telemetry, i * 0.5))
    finally:
        engine.close_session(session_id)
    return results


def _error(result, shot) -> float:  # noqa: ANN001 - test helper
    return math.hypot(result.fix.x - shot[1], result.fix.y - shot[2]) if result.fix.x is not None else math.inf


@pytest.fixture(scope="module")
def dense_only(engine: Engine) -> Engine:
    """An engine over the same region with the metric registration switched off."""
    config = replace(engine.config, metric=replace(engine.config.metric, enabled=False))
    return Engine(engine.settings, engine.store, engine.encoders, config)


@pytest.fixture(scope="module")
def same_date(map_2012: Raster) -> list:
    return _flight(map_2012, seed=5, frames=16)


def test_same_date_frames_are_placed_by_keypoints(engine: Engine, region_id: str, same_date: list,
                                                  dense_only: Engine) -> None:
    results = _stream(engine, region_id, same_date)
    tracked = results[LOCKED:]
    assert all(r.state == "tracking" for r in tracked)
    assert sum(r.fix.method == "keypoints" for r in tracked) >= len(tracked) - 1
    errors = np.array([_error(r, s) for r, s in zip(tracked, same_date[LOCKED:], strict=True)])
    assert errors.max() < 8.5  # 1.7 map pixels of 5 m (the frames right after the lock included)
    dense = np.array([_error(r, s) for r, s in zip(_stream(dense_only, region_id, same_date)[LOCKED:], same_date[LOCKED:],
                                                   strict=True)])
    assert np.sqrt(np.mean(errors**2)) < np.sqrt(np.mean(dense[np.isfinite(dense)] ** 2))


def test_cross_year_frames_stay_with_dense_registration(engine: Engine, region_id: str, map_2020: Raster) -> None:
    """Eight years of change: keypoints find no consistent fit, the dense placement carries the track."""
    results = _stream(engine, region_id, _flight(map_2020, seed=5))
    methods = {r.fix.method for r in results[LOCKED:] if r.accepted}
    assert methods == {"orientation"}


def test_keypoints_correct_a_wrong_heading_that_misleads_dense_registration(
    engine: Engine, region_id: str, same_date: list
) -> None:
    results = _stream(engine, region_id, same_date, heading_error=15.0)
    start = next(i for i, r in enumerate(results) if r.state == "tracking")
    later = results[start + 4:]  # the heading goes wrong once the track has locked; frames to adapt
    assert all(r.fix.method == "keypoints" for r in later)
    turns = [abs((r.fix.heading_deg - shot[4] + 180.0) % 360.0 - 180.0)
             for r, shot in zip(later, same_date[start + 4:], strict=True)]
    assert np.median(turns) < 2.0 and max(turns) < 7.5  # near the true heading, far from the 15 degrees sent
    assert max(_error(r, shot) for r, shot in zip(later, same_date[start + 4:], strict=True)) < 7.5


def test_without_keypoints_dense_registration_takes_over(engine: Engine, region_id: str, same_date: list) -> None:
    results = _stream(engine, region_id, same_date, blur_from=5)
    assert {r.fix.method for r in results[1:5]} == {"keypoints"}
    blurred = [r for r in results[5:] if r.accepted]
    assert blurred and {r.fix.method for r in blurred} == {"orientation"}


def test_a_one_shot_off_the_hypothesis_grid_is_placed_by_the_keypoints_evidence(engine: Engine, region_id: str,
                                                                                map_2012: Raster) -> None:
    """No heading, no altitude, and a frame from twice the region's altitudes at a heading between the grid's
    steps: no dense hypothesis fits it, while the keypoints agree on one similarity whose metric fit places the
    frame within its uncertainty. The evidence of the fit decides, not the dense score; without keypoints nothing
    is claimed."""
    rng = np.random.default_rng(11)
    truths, fixes = [], []
    for _ in range(4):
        pose = replace(map_2012.random_pose(rng, margin_m=900.0), altitude_m=900.0, heading_deg=float(rng.uniform(0, 360)))
        rgb = map_2012.frame(pose, rng)
        fix = engine.localize(region_id, rgb, Telemetry(hfov_deg=HFOV_DEG))
        truths.append(pose)
        fixes.append(fix)
    claimed = [(f, p) for f, p in zip(fixes, truths, strict=True) if f.status == "ok"]
    assert len(claimed) >= 3 and all(f.method == "keypoints" for f, _ in claimed)
    # the frames are tilted (about 1.5 degrees, not sent): at 900 m their nadir lies up to some 30 m from the image
    # centre, which the tilt's sigma (assumed, or estimated from the fit) puts into uncertainty_m
    assert all(math.hypot(f.x - p.x, f.y - p.y) < min(3.0 * f.uncertainty_m, 45.0) for f, p in claimed)
    assert all(abs((f.heading_deg - p.heading_deg + 180) % 360 - 180) < 2.0 for f, p in claimed)
    blind = Engine(engine.settings, engine.store, engine.encoders,
                   replace(engine.config, oneshot=replace(engine.config.oneshot, keypoints=False)))
    rng = np.random.default_rng(11)
    dense = [blind.localize(region_id, map_2012.frame(pose, rng), Telemetry(hfov_deg=HFOV_DEG)) for pose in truths]
    assert sum(f.status == "ok" and math.hypot(f.x - p.x, f.y - p.y) < 25.0 for f, p in zip(dense, truths, strict=True)
               ) <= 1



def test_keypoints_that_contradict_a_claimed_dense_fix_make_it_ambiguous(
        engine: Engine, region_id: str, map_2012: Raster, monkeypatch: pytest.MonkeyPatch) -> None:
    """A one-shot the dense registration claims, while a keypoint guess without rival, confirmed by its own
    metric fit, puts the frame 500 m away: the evidence conflicts, so the fix is `ambiguous` with the reason and a
    confidence below any claim or lock. Without the contradiction the same frame is claimed where it is."""
    from app.localize import oneshot
    from app.localize.keypoints import PoseGuess

    real = oneshot.precise_pose
    strict: list = []

    def spy(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202 - records the keypoint path's own fits
        found = real(*args, **kwargs)
        if args[-1].metric.unique_matches and found is not None:
            strict.append(found)
        return found

    monkeypatch.setattr(oneshot, "precise_pose", spy)
    rng = np.random.default_rng(11)
    high = replace(map_2012.random_pose(rng, margin_m=900.0), altitude_m=900.0, heading_deg=float(rng.uniform(0, 360)))
    assert engine.localize(region_id, map_2012.frame(high, rng), Telemetry(hfov_deg=HFOV_DEG)).method == "keypoints"
    assert strict  # a real metric fit of the keypoint path, to move elsewhere below

    rng = np.random.default_rng(5)
    pose = replace(map_2012.random_pose(rng, margin_m=900.0), altitude_m=430.0, heading_deg=60.0)
    rgb = map_2012.frame(pose, rng)
    clean = engine.localize(region_id, rgb, Telemetry(hfov_deg=HFOV_DEG))
    assert clean.status == "ok" and math.hypot(clean.x - pose.x, clean.y - pose.y) < 25.0
    far_x, far_y = map_2012.world_to_px(clean.x + 500.0, clean.y)
    scale = 430.0 * 2 * math.tan(math.radians(HFOV_DEG / 2)) / rgb.shape[1] / 5.0  # working px per frame px
    monkeypatch.setattr(oneshot, "keypoint_guess",
                        lambda *_a, **_k: PoseGuess(60.0, scale, far_x, far_y, inliers=60, rival_inliers=0))
    elsewhere = replace(strict[0], x=clean.x + 500.0, y=clean.y, fit=replace(strict[0].fit, inliers=60))
    monkeypatch.setattr(oneshot, "precise_pose", lambda *args, **kwargs: (
        elsewhere if args[-1].metric.unique_matches else real(*args, **kwargs)))
    fix = engine.localize(region_id, rgb, Telemetry(hfov_deg=HFOV_DEG))
    assert fix.status == "ambiguous" and fix.reason is not None and "from the dense registration" in fix.reason
    assert fix.confidence <= engine.config.oneshot.ambiguous_confidence
    assert math.hypot(fix.x - clean.x, fix.y - clean.y) < 1.0  # the dense position, given but not vouched for


def test_a_tracked_frame_reports_the_parts_of_its_match(engine: Engine, region_id: str, same_date: list) -> None:
    """`timing_ms` of a tracked frame splits `match` into its keypoint features, the metric fit and the dense
    registration (when it ran); the parts fit inside the whole."""
    results = _stream(engine, region_id, same_date[:LOCKED + 5])
    start = next(i for i, r in enumerate(results) if r.state == "tracking")  # the lock: a relocalization's timing
    tracked = [r for r in results[start + 1:] if r.state == "tracking"]
    assert len(tracked) >= 3
    for r in tracked:
        timing = r.fix.timing_ms
        parts = [timing.get(k, 0.0) for k in ("features", "metric", "register")]
        assert "features" in timing and "metric" in timing and "retrieve" not in timing
        assert all(p >= 0.0 for p in parts) and sum(parts) <= timing["match"] + 1e-6
