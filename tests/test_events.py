"""The event bus: fan-out to subscribers, and sharing through a channel with other processes."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from typing import Any

from app.events import EventBus


class MemoryChannel:
    """Two buses' ends of one in-memory channel (what PostgreSQL's LISTEN/NOTIFY is between processes)."""

    def __init__(self) -> None:
        self.sent: list[dict[str, Any]] = []
        self.receive: Callable[[dict[str, Any]], None] | None = None

    def send(self, event: dict[str, Any]) -> None:
        self.sent.append(event)

    def listen(self, receive: Callable[[dict[str, Any]], None]) -> None:
        self.receive = receive


def test_a_shared_bus_sends_what_it_publishes_and_delivers_what_others_send() -> None:
    async def run() -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
        bus, channel = EventBus(), MemoryChannel()
        bus.share(channel, asyncio.get_running_loop())
        queue = bus.subscribe()
        bus.publish({"type": "session_open", "session_id": "here"})
        assert channel.receive is not None
        remote = threading.Thread(target=channel.receive, args=({"type": "fix", "session_id": "there"},))
        remote.start()  # the channel delivers from its own thread
        remote.join()
        got = [await asyncio.wait_for(queue.get(), 5) for _ in range(2)]
        return got, channel.sent

    got, sent = asyncio.run(run())
    assert got == [{"type": "session_open", "session_id": "here"}, {"type": "fix", "session_id": "there"}]
    assert sent == [{"type": "session_open", "session_id": "here"}]  # a received event is not sent on again


def test_a_slow_subscriber_drops_the_oldest_events() -> None:
    async def run() -> list[int]:
        bus = EventBus(queue_size=3)
        queue = bus.subscribe()
        for i in range(5):
            bus.publish({"i": i})
        return [queue.get_nowait()["i"] for _ in range(3)]

    assert asyncio.run(run()) == [2, 3, 4]
