"""Handing a long-running server's freed C heap back to the system.

glibc's malloc keeps what a thread frees in that thread's arena for reuse: after a frame, its pyramids,
descriptor arrays and decoded images stay resident for the next one (about 35 MB per frame thread after a
whole-region search). `malloc_trim` returns the free pages of every arena. The server calls it when it falls
idle (`VNPS_HEAP_TRIM_S`): under load the next frames would take the pages again at once, a page fault each.
Without glibc (musl, macOS) there is nothing to call and `trim` does nothing; on jemalloc (`allocator`) its
own background thread returns freed pages, and the server does not trim.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
from collections.abc import Callable

from app.runtime import allocator


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    """glibc's `malloc_trim`, or None where the C library has none (the process's own symbols first: a slim
    image may have no `ldconfig` for `find_library`)."""
    for name in (None, ctypes.util.find_library("c")):
        try:
            function = ctypes.CDLL(name).malloc_trim
        except (OSError, AttributeError, TypeError):
            continue
        function.argtypes = [ctypes.c_size_t]
        function.restype = ctypes.c_int
        return function
    return None


def trimmable() -> bool:
    """Whether this process's freed C heap is glibc's to hand back (on jemalloc its own background thread
    returns freed pages, and glibc's `malloc_trim` would only walk glibc's unused arenas)."""
    return _malloc_trim() is not None and allocator.running() == "glibc"


def trim() -> bool:
    """Return the free pages of every malloc arena to the system; True when some memory was released."""
    function = _malloc_trim()
    return bool(function(0)) if function is not None else False
