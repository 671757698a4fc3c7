"""Streaming sessions over the ingested 2012 map with a simulated 2020 flight; frame-to-frame odometry."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np
import pytest

from app.localize.config import DEFAULT, LockConfig
from app.localize.engine import Engine
from app.localize.enrich import SIGMA_95, altitude_from_scale
from app.localize.fix import Fix
from app.localize.frame import Hypothesis, Telemetry, decode_image, north_up
from app.localize.odometry import RecentMotion, relative_shift, step_sigma_px
from app.localize.session import StreamFix, StreamSession
from app.localize.view import frame_view
from app.sim.flight import Camera, render_flight
from app.sim.render import render_view
from app.sim.route import Pose, RouteSpec, make_route

from .imagery import FRAME_ALTITUDES, HFOV_DEG, Raster, noise_image

SEED = 3  # the demo's flight
FRAMES = 44
NOISE = range(24, 32)  # frames replaced by pure noise in the relocalization test
LOCK = LockConfig()


@dataclass(frozen=True)
class Shot:
    """One streamed frame: the true pose, the decoded image and the telemetry sent with it."""

    pose: Pose
    rgb: np.ndarray
    telemetry: Telemetry


@pytest.fixture(scope="module")
def flight(map_2020: Raster) -> list[Shot]:
    """28 frames of the demo route (30 m/s, 2 fps, 380-480 m, 256 px, HFOV 60) rendered from 2020."""
    t = map_2020.transform
    w, h = map_2020.rgb.shape[1] * t.a, map_2020.rgb.shape[0] * -t.e
    spec = RouteSpec((t.c + 400, t.c + w - 400), (t.f - h + 400, t.f - 400), length_m=FRAMES * 15.0,
                     speed_mps=30.0, fps=2.0, altitude_m=FRAME_ALTITUDES, seed=SEED)
    poses = make_route(spec)[:FRAMES]
    camera = Camera(width_px=256, hfov_deg=HFOV_DEG)
    return [Shot(f.pose, decode_image(f.jpeg), Telemetry(f.altitude_m, f.heading_deg, HFOV_DEG))
            for f in render_flight(map_2020.rgb, map_2020.transform, poses, camera, seed=SEED)]


def _error(result: StreamFix, pose: Pose) -> float:
    """Distance (m) of the reported position from the true one; inf when none was reported."""
    fix = result.fix
    return math.hypot(fix.x - pose.x, fix.y - pose.y) if fix.x is not None and fix.y is not None else math.inf


def _open(engine: Engine, region_id: str) -> tuple[str, StreamSession]:
    """A fresh streaming session over the region."""
    session_id, session = engine.open_session(region_id)
    assert session.state == "initializing"
    return session_id, session


@dataclass(frozen=True)
class Tracked:
    """The frames before the noise streamed through one session."""

    results: list[StreamFix]
    odometry: np.ndarray
    moved: np.ndarray  # the route's true displacement over those frames, metres east / north


@pytest.fixture(scope="module")
def tracked(engine: Engine, region_id: str, flight: list[Shot]) -> Tracked:
    """Stream the frames before the noise with telemetry through a fresh session."""
    session_id, session = _open(engine, region_id)
    try:
        results = [session.process(s.rgb, s.telemetry, s.pose.t) for s in flight[: NOISE.start]]
    finally:
        engine.close_session(session_id)
    first, last = flight[0].pose, flight[NOISE.start - 1].pose
    return Tracked(results, session.odometry.copy(), np.array([last.x - first.x, last.y - first.y]))


def test_a_stream_locks_once_its_place_is_confirmed_and_tracks(tracked: Tracked, flight: list[Shot]) -> None:
    results = tracked.results
    states = [r.state for r in results]
    locked = states.index("tracking")
    errors = [_error(r, s.pose) for r, s in zip(results, flight, strict=False) if r.state == "tracking"]
    rmse = math.sqrt(float(np.mean(np.square(errors))))
    accepted = sum(r.accepted for r in results)
    print(f"locked at frame {locked}; tracking RMSE {rmse:.1f} m, max {max(errors):.1f} m over {len(errors)} "
          f"frames; {accepted}/{len(results)} frames accepted")
    # cross-year frames over the 2012 map: the place must match on min_support frames and beat every rival by
    # min_ratio; on this route that takes 16 frames (a lone confident fix, which used to lock at once, is not enough)
    assert locked <= 20
    assert states[locked:] == ["tracking"] * (len(states) - locked)  # it never drops the track
    assert rmse < 25.0
    assert all(r.fix.lat is not None and r.fix.uncertainty_m for r in results[locked:])


def test_a_lock_its_frame_did_not_find_is_vouched_for_only_after_a_tracked_match(
    engine: Engine, region_id: str, flight: list[Shot], tracked: Tracked, monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A lock on a probe's match or on carried evidence (the frame's own search won elsewhere) starts the track
    but reports `initializing` until a tracked frame of its own is accepted: it may be a look-alike."""
    monkeypatch.setattr(StreamSession, "_found", staticmethod(lambda bank, sightings, verdict: False))
    session_id, session = _open(engine, region_id)
    try:
        results, internal = [], []
        for s in flight[: NOISE.start]:
            results.append(session.process(s.rgb, s.telemetry, s.pose.t))
            internal.append(session.state)
    finally:
        engine.close_session(session_id)
    locked = internal.index("tracking")  # where the track started
    assert locked == [r.state for r in tracked.results].index("tracking")  # as without the rule
    first = [r.state for r in results].index("tracking")
    assert first > locked and all(r.state == "initializing" and not r.accepted for r in results[locked:first])
    assert results[first].accepted and all(state == "tracking" for state in internal[locked:first + 1])
    assert results[locked].fix.x is not None  # the lock's position is still reported, not vouched for
    assert [r.state for r in results[first:]] == ["tracking"] * (len(results) - first)


