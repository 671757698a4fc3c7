"""Stopping a frame's work when its client has gone: the API sets an event, the engine checks it between steps."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar

_current: ContextVar[threading.Event | None] = ContextVar("vnps_cancel", default=None)


class Cancelled(Exception):
    """The work was stopped because nobody waits for its answer any more."""


@contextmanager
def cancellable(event: threading.Event | None) -> Iterator[None]:
    """Run the block so that `checkpoint()` raises Cancelled once `event` is set."""
    token = _current.set(event)
    try:
        yield
    finally:
        _current.reset(token)


def checkpoint() -> None:
    """Raise Cancelled when the current work has been cancelled (cheap; call between steps)."""
    event = _current.get()
    if event is not None and event.is_set():
        raise Cancelled("the client went away")
