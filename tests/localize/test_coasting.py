"""A fast stream's tracked frames between registrations: they coast on odometry, honestly, and cost less."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import pytest

from app.config import Settings
from app.localize.config import DEFAULT
from app.localize.engine import Engine
from app.localize.session import StreamSession
from app.runtime.encoder import Encoders
from app.store import Stores
from app.store.models import Region

from .imagery import Raster, stream_through


def _streamed(engine: Engine, region_id: str, frames: list[Any], monkeypatch: pytest.MonkeyPatch,
              ) -> tuple[list[Any], list[int]]:
    """The frames through a new session: their results and the indices of the frames registered while tracking."""
    session_id, session = engine.open_session(region_id)
    assert isinstance(session, StreamSession)
    registered: list[int] = []
    original = session._track

    def counting(*args: Any, **kwargs: Any) -> Any:
        registered.append(session.frames - 1)
        return original(*args, **kwargs)

    monkeypatch.setattr(session, "_track", counting)
    try:
        return stream_through(session, frames), registered
    finally:
        engine.close_session(session_id)


def test_a_10_hz_track_registers_every_register_interval_and_coasts_between(
    naip_region: tuple[Settings, Region], naip_stores: Stores, encoders: Encoders, map_2020: Raster,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    engine = Engine(naip_region[0], naip_stores.regions, encoders)
    frames = map_2020.flight(120, length_m=400.0, seed=5, fps=10.0)
    results, registered = _streamed(engine, naip_region[1].id, frames, monkeypatch)
    tracked = [i for i, r in enumerate(results) if r.state == "tracking"]
    coasted = [i for i in tracked if i not in registered and i - 1 in tracked]  # not the frames that locked
    print(f"tracked {len(tracked)}, registered {len(registered)}: {registered}")
    assert len(tracked) >= 60
    per_interval = round(DEFAULT.stream.register_every_s * 10)  # frames of the 10 Hz stream per interval (2)
    # about one registration per interval (more where a frame missed), not every frame
    assert len(coasted) >= 0.7 * len(tracked) * (1 - 1 / per_interval)
    for i in coasted:  # a coasting frame claims the filter's position, not a match, inside its growing radius
        r, truth = results[i], frames[i].pose
        assert not r.accepted and r.fix.status == "no_match" and r.fix.method == "odometry"
        assert r.fix.x is not None and r.fix.y is not None and r.fix.uncertainty_m is not None
        assert r.fix.confidence > 0.0  # the last registered frame's
        error = math.hypot(r.fix.x - truth.x, r.fix.y - truth.y)
        assert error <= max(50.0, 3.0 * r.fix.uncertainty_m), f"frame {i}: {error:.1f} m, u {r.fix.uncertainty_m}"
        assert r.fix.uncertainty_m >= results[i - 1].fix.uncertainty_m - 1e-6  # it only grows while coasting
    runs = [b - a for a, b in zip(registered, registered[1:], strict=False) if a in tracked and b in tracked]
    assert runs and max(runs) <= per_interval  # never longer than the interval without a registration


def test_a_stream_slower_than_the_interval_registers_every_tracked_frame(
    naip_region: tuple[Settings, Region], naip_stores: Stores, encoders: Encoders, map_2020: Raster,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    engine = Engine(naip_region[0], naip_stores.regions, encoders)
    frames = map_2020.flight(24, length_m=24 * 15.0 + 30.0, seed=5)  # 2 frames a second
    results, registered = _streamed(engine, naip_region[1].id, frames, monkeypatch)
    tracked = [i for i, r in enumerate(results) if r.state == "tracking"]
    assert len(tracked) >= 10
    following = {i for i in tracked if i - 1 in tracked}  # the frames that locked are the bank's
    assert following and following <= set(registered)  # none coasts


def test_a_stream_without_the_filter_has_nothing_to_coast_on(
    naip_region: tuple[Settings, Region], naip_stores: Stores, encoders: Encoders, map_2020: Raster,
) -> None:
    engine = Engine(naip_region[0], naip_stores.regions, encoders)
    frames = map_2020.flight(24, length_m=24 * 15.0 + 30.0, seed=5)
    session_id, session = engine.open_session(naip_region[1].id)
    assert isinstance(session, StreamSession)
    try:
        results = stream_through(session, frames)
        assert results[-1].state == "tracking" and results[-1].accepted
        t = frames[-1].pose.t + 0.1  # a 10 Hz frame right after a registered one
        assert not session._registers_now(t)  # with the filter: it coasts
        session.config = replace(session.config, use_filter=False)
        assert session._registers_now(t)  # without: every frame is its own measurement
    finally:
        engine.close_session(session_id)