def test_session_odometry_follows_the_route(tracked: Tracked) -> None:
    drift = float(np.hypot(*(tracked.odometry - tracked.moved)))
    print(f"odometry {tracked.odometry.round(1)} m vs truth {tracked.moved.round(1)} m: drift {drift:.1f} m")
    assert drift < 0.2 * float(np.hypot(*tracked.moved))


def test_a_lost_track_relocalizes(engine: Engine, region_id: str, flight: list[Shot]) -> None:
    session_id, session = _open(engine, region_id)
    rng = np.random.default_rng(9)
    try:
        results = []
        for i, s in enumerate(flight):
            rgb = noise_image(rng) if i in NOISE else s.rgb
            results.append(session.process(rgb, s.telemetry, s.pose.t))
    finally:
        engine.close_session(session_id)
    states = [r.state for r in results]
    print("states:", " ".join(f"{i}:{st[0]}" for i, st in enumerate(states)))
    assert states[NOISE.start - 1] == "tracking"
    # eight frames of noise lose the track (a young one, not yet established, unlocks: initializing again)
    assert states[NOISE.stop - 1] in ("lost", "initializing")
    assert "tracking" not in states[NOISE.start + 1 : NOISE.stop]
    assert not any(r.accepted for r in results[NOISE.start : NOISE.stop])
    back = next(i for i in range(NOISE.stop, FRAMES) if states[i] == "tracking")
    after = [_error(r, s.pose) for r, s in zip(results[back:], flight[back:], strict=True)]
    print(f"relocalized {back - NOISE.stop + 1} frames after the noise; errors then {np.round(after, 1).tolist()} m")
    assert back - NOISE.stop < LOCK.window_frames
    assert states[back:] == ["tracking"] * (FRAMES - back)
    assert max(after) < 25.0


ODD_DFT = pytest.mark.odd_dft_size  # formerly biased by +0.5 px (odd DFT sizes); now cropped to even


