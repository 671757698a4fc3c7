"""How often a tracked frame's heading and scale are polished."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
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

EVERY = 3


def test_with_told_heading_and_altitude_a_track_refines_every_nth_frame(
    naip_region: tuple[Settings, Region], naip_stores: Stores, encoders: Encoders, map_2020: Raster,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    config = replace(DEFAULT, stream=replace(DEFAULT.stream, refine_every_told=EVERY))
    engine = Engine(naip_region[0], naip_stores.regions, encoders, config=config)
    frames = map_2020.flight(34, length_m=40 * 15.0)
    refined: list[int] = []
    original = session_module.refine
    session_id, session = engine.open_session(naip_region[1].id)
    assert isinstance(session, StreamSession)

    def counting(*args: Any, **kwargs: Any) -> Any:
        if session.state == "tracking":
            refined.append(session.frames)
        return original(*args, **kwargs)

    monkeypatch.setattr(session_module, "refine", counting)
    try:
        tracked = [r.state == "tracking" for r in stream_through(session, frames)]
        assert not session._refine_due() or session.frames - refined[-1] >= EVERY
        session._told_pose = False
        assert session._refine_due()  # the track's own heading and scale are polished on every frame
    finally:
        engine.close_session(session_id)
    print(f"tracked {sum(tracked)} of {len(frames)} frames, refined on frames {refined}")
    assert sum(tracked) >= 10
    assert len(refined) >= 3
    assert np.all(np.diff(refined) >= EVERY)  # never two refinements closer than the cadence
    assert len(refined) <= sum(tracked) // EVERY + 1
