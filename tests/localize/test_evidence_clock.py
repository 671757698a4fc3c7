"""Evidence per span of flight, not per frame: a 10 Hz stream locks on the flight a slower one needs, and its
tracked measurements weigh what independent ones would."""

from __future__ import annotations

import math
from typing import Any

import pytest

from app.config import Settings
from app.localize import session as session_module
from app.localize.config import DEFAULT
from app.localize.engine import Engine
from app.localize.evidence_clock import EvidenceClock
from app.localize.session import StreamSession
from app.runtime.encoder import Encoders
from app.store import Stores
from app.store.models import Region

from .imagery import Raster, stream_through


def test_steps_are_frames_at_least_the_interval_apart() -> None:
    clock = EvidenceClock(1.0)
    ticks = [clock.tick(i * 0.1) for i in range(25)]  # 0.1 s added up: 0.9999999999999999 counts as 1 s
    assert [i for i, step in enumerate(ticks) if step] == [0, 10, 20]
    assert clock.steps == 3 and clock.last_t == pytest.approx(2.0)
    slow = EvidenceClock(1.0)
    assert all(slow.tick(float(t)) for t in (0, 1, 2, 4, 6.5))  # a frame a second or slower: every frame


def test_a_10_hz_stream_searches_once_a_step_and_locks_after_min_support_steps(
    naip_region: tuple[Settings, Region], naip_stores: Stores, encoders: Encoders, map_2020: Raster,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    engine = Engine(naip_region[0], naip_stores.regions, encoders)
    every = DEFAULT.lock.observe_every_s
    frames = map_2020.flight(120, length_m=400.0, seed=5, fps=10.0)
    searched: list[float] = []  # capture times of the whole-region searches while not tracking
    session_id, session = engine.open_session(naip_region[1].id)
    assert isinstance(session, StreamSession)
    original = session_module.localize_once

    def counting(*args: Any, **kwargs: Any) -> Any:
        if session.state != "tracking":
            searched.append(session._clock.last_t or 0.0)
        return original(*args, **kwargs)

    monkeypatch.setattr(session_module, "localize_once", counting)
    try:
        results = stream_through(session, frames)
    finally:
        engine.close_session(session_id)
    states, matches = [r.state for r in results], [r.fix.status for r in results]
    first_lock = states.index("tracking")
    print(f"searched at {searched}; locked at frame {first_lock}; states {states}")
    assert first_lock <= 10 * every * (DEFAULT.lock.min_support + 3)  # it still locks, within a few steps
    # a lock rests on min_support steps of evidence (each a span of flight), not on as many frames
    assert frames[first_lock].pose.t >= (DEFAULT.lock.min_support - 1) * every - 1e-6
    steps = {round(t, 3) for t in searched}
    assert len(steps) >= DEFAULT.lock.min_support - 1
    assert all(b - a >= every - 1e-6 for a, b in zip(sorted(steps), sorted(steps)[1:], strict=False))
    # the frames between steps answer without a search while not tracking
    assert all(m == "no_match" for s, m, f in zip(states, matches, frames, strict=True)
               if s != "tracking" and round(f.pose.t, 3) not in steps)


def test_measurements_closer_than_a_step_weigh_their_share(
    naip_region: tuple[Settings, Region], naip_stores: Stores, encoders: Encoders,
) -> None:
    engine = Engine(naip_region[0], naip_stores.regions, encoders)
    session_id, session = engine.open_session(naip_region[1].id)
    assert isinstance(session, StreamSession)
    try:
        assert session._per_step(3.0, 10.0) == 3.0  # the first one
        assert session._per_step(3.0, 10.1) == pytest.approx(3.0 * math.sqrt(10.0))  # ten a second: each 1/10
        assert session._per_step(3.0, 10.6) == pytest.approx(3.0 * math.sqrt(2.0))
        assert session._per_step(3.0, 11.6) == 3.0  # a step or more apart: independent
    finally:
        engine.close_session(session_id)


def _missing_on(monkeypatch: pytest.MonkeyPatch, session: StreamSession, frames: set[int]) -> None:
    """Make the tracked frames numbered in `frames` (1-based, `session.frames`) find no dense placement."""
    original = session_module.place

    def place(*args: Any, **kwargs: Any) -> Any:
        return None if session.frames in frames else original(*args, **kwargs)

    monkeypatch.setattr(session_module, "place", place)


@pytest.mark.parametrize("span_missed", [False, True])
def test_a_young_10_hz_track_unlocks_on_a_missed_step_not_on_a_missed_frame(
    naip_region: tuple[Settings, Region], naip_stores: Stores, encoders: Encoders, map_2020: Raster,
    monkeypatch: pytest.MonkeyPatch, span_missed: bool,
) -> None:
    engine = Engine(naip_region[0], naip_stores.regions, encoders)
    frames = map_2020.flight(90, length_m=300.0, seed=5, fps=10.0)
    session_id, session = engine.open_session(naip_region[1].id)
    assert isinstance(session, StreamSession)
    try:
        results = []
        for f in frames:
            results.append(stream_through(session, [f])[0])
            if results[-1].state == "tracking" and len(results) > 1 and results[-2].state != "tracking":
                lock = len(results)  # session.frames of the frame that locked
                after = range(lock + 1, lock + 6) if span_missed else range(lock + 2, lock + 40, 5)
                _missing_on(monkeypatch, session, set(after))  # a whole step's span, or one frame in each
                break
        rest = stream_through(session, frames[len(results):])
    finally:
        engine.close_session(session_id)
    states = [r.state for r in rest]
    print(f"locked at frame {lock}; after it {states}")
    young = states[:40]
    if span_missed:  # nothing matched for a whole step: the young track is not vouched for any more
        assert "initializing" in young[:8]
    else:  # one missed frame in each step's span: the step still matched, the track holds
        assert all(s == "tracking" for s in young), young