@pytest.mark.parametrize(("heading", "shift"), [
    (0.0, (5.0, 0.0)), (0.0, (0.0, -5.0)), (90.0, (-4.0, 3.0)),
    pytest.param(37.0, (3.0, 4.0), marks=ODD_DFT),  # its north-up square is 73 px
])
def test_relative_shift_recovers_a_known_camera_motion(map_2020: Raster, heading: float,
                                                       shift: tuple[float, float]) -> None:
    """Two renders 5 map px apart, normalised north-up at the working GSD, as the session compares them."""
    centre = (467.0, 361.0)
    ratio = 0.4
    frames = [render_view(map_2020.rgb, (centre[0] + dx, centre[1] + dy), heading, ratio, 256)
              for dx, dy in ((0.0, 0.0), shift)]
    a, b = (north_up(f, heading, ratio) for f in frames)
    result = relative_shift(a, b)
    assert result is not None
    dx, dy, response = result
    err = math.hypot(dx - shift[0], dy - shift[1])
    print(f"camera moved {shift} px at heading {heading:g}: measured ({dx:.2f}, {dy:.2f}), "
          f"error {err:.2f} px, response {response:.2f}")
    assert err < 0.5
    assert response > DEFAULT.odometry.min_response  # the session's threshold for trusting a step


@pytest.mark.parametrize("side", [64, 72, 80, 99, 100, 128, pytest.param(73, marks=ODD_DFT),
                                  pytest.param(75, marks=ODD_DFT), pytest.param(81, marks=ODD_DFT),
                                  pytest.param(125, marks=ODD_DFT)])
def test_relative_shift_is_unbiased_for_every_frame_side(map_2020: Raster, side: int) -> None:
    x0, y0 = 400, 300
    a = map_2020.rgb[y0 : y0 + side, x0 : x0 + side]
    b = map_2020.rgb[y0 - 3 : y0 - 3 + side, x0 + 4 : x0 + 4 + side]  # camera 4 px east, 3 px north
    result = relative_shift(a, b)
    assert result is not None
    assert math.hypot(result[0] - 4.0, result[1] + 3.0) < 0.3


def test_relative_shift_of_large_frames_and_mismatched_sizes(map_2020: Raster) -> None:
    a = render_view(map_2020.rgb, (467.0, 361.0), 0.0, 1.0, 256)  # above ODOMETRY_PX: measured downscaled
    b = render_view(map_2020.rgb, (472.0, 361.0), 0.0, 1.0, 256)
    result = relative_shift(a, b)
    assert result is not None
    print(f"256 px frames, 5 px east: measured ({result[0]:.2f}, {result[1]:.2f})")
    assert math.hypot(result[0] - 5.0, result[1]) < 1.0
    centred = relative_shift(a, b[28:228, 28:228])  # a smaller frame about the same centre
    assert centred is not None and math.hypot(centred[0] - 5.0, centred[1]) < 1.0


def test_step_sigma_grows_with_the_compared_square() -> None:
    small, large = np.zeros((20, 20, 3), np.uint8), np.zeros((256, 300, 3), np.uint8)
    assert step_sigma_px(small, small) == 1.0  # the floor
    assert step_sigma_px(large, small) == 1.0  # the common square decides
    assert step_sigma_px(large, large) == pytest.approx(DEFAULT.odometry.sigma_share * 256)
    assert step_sigma_px(large, large) > 3.0


def test_recent_motion_refuses_a_step_no_aircraft_flies_and_dead_reckons_it() -> None:
    motion = RecentMotion()  # steps 2 s apart at 10 m/s east; 1 m sigma per step
    for k in range(3):
        step, trusted = motion.step(np.array([20.0, 0.0]), 1.0, 2.0 * k, 2.0)
        assert trusted and step is not None and step[0] == 20.0
    # a correlation that followed a car: 1 m instead of 20 m. Allowed: 2 m/s^2 x 2 s + 3 sqrt(2) x 0.5 m/s
    step, trusted = motion.step(np.array([1.0, 0.0]), 1.0, 6.0, 2.0)
    assert not trusted and step is not None and step.tolist() == [20.0, 0.0]
    # a turn within the allowance is measured: 3.6 m/s across the track
    step, trusted = motion.step(np.array([19.0, 7.2]), 1.0, 8.0, 2.0)
    assert trusted and step is not None and step.tolist() == [19.0, 7.2]
    # no trusted step (low response): dead-reckoned on the latest that passed, until it is 4 s old
    step, trusted = motion.step(None, 1.0, 10.0, 2.0)
    assert not trusted and step is not None and step.tolist() == [19.0, 7.2]
    assert motion.step(None, 1.0, 12.1, 2.0) == (None, False)


