"""A publish/subscribe feed of session and job events (for the viewer), in process and, over a shared
database, across processes."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from typing import Any, Protocol

Event = dict[str, Any]


class EventChannel(Protocol):
    """Carries events between the processes of one deployment; a process does not receive its own back."""

    def send(self, event: Event) -> None:
        """Pass an event to the other processes (without blocking)."""
        ...

    def listen(self, receive: Callable[[Event], None]) -> None:
        """Call `receive` (from any thread) with every event another process sends from now on."""
        ...


class EventBus:
    """Fan-out of JSON-ready events to any number of subscribers; slow ones drop old events."""

    def __init__(self, queue_size: int = 256) -> None:
        self.queue_size = queue_size
        self._subscribers: set[asyncio.Queue[Event]] = set()
        self._channel: EventChannel | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    def share(self, channel: EventChannel, loop: asyncio.AbstractEventLoop) -> None:
        """Also send what is published here through `channel`, and deliver (on `loop`) what other processes
        publish on it."""
        self._loop = loop
        self._channel = channel
        channel.listen(self._receive)

    def subscribe(self) -> asyncio.Queue[Event]:
        """A new queue that receives every event published from now on."""
        queue: asyncio.Queue[Event] = asyncio.Queue(self.queue_size)
        self._subscribers.add(queue)
        return queue

    def unsubscribe(self, queue: asyncio.Queue[Event]) -> None:
        self._subscribers.discard(queue)

    def publish(self, event: Event) -> None:
        """Deliver to every subscriber (call from the event loop), and to the other processes when shared."""
        self._deliver(event)
        if self._channel is not None:
            self._channel.send(event)

    def _deliver(self, event: Event) -> None:
        for queue in list(self._subscribers):
            if queue.full():
                queue.get_nowait()
            queue.put_nowait(event)

    def _receive(self, event: Event) -> None:
        """An event from another process (on the channel's thread): delivered on the loop, not sent on."""
        loop = self._loop
        if loop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop closed meanwhile: the process is stopping
                loop.call_soon_threadsafe(self._deliver, event)
