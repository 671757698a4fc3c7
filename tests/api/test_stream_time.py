"""The stream refuses a frame whose capture time the filter cannot use, and leaves the session as it was."""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest
from support import ServerThread
from viewer.flight import flight_frames

from app.client import Client
from app.config import Settings
from app.localize.engine import Engine
from app.store.models import Region


@pytest.fixture(scope="module")
def server(naip_region: tuple[Settings, Region]) -> Iterator[ServerThread]:
    with ServerThread(naip_region[0]) as running:
        yield running


@pytest.mark.parametrize("bad_t", [math.nan, math.inf, -math.inf, 1e13, "decreasing", "repeated"])
def test_stream_refuses_a_capture_time_the_filter_cannot_use(
        bad_t: float | str, server: ServerThread, naip_region: tuple[Settings, Region]) -> None:
    _, region = naip_region
    (first, jpeg), (second, jpeg2) = flight_frames(2)
    engine: Engine = server.server.config.app.state.services.engine
    with Client(f"http://127.0.0.1:{server.port}", timeout=60) as vnps, vnps.stream(region.id) as stream:
        header = {k: v for k, v in first.items() if k != "type"}
        taken = stream.send(header | {"seq": 0, "t": 10.0}, jpeg)
        t = {"decreasing": 9.0, "repeated": 10.0}.get(bad_t, bad_t) if isinstance(bad_t, str) else bad_t
        refused = stream.send(header | {"seq": 1, "t": t}, jpeg)
        frames = engine.sessions[stream.session_id].frames
        later = stream.send({k: v for k, v in second.items() if k != "type"} | {"seq": 2, "t": 11.0}, jpeg2)
    assert taken["type"] == "fix" and later["type"] == "fix" and later["seq"] == 2
    assert (refused["type"], refused["code"], refused["seq"]) == ("error", "invalid_input", 1), refused
    assert "t must" in refused["message"]
    assert frames == 1  # the refused frame left the session as it was
