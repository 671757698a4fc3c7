"""The shared session registry: what one process records, another lists; rows past the lease are closed;
a process only writes its own rows; old rows are pruned."""

from __future__ import annotations

import time

from app.config import Settings
from app.store import Stores, open_stores
from app.store.models import SessionRecord
from store.backends import run_sql


def record(session_id: str, instance: str, frames: int = 0, state: str = "initializing") -> SessionRecord:
    """A session summary as an API process records it."""
    return SessionRecord(id=session_id, region_id="r1", instance=instance, state=state, frames=frames,
                         heading_deg=30.0, uncertainty_m=4.5,
                         last_fix={"t": 1.5, "lat": 47.1, "lon": -99.2, "state": state, "confidence": 0.8},
                         opened_at=time.time())


def test_a_session_recorded_by_one_process_is_listed_by_another(settings: Settings, stores: Stores) -> None:
    other = open_stores(settings)  # its own connection(s), as another process has
    try:
        other.sessions.record(record("s-b", "proc-b", frames=3, state="tracking"))
        stores.sessions.record(record("s-a", "proc-a"))
        listed = {s.id: s for s in stores.sessions.list_sessions()}
        assert set(listed) == {"s-a", "s-b"}
        b = listed["s-b"]
        assert (b.instance, b.region_id, b.state, b.frames, b.live) == ("proc-b", "r1", "tracking", 3, True)
        assert b.heading_deg == 30.0 and b.uncertainty_m == 4.5 and b.last_fix is not None
        assert b.last_fix["lat"] == 47.1 and b.closed_at is None
        assert [s.id for s in stores.sessions.list_sessions(exclude_instance="proc-a")] == ["s-b"]

        moved = record("s-b", "proc-b", frames=5, state="tracking")
        moved.region_id = "r2"  # a stream handed over to a neighbouring region
        other.sessions.record(moved)
        got = stores.sessions.get_session("s-b")
        assert got is not None and got.region_id == "r2" and got.frames == 5
        other.sessions.record(record("s-b", "proc-b", frames=9, state="lost"), closed=True)
        got = stores.sessions.get_session("s-b")
        assert got is not None and got.frames == 9 and got.state == "lost" and not got.live
        assert got.closed_at is not None and got.closed_at >= got.opened_at
        assert stores.sessions.get_session("nope") is None
    finally:
        other.close()


def test_only_the_owner_writes_its_rows(stores: Stores) -> None:
    stores.sessions.record(record("s1", "proc-a", frames=2))
    stores.sessions.record(record("s1", "proc-b", frames=50), closed=True)  # a clash of ids from another process
    got = stores.sessions.get_session("s1")
    assert got is not None and got.instance == "proc-a" and got.frames == 2 and got.live


def test_rows_past_the_lease_are_closed_until_touched(stores: Stores) -> None:
    stores.sessions.record(record("s1", "proc-a"))
    stores.sessions.record(record("s2", "proc-b"))
    old = time.time() - stores.sessions.lease_s - 5
    run_sql(stores, "UPDATE stream_sessions SET heartbeat_at = ?", old)
    listed = {s.id: s for s in stores.sessions.list_sessions()}
    assert not listed["s1"].live and not listed["s2"].live
    assert listed["s1"].closed_at is not None and abs(listed["s1"].closed_at - (old + stores.sessions.lease_s)) < 1e-3
    assert stores.sessions.beat("proc-a") == 1  # proc-a is alive: its session is live again
    listed = {s.id: s for s in stores.sessions.list_sessions()}
    assert listed["s1"].live and not listed["s2"].live
    assert [s.id for s in stores.sessions.list_sessions()][0] == "s1"  # live first


def test_close_instance_and_prune(stores: Stores) -> None:
    for i in range(3):
        stores.sessions.record(record(f"a{i}", "proc-a"))
    stores.sessions.record(record("b0", "proc-b"))
    assert stores.sessions.close_instance("proc-a") == 3
    assert stores.sessions.beat("proc-a") == 0  # closed rows are not touched again
    assert {s.id for s in stores.sessions.list_sessions() if s.live} == {"b0"}
    assert stores.sessions.prune(600.0) == 0  # closed just now: kept for the viewer
    run_sql(stores, "UPDATE stream_sessions SET closed_at = ? WHERE instance = 'proc-a'", time.time() - 700)
    assert stores.sessions.prune(600.0) == 3
    run_sql(stores, "UPDATE stream_sessions SET heartbeat_at = ?", time.time() - 700 - stores.sessions.lease_s)
    assert stores.sessions.prune(600.0) == 1  # an abandoned row goes too
    assert stores.sessions.list_sessions() == []


def test_listing_is_bounded(stores: Stores) -> None:
    for i in range(12):
        stores.sessions.record(record(f"s{i:02d}", "proc-a"))
    assert len(stores.sessions.list_sessions(limit=5)) == 5
    assert len(stores.sessions.list_sessions(limit=10**9)) == 12