def test_recent_motion_follows_a_real_change_of_velocity() -> None:
    """A sharp stop is refused once, then its repeated measurement makes the median: no lock-in on old motion."""
    motion = RecentMotion()
    for k in range(3):
        motion.step(np.array([20.0, 0.0]), 1.0, 2.0 * k, 2.0)
    results = [motion.step(np.array([0.0, 0.0]), 1.0, 2.0 * k, 2.0) for k in range(3, 6)]
    assert [trusted for _, trusted in results] == [False, True, True]


@pytest.mark.parametrize(("misses", "sigma_m", "told", "lost"), [
    (5, 50.0, True, False),  # fewer rejected frames than lost_after: tracking, however unsure
    (6, 50.0, True, True),  # lost_after of them with a wide filter: lost
    (6, 5.0, True, False),  # ... but a filter still within coast_radius_m coasts on
    (29, 5.0, True, False),
    (30, 5.0, True, True),  # never beyond coast_max_misses
    (6, 5.0, False, True),  # nor without the station's heading and altitude
])
def test_a_tracked_filter_coasts_while_its_radius_is_small(engine: Engine, region_id: str, misses: int,
                                                           sigma_m: float, told: bool, lost: bool) -> None:
    session_id, session = _open(engine, region_id)
    try:
        cfg = session.config
        assert (cfg.lost_after, cfg.coast_max_misses) == (6, 30)
        assert 5.0 * cfg.reported_sigmas < cfg.coast_radius_m < 50.0 * cfg.reported_sigmas
        session.state, session._track_fixes, session._told_pose = "tracking", 20, told
        session.filter.reset(0.0, 0.0, 0.0, sigma_m)
        session.misses = misses - 1
        session._conclude(session.cache.get(region_id), Fix("no_match", region_id, "EPSG:32614"), False, None, 1.0)
        assert session.misses == misses
        assert (session.state == "lost") is lost
    finally:
        engine.close_session(session_id)


@pytest.mark.parametrize(("fixes", "bounded"), [(3, False), (10, True)])
def test_only_an_established_track_bounds_the_relocalization(
    engine: Engine, region_id: str, fixes: int, bounded: bool
) -> None:
    _, session = _open(engine, region_id)
    session.state, session._track_fixes = "tracking", fixes
    session._last_good = (np.array([0.0, 0.0]), 0.0)
    session._lose()
    assert session.state == "lost"
    far = np.array([5000.0, 0.0])  # beyond flying distance 1 s after the last fix
    assert session._reachable(far, 10.0, 1.0) is (not bounded)


def _hyp(heading: float, scale: float) -> Hypothesis:
    """A matched pose without the station's heading or altitude (the image itself does not matter here)."""
    return Hypothesis(np.zeros((4, 4, 3), np.uint8), heading, scale, heading_known=False, scale_known=False)


def test_a_track_without_altitude_predicts_no_zoom_faster_than_any_climb(engine: Engine, region_id: str) -> None:
    """Two scales 20 % apart a second apart (two matches, each to a few percent) would mean a 100 m/s climb at
    500 m: the predicted rate is clamped to `max_climb_mps` over the tracked altitude."""
    session_id, session = _open(engine, region_id)
    try:
        ctx = session.cache.get(region_id)
        session._frame_width, session._hfov = 256, HFOV_DEG
        scale = 500.0 / altitude_from_scale(1.0, ctx.grid.gsd_m, 256, HFOV_DEG)  # 500 m above ground
        session._remember(ctx, _hyp(90.0, scale), 10.0)
        session._remember(ctx, _hyp(90.0, scale * 0.8), 11.0)
        altitude = altitude_from_scale(scale * 0.8, ctx.grid.gsd_m, 256, HFOV_DEG)
        assert session._log_scale_rate == pytest.approx(-session.config.max_climb_mps / altitude)
        assert 0.02 < -session._log_scale_rate < 0.05  # not the 0.22 / s the two scales say
    finally:
        engine.close_session(session_id)



