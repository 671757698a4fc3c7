"""Keypoint fits on a stream whose imagery never lets them hold: tried less and less, never given up."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import pytest

from app.config import Settings
from app.localize import session as session_module
from app.localize.config import DEFAULT
from app.localize.engine import Engine
from app.localize.session import StreamSession
from app.runtime.encoder import Encoders
from app.store import Stores
from app.store.models import Region

from .imagery import Raster, stream_through

AFTER, EVERY, MAX_EVERY = 4, 5, 20


def test_cross_year_tracking_tries_keypoints_only_every_nth_frame_once_they_never_fitted(
    naip_region: tuple[Settings, Region], naip_stores: Stores, encoders: Encoders, map_2020: Raster,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    metric = replace(DEFAULT.metric, unproven_after=AFTER, unproven_retry_every=EVERY, unproven_retry_max_every=MAX_EVERY,
                     failures_before_backoff=1, lost_retry_every=2)
    engine = Engine(naip_region[0], naip_stores.regions, encoders, config=replace(DEFAULT, metric=metric))
    frames = map_2020.flight(40, length_m=40 * 15.0 + 30.0, seed=5)
    tried: list[int] = []  # tracked frames that described themselves with keypoints
    session_id, session = engine.open_session(naip_region[1].id)
    assert isinstance(session, StreamSession)
    original = session_module.frame_features

    def counting(*args: Any, **kwargs: Any) -> Any:
        tried.append(session.frames)
        return original(*args, **kwargs)

    monkeypatch.setattr(session_module, "frame_features", counting)
    try:
        states = [r.state for r in stream_through(session, frames)]
        assert session.context is not None and session.context.features is not None  # the map has keypoints
        fits = session._metric_fits
        unproven = session._keypoints_unproven()
        retries = session._metric_tries - AFTER
        searches = [session._search_metric_due() for session.frames in range(100, 121)]
        session._metric_fits = 1  # one fit anywhere on the stream: back to the usual back-off
        usual = [session._metric_due(session.context) for session.frames in range(100, 104)]
        searches_after_a_fit = [session._search_metric_due() for session.frames in range(100, 106)]
    finally:
        engine.close_session(session_id)
    print(f"states {states}; keypoints tried on tracked frames {tried}")
    assert states.count("tracking") >= 20
    assert fits == 0 and unproven  # cross-year NAIP: the keypoints never fit
    late = tried[AFTER:]
    assert len(late) >= 2, "tried again after the back-off"
    # the interval doubles with each failed retry: 5, 10, 20, then 20 (the cap)
    assert all(frame % min(EVERY << k, MAX_EVERY) == 0 for k, frame in enumerate(late)), late
    last_tracked = max(i + 1 for i, state in enumerate(states) if state == "tracking")  # frames count from 1
    assert len(late) < len(range(late[0], last_tracked + 1, EVERY))  # fewer than at a fixed interval
    assert retries == len(late)
    assert usual == [True, False, True, False]  # every lost_retry_every = 2nd frame after a failure
    # a whole-region search (relocalization, challenge) fits its dense winner on the same cadence, else always
    every = min(EVERY << retries, MAX_EVERY)
    assert searches == [frame % every == 0 for frame in range(100, 121)] and sum(searches) == 1 + 20 // every
    assert all(searches_after_a_fit)
