"""This computer's clock as the bridge stamps frames and messages with it."""

from __future__ import annotations

import time


def now_usec() -> int:
    """Microseconds since the Unix epoch (UTC)."""
    return time.time_ns() // 1000
