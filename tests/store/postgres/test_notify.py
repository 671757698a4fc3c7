"""The event channel over PostgreSQL: what one process sends, the others receive, in order; never itself."""

from __future__ import annotations

import queue
import time
from typing import Any

from app.store.postgres.notify import MAX_PAYLOAD, PgEventChannel


def drain(inbox: queue.Queue[dict[str, Any]], count: int, timeout_s: float = 10.0) -> list[dict[str, Any]]:
    """Up to `count` events received within `timeout_s`."""
    got: list[dict[str, Any]] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < count and time.monotonic() < deadline:
        try:
            got.append(inbox.get(timeout=0.1))
        except queue.Empty:
            continue
    return got


def test_events_reach_the_other_processes_in_order_and_not_their_sender(pg_url: str) -> None:
    a, b, c = (PgEventChannel(pg_url) for _ in range(3))
    inboxes: dict[str, queue.Queue[dict[str, Any]]] = {name: queue.Queue() for name in "abc"}
    try:
        for name, channel in zip("abc", (a, b, c), strict=True):
            channel.listen(inboxes[name].put)
        time.sleep(1.0)  # the listeners are connected and LISTENing
        for seq in range(5):
            a.send({"type": "fix", "session_id": "s1", "seq": seq})
        b.send({"type": "session_closed", "session_id": "s2"})
        a.send({"type": "huge", "blob": "x" * MAX_PAYLOAD})  # over the NOTIFY limit: dropped, not fatal
        a.send({"type": "after"})
        got_b = drain(inboxes["b"], 6)
        got_c = drain(inboxes["c"], 7)
        got_a = drain(inboxes["a"], 2, timeout_s=2.0)
    finally:
        for channel in (a, b, c):
            channel.close()
    assert [e.get("seq") for e in got_b if e["type"] == "fix"] == [0, 1, 2, 3, 4]
    assert [e["type"] for e in got_b][-1] == "after" and all(e["type"] != "session_closed" for e in got_b)
    assert sorted(e["type"] for e in got_c) == ["after", "fix", "fix", "fix", "fix", "fix", "session_closed"]
    assert got_a == [{"type": "session_closed", "session_id": "s2"}]
    assert all(not t.is_alive() for ch in (a, b, c) for t in ch._threads)  # close stopped every thread