def test_a_coasting_frame_keeps_the_assumed_attitudes_share_of_its_radius(engine: Engine, region_id: str) -> None:
    """Without the station's roll and pitch the nadir may lie the assumed tilt away from the image centre, whether
    or not the frame matched: the radius of a coasting frame holds that share as a matched frame's does."""
    session_id, session = _open(engine, region_id)
    try:
        ctx = session.cache.get(region_id)
        cfg = session.engine_config.attitude
        session._frame_view = frame_view(np.zeros((192, 256, 3), np.uint8), HFOV_DEG, None, "assumed",
                                         cfg.assumed_sigma_deg, cfg)  # a frame sent without roll and pitch
        session._frame_width, session.state, session.scale_est = 256, "tracking", 0.5
        session.filter.reset(0.0, 0.0, 0.0, 1.0)
        reported = session._filtered_fix(ctx, Fix("no_match", region_id, "EPSG:32614"), False)
        tilt_m = SIGMA_95 * session._frame_view.attitude_sigma_m(0.5 * ctx.grid.gsd_m)
        assert tilt_m > 10.0 * session.filter.position_sigma
        assert reported.uncertainty_m == pytest.approx(math.hypot(session.filter.position_sigma * 2.4477, tilt_m),
                                                       rel=1e-3)
    finally:
        engine.close_session(session_id)


def _textured_ground(seed: int) -> np.ndarray:
    """420 x 700 px of blurred noise (texture every correlation can follow), RGB."""
    rng = np.random.default_rng(seed)
    gray = cv2.GaussianBlur(rng.normal(128, 50, (420, 700)).astype(np.float32), (0, 0), 2.0).clip(0, 255)
    return np.dstack([gray.astype(np.uint8)] * 3)


def _strip(ground: np.ndarray, x: int) -> np.ndarray:
    """The 96 px square of the ground `x` px east of the first."""
    return np.ascontiguousarray(ground[80:176, 100 + x : 196 + x])


def test_without_telemetry_an_outlier_step_moves_the_hypotheses_but_not_the_filter(engine: Engine,
                                                                                   region_id: str) -> None:
    """A step measured in the track's own heading and scale is taken as it is (the hypotheses and the window go
    by it), but one that departs from the recent motion like no aircraft does gives the filter no velocity: a
    filter that does not know its velocity yet (just locked, or long coasting) would take it whole."""
    ground = _textured_ground(5)
    session_id, session = _open(engine, region_id)
    try:
        ctx = session.cache.get(region_id)
        gsd = ctx.grid.gsd_m
        session.state = "tracking"
        session.filter.reset(0.0, 0.0, 0.0, 5.0)
        odometry = []
        for k, x in enumerate((0, 4, 8, 12, 16, 28)):  # 4 px (20 m) a second, then 12 px in one
            if k == 5:
                session.filter.reset(0.0, 0.0, 4.0, 5.0)  # a fresh lock: the filter's velocity is unknown
            image = _strip(ground, x)  # 96 px: a step's sigma 1.4 px
            hyp = Hypothesis(image, 0.0, 1.0, heading_known=False, scale_known=False)
            session._odometry_step(ctx, hyp, float(k), session._frame_view)
            odometry.append(float(session.odometry[0]))
        assert odometry[4] == pytest.approx(16.0 * gsd, rel=0.05)
        assert odometry[5] - odometry[4] == pytest.approx(12.0 * gsd, rel=0.05)  # the outlier is integrated
        assert np.allclose(session.filter.state[2:], 0.0)  # type: ignore[index]  # but gives the filter nothing
    finally:
        engine.close_session(session_id)


