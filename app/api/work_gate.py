"""The server's frame slots: at most `slots` frames (stream and one-shot) processed at once, and at most
`search_slots` of them frames of streams that are not tracking.

A tracked frame costs a few milliseconds; a stream that is initializing or lost searches the region, tens to
hundreds. With every slot taken by such searches, tracked frames would wait behind them; with one slot kept
from them (two slots or more), a tracked frame waits only for tracked frames and one-shots (and a young
track's occasional challenge, a search that counts as tracked).
"""

from __future__ import annotations

import asyncio
import contextlib
from collections import deque
from collections.abc import AsyncIterator


class WorkGate:
    """Admission of frames to `slots` slots, searches to `search_slots` of them; waiters are admitted in arrival
    order among those a free slot admits (a waiting search does not hold back a tracked frame behind it)."""

    def __init__(self, slots: int, search_slots: int | None = None) -> None:
        if slots < 1:
            raise ValueError("a work gate needs at least one slot")
        self.slots = slots
        self.search_slots = max(1, min(slots, search_slots if search_slots is not None else slots - 1))
        self._busy = 0
        self._searching = 0
        self._admitted = 0
        self._idle_since: float | None = None  # loop time when the last frame ended (None: none has yet)
        self._waiters: deque[tuple[asyncio.Future[None], bool]] = deque()

    @property
    def busy(self) -> int:
        """Frames being processed now."""
        return self._busy

    @property
    def admitted(self) -> int:
        """Frames admitted since the gate was made."""
        return self._admitted

    def idle_for(self) -> float:
        """Seconds since the last frame ended, 0 while one runs; infinite before the first."""
        if self._busy:
            return 0.0
        if self._idle_since is None:
            return float("inf")
        return asyncio.get_running_loop().time() - self._idle_since

    @property
    def searching(self) -> int:
        """Searches being processed now."""
        return self._searching

    @contextlib.asynccontextmanager
    async def admit(self, search: bool = False) -> AsyncIterator[None]:
        """Hold a slot for the block (a search slot when `search`), waiting for one."""
        entry: tuple[asyncio.Future[None], bool] = (asyncio.get_running_loop().create_future(), search)
        self._waiters.append(entry)
        self._admit_waiting()
        try:
            await entry[0]
        except BaseException:  # cancelled (or the loop torn down) while waiting: give back what was granted
            if entry in self._waiters:
                self._waiters.remove(entry)
            elif entry[0].done() and not entry[0].cancelled():
                self._release(search)  # admitted, then cancelled before it ran
            raise
        try:
            yield
        finally:
            self._release(search)

    def _admissible(self, search: bool) -> bool:
        return self._busy < self.slots and (not search or self._searching < self.search_slots)

    def _admit_waiting(self) -> None:
        for entry in list(self._waiters):
            future, search = entry
            if self._busy >= self.slots:
                return
            if future.done():  # cancelled while waiting
                self._waiters.remove(entry)
            elif self._admissible(search):
                self._waiters.remove(entry)
                self._busy += 1
                self._searching += search
                self._admitted += 1
                future.set_result(None)

    def _release(self, search: bool) -> None:
        self._busy -= 1
        self._searching -= search
        if not self._busy:
            self._idle_since = asyncio.get_running_loop().time()
        self._admit_waiting()
