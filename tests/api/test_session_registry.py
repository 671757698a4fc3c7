"""`GET /v1/sessions` across API processes on one database (here two servers on one SQLite file): a stream held
by one is listed by the other with its owner and summary, closed when it ends; registry writes stay bounded."""

from __future__ import annotations

import time
from contextlib import closing
from typing import Any

import httpx
from support import ServerThread

from api.test_stream import client, flight, frame_header  # noqa: F401  (flight is a fixture)
from app.api.session_registry import SessionMirror
from app.config import Settings
from app.localize.engine import Engine
from app.runtime.encoder import Encoders
from app.sim.flight import SimFrame
from app.store import open_stores
from app.store.models import Region, SessionRecord


class CountingRegistry:
    """A registry that only counts and keeps what it is asked to write."""

    lease_s = 30.0

    def __init__(self) -> None:
        self.records: list[tuple[SessionRecord, bool]] = []
        self.beats = 0

    def record(self, session: SessionRecord, closed: bool = False) -> None:
        self.records.append((session, closed))

    def beat(self, instance: str) -> int:
        self.beats += 1
        return 0

    def close_instance(self, instance: str) -> int:
        return 0

    def list_sessions(self, exclude_instance: str | None = None, limit: int = 500) -> list[SessionRecord]:
        return []

    def get_session(self, session_id: str) -> SessionRecord | None:
        return None

    def prune(self, keep_s: float) -> int:
        return 0


def mirror_of_server(server: ServerThread) -> SessionMirror:
    """The session mirror of a running test server's app."""
    app: Any = server.server.config.app
    mirror: SessionMirror = app.state.session_mirror
    return mirror


def sessions_of(port: int) -> list[dict[str, Any]]:
    """`GET /v1/sessions` of the server on `port`."""
    r = httpx.get(f"http://127.0.0.1:{port}/v1/sessions", timeout=30)
    assert r.status_code == 200, r.text
    return list(r.json())


def test_mirror_writes_at_most_once_a_second_per_session(naip_region: tuple[Settings, Region],
                                                         encoders: Encoders) -> None:
    settings, region = naip_region
    registry = CountingRegistry()
    mirror = SessionMirror(registry, "proc-a", min_interval_s=0.2)
    with closing(open_stores(settings)) as stores:
        _, session = Engine(settings, stores.regions, encoders).open_session(region.id)
    mirror.opened("s1", session)
    assert registry.records[0][0].region_id == region.id and registry.records[0][0].state == "initializing"
    writes = [mirror.updated("s1", session) for _ in range(200)]  # a burst of fixes within a few ms
    assert sum(writes) == 0 and len(registry.records) == 1
    time.sleep(0.25)
    assert mirror.updated("s1", session) and len(registry.records) == 2
    mirror.beat({})  # the engine no longer has it (expired while idle): closed in the registry
    assert registry.records[-1][1] is True and registry.records[-1][0].id == "s1" and registry.beats == 1
    assert mirror.open_ids() == set() and not mirror.updated("s1", session)


def test_a_stream_on_one_server_is_listed_by_another(naip_region: tuple[Settings, Region],
                                                      flight: list[SimFrame]) -> None:  # noqa: F811
    settings, region = naip_region
    with ServerThread(settings) as a, ServerThread(settings) as b:
        mirror_a, mirror_b = mirror_of_server(a), mirror_of_server(b)
        assert mirror_a.instance != mirror_b.instance
        writes: list[bool] = []
        record = mirror_a.registry.record

        def counted(session: SessionRecord, closed: bool = False) -> None:
            writes.append(closed)
            record(session, closed)

        mirror_a.registry.record = counted  # type: ignore[method-assign]
        with client(a) as vnps, vnps.stream(region.id) as stream:
            session_id = stream.hello["session_id"]
            started = time.monotonic()
            fixes = [stream.send(frame_header(seq, frame), frame.jpeg) for seq, frame in enumerate(flight)]
            streamed_s = time.monotonic() - started
            time.sleep(1.1)
            late = frame_header(len(flight), flight[-1]) | {"t": flight[-1].pose.t + 1.5}
            fixes.append(stream.send(late, flight[-1].jpeg))  # a write is due
            [live] = [s for s in sessions_of(b.port) if s["id"] == session_id]
            [own] = [s for s in sessions_of(a.port) if s["id"] == session_id]
        assert all(f["type"] == "fix" for f in fixes), fixes[-1]
        assert live["live"] is True and live["instance"] == mirror_a.instance and live["region_id"] == region.id
        assert live["frames"] == len(flight) + 1 and live["state"] == fixes[-1]["status"]
        assert live["last_fix"] is not None and live["gnss"] is None
        assert own["instance"] == mirror_a.instance and own["frames"] == live["frames"]
        one = httpx.get(f"http://127.0.0.1:{b.port}/v1/sessions/{session_id}", timeout=30).json()
        assert one["id"] == session_id and one["instance"] == mirror_a.instance
        deadline = time.monotonic() + 10
        while [s["live"] for s in sessions_of(b.port) if s["id"] == session_id] != [False]:
            assert time.monotonic() < deadline, "the closed session is still listed live by the other server"
            time.sleep(0.05)
        # one write at open, one at close, at most one a second in between (plus the one made due by the pause)
        assert writes.count(True) == 1 and len(writes) <= 2 + int(streamed_s) + 2, (writes, streamed_s)
        # the track is the owner's: the other server says where the session lives, not a stale copy
        assert httpx.get(f"http://127.0.0.1:{b.port}/v1/sessions/{session_id}/track", timeout=30).status_code == 404
        assert httpx.get(f"http://127.0.0.1:{a.port}/v1/sessions/{session_id}/track", timeout=30).status_code == 200
