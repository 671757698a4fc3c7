"""The service's side of a bridge test: every fix a server sends, read from its live feed (/v1/events)."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from typing import Any

import websockets


class FeedRecorder:
    """Collects the events of `ws_url/v1/events` in a thread until `stop()` (or the server goes away)."""

    def __init__(self, ws_url: str) -> None:
        self.url = f"{ws_url}/v1/events"
        self.events: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._hello = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)

    def __enter__(self) -> FeedRecorder:
        self._thread.start()
        assert self._hello.wait(10), "the feed did not say hello"
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(10)

    async def _run(self) -> None:
        async with websockets.connect(self.url) as ws:
            while not self._stop.is_set():
                try:
                    message = json.loads(await asyncio.wait_for(ws.recv(), 0.2))
                except TimeoutError:
                    continue
                except websockets.ConnectionClosed:
                    return
                if message.get("type") == "hello":
                    self._hello.set()
                with self._lock:
                    self.events.append(message)

    def fixes(self, session_id: str | None = None) -> list[dict[str, Any]]:
        """The fix events (of one session), in order."""
        with self._lock:
            return [e for e in self.events if e.get("type") == "fix"
                    and (session_id is None or e.get("session_id") == session_id)]

    def wait_fixes(self, count: int, timeout_s: float = 60.0) -> list[dict[str, Any]]:
        """Wait until `count` fixes have come (bounded in time)."""
        deadline = time.monotonic() + timeout_s
        while len(fixes := self.fixes()) < count:
            assert time.monotonic() < deadline, f"only {len(fixes)} of {count} fixes within {timeout_s} s"
            time.sleep(0.05)
        return fixes
