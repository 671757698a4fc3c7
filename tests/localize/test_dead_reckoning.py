"""A lost track's relocalization must lie where its odometry has carried the last fix, not anywhere the
aircraft could have flown at full speed."""

from __future__ import annotations

import numpy as np
import pytest

from app.config import Settings
from app.localize import session as session_module
from app.localize.dead_reckoning import DeadReckoning
from app.localize.engine import Engine
from app.localize.frame import Telemetry, decode_image
from app.localize.session import StreamSession
from app.runtime.encoder import Encoders
from app.sim.flight import SimFrame
from app.store import Stores
from app.store.models import Region

from .imagery import Raster, stream_through


def test_the_reach_grows_with_the_distance_flown_and_the_blind_time() -> None:
    dr = DeadReckoning(np.array([100.0, 200.0]), 10.0, np.array([5.0, 5.0]))
    for _ in range(10):
        dr.advance(np.array([3.0, 4.0]), True, 0.5)  # 5 m a step, measured
    dr.advance(np.array([3.0, 4.0]), False, 0.5)  # dead-reckoned: counted in the distance and as blind time
    dr.advance(None, False, 1.0)  # no step at all
    assert dr.flown_m == pytest.approx(55.0) and dr.blind_s == pytest.approx(1.5)
    odometry = np.array([5.0 + 33.0, 5.0 + 44.0])
    assert dr.position(odometry) == pytest.approx([133.0, 244.0])
    assert dr.reach_m(0.1, 20.0) == pytest.approx(10.0 + 5.5 + 30.0)
    reach = 45.5 + 4.0 + 50.0  # ... plus the new fix's radius and the slack
    assert dr.allows(np.array([133.0 + reach - 0.1, 244.0]), 4.0, odometry, 0.1, 20.0, 50.0)
    assert not dr.allows(np.array([133.0 + reach + 0.1, 244.0]), 4.0, odometry, 0.1, 20.0, 50.0)


def test_a_lost_track_does_not_relock_on_a_look_alike_its_odometry_rules_out(
    naip_region: tuple[Settings, Region], naip_stores: Stores, encoders: Encoders, map_2020: Raster,
) -> None:
    engine = Engine(naip_region[0], naip_stores.regions, encoders)
    frames = map_2020.flight(30, length_m=30 * 15.0 + 30.0, seed=5)  # 2 frames a second, 30 m/s
    session_id, session = engine.open_session(naip_region[1].id)
    assert isinstance(session, StreamSession)
    try:
        results = stream_through(session, frames)
        assert results[-1].state == "tracking" and session._reckoning is not None and session._told_pose
        last, when = session._last_good  # type: ignore[misc]
        carried = session._reckoning.position(session.odometry)
        t = when + 3.0  # 3 s later: 90 m flown at full speed reach 360 m (120 m/s), odometry much less
        heading = carried - last
        away = np.array([-heading[1], heading[0]]) / max(float(np.hypot(*heading)), 1e-9)  # across the track
        near, far = carried + 60.0 * away, carried + 420.0 * away
        assert session._reachable(near, 10.0, t)
        assert not session._reachable(far, 10.0, t)  # a look-alike 420 m off: within full speed, not odometry
        session._told_pose = False  # without the station's heading and altitude only the speed bound holds
        assert session._reachable(far, 10.0, t)
    finally:
        engine.close_session(session_id)


def test_a_lost_track_searches_where_it_can_be_and_relocks_there(
    naip_region: tuple[Settings, Region], naip_stores: Stores, encoders: Encoders, map_2020: Raster,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """After an established track is lost, every search (relocalization, a young track's challenge) is bounded to
    the dead-reckoned reach, and the true place found there relocks on matches too weak for a one-shot (dense
    scores of 0.12-0.16 over these cross-year fields). Searched over the whole region, this flight's frames find
    look-alikes 1.2-3 km off instead, which the reach rejects: the track stayed lost for all 30 frames."""
    engine = Engine(naip_region[0], naip_stores.regions, encoders)
    frames = map_2020.flight(64, length_m=64 * 15.0 + 30.0, seed=5)  # 2 frames a second, 30 m/s
    session_id, session = engine.open_session(naip_region[1].id)
    assert isinstance(session, StreamSession)
    searches: list[tuple[tuple[float, float, float] | None, SimFrame]] = []  # each search's prior, its frame
    real = session_module.localize_once
    now: list[SimFrame] = []

    def spy(*args: object, **kwargs: object) -> object:
        searches.append((args[5], now[-1]))  # type: ignore[arg-type]
        return real(*args, **kwargs)  # type: ignore[arg-type]

    try:
        stream_through(session, frames[:34])
        assert session.state == "tracking" and session._track_fixes >= session.config.established_fixes
        session._lose()  # as if the track had coasted out: the established track's dead reckoning stays
        assert session._anchor is not None
        monkeypatch.setattr(session_module, "localize_once", spy)
        grid = session.context.grid  # type: ignore[union-attr]
        diagonal = float(np.hypot(grid.width, grid.height)) * grid.gsd_m
        cell_m = grid.cell_px * grid.gsd_m
        results = []
        for f in frames[34:]:
            now.append(f)
            results += stream_through(session, [f])
        assert searches, "the lost track searched no frame"
        for prior, f in searches:  # bounded, and the truth inside (a window vote's prior is one cell wide)
            assert prior is not None and prior[2] < diagonal / 4
            assert prior[2] <= cell_m + 1e-6 or float(np.hypot(prior[0] - f.pose.x, prior[1] - f.pose.y)) < prior[2]
        claimed = [(r.fix, f.pose) for r, f in zip(results, frames[34:], strict=True) if r.state == "tracking"]
        assert len(claimed) >= 3  # 4 here, 4-17 m off
        for fix, pose in claimed:  # none misleading
            assert fix.x is not None and fix.y is not None and fix.uncertainty_m is not None
            assert float(np.hypot(fix.x - pose.x, fix.y - pose.y)) <= max(50.0, 3.0 * fix.uncertainty_m)
        carried = session._anchor.position(session.odometry)
        session._last_good = None  # as after a young track was lost: the established track's reach still holds
        assert not session._reachable(carried + np.array([3000.0, 0.0]), 10.0, frames[-1].pose.t)
        assert session._reachable(carried, 10.0, frames[-1].pose.t)
        ctx = session.context
        assert ctx is not None
        anchor, weak_reach = session._anchor, session.engine_config.lock.bounded_weak_reach_m
        anchor.flown_m = anchor.blind_s = 0.0  # the reach is then the anchor's own radius
        anchor.origin_radius_m = weak_reach - 1.0
        bound = session._search_bound(ctx)
        assert bound is not None and bound[2] == pytest.approx(weak_reach - 1.0 + session.config.reach_slack_m + cell_m)
        assert session._weak_counts(bound)  # weak matches count in a small disc
        anchor.origin_radius_m = weak_reach + 1.0
        assert not session._weak_counts(session._search_bound(ctx))  # not in a wide one
        assert not session._weak_counts(None)  # nor in a whole-region search
        extra = map_2020.flight(66, length_m=66 * 15.0 + 30.0, seed=5)[-1]  # the station stops sending its pose
        session.process(decode_image(extra.jpeg), Telemetry(None, None, 60.0), extra.pose.t)
        assert session._anchor is None and session._reckoning is None
        assert session._search_bound(session.context) is None  # type: ignore[arg-type]
    finally:
        engine.close_session(session_id)