def test_a_step_refused_as_an_outlier_starts_a_new_key(engine: Engine, region_id: str) -> None:
    """With the station's heading and altitude, a step the outlier test refuses is dead-reckoned, and its frame
    becomes the key: keyed from the older frame, the next step would carry the refused motion back in."""
    ground = _textured_ground(6)
    session_id, session = _open(engine, region_id)
    try:
        ctx = session.cache.get(region_id)
        session._keyed.cfg = replace(session._keyed.cfg, key_max_share=0.9)  # no new key for the overlap's sake
        keys, images = [], []
        for k, x in enumerate((0, 4, 8, 12, 28, 32)):  # 4 px a second, then 16 px in one, then 4 px again
            image = _strip(ground, x)
            images.append(image)
            session._odometry_step(ctx, Hypothesis(image, 0.0, 1.0, heading_known=True, scale_known=True), float(k),
                                   session._frame_view)
            keys.append(session._keyed.key)
        assert keys[3] is images[0]  # steps 1-3 measured from the first frame
        assert keys[4] is images[4]  # the refused step's frame is the new key ...
        assert keys[5] is images[4]  # ... and the next step is measured from it
        assert float(session._motion.trusted[1][0]) == pytest.approx(4.0 * ctx.grid.gsd_m, rel=0.1)  # type: ignore[index]
    finally:
        engine.close_session(session_id)


def test_the_keyed_chain_restarts_when_the_frames_normalisation_changes(engine: Engine, region_id: str) -> None:
    """Without the station's heading and altitude the frames are normalised with the default hypotheses until a
    lock, then with each track's estimates: a change of that basis starts a new chain, its absence keeps it."""
    session_id, session = _open(engine, region_id)
    try:
        key = np.zeros((8, 8, 3), np.uint8)
        session._told_pose = False
        session._key_on(session._normalised_with())
        session._keyed.anchor(key)
        session._key_on(session._normalised_with())  # still the default hypotheses
        assert session._keyed.key is key and not session._keyed.restart
        session.state, session.heading_est, session.scale_est = "tracking", 30.0, 1.0
        session._key_on(session._normalised_with())  # a lock: the track's estimates now
        assert session._keyed.key is None and session._keyed.restart
        session._keyed.anchor(key)
        session._tracks_started += 1  # another track's estimates
        session._key_on(session._normalised_with())
        assert session._keyed.key is None and session._keyed.restart
        session._keyed.anchor(key)
        session._told_pose = True  # the station tells heading and altitude again
        session._key_on(session._normalised_with())
        assert session._keyed.key is None and session._keyed.restart
    finally:
        engine.close_session(session_id)


@pytest.mark.parametrize(("young", "at_least_m"), [(True, 50.0), (False, 0.0)])
def test_a_young_tracks_radius_holds_how_far_the_frame_moved_its_filter(engine: Engine, region_id: str,
                                                                         young: bool, at_least_m: float) -> None:
    """Just after a lock a precise fix 53 m from the prediction pulls the filter there and shrinks its radius to
    metres; if the fix is the wrong one the truth lies back at the prediction, so a young track reports a radius
    that reaches it. An established track keeps the filter's own radius."""
    session_id, session = _open(engine, region_id)
    try:
        ctx = session.cache.get(region_id)
        session.state = "tracking"
        session.filter.reset(0.0, 0.0, 0.0, 30.0)  # a lock: its gate-wide sigma
        session._prior = np.array([0.0, 0.0])
        assert session.filter.update(np.array([53.0, 0.0]), 0.8)
        fix = Fix("ok", region_id, "EPSG:32614", x=53.0, y=0.0, lat=0.0, lon=0.0, confidence=0.9, uncertainty_m=2.0)
        reported = session._filtered_fix(ctx, fix, True, young)
        assert reported.uncertainty_m is not None
        assert reported.uncertainty_m >= at_least_m
        assert reported.uncertainty_m < 10.0 or young
    finally:
        engine.close_session(session_id)
