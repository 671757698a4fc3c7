"""Open WebSockets by API key, so that revoking a key (here or with `vnps keys revoke` in another process)
closes its streams and feeds within `CHECK_S`."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Iterator
from contextlib import contextmanager

from fastapi import WebSocket
from fastapi.concurrency import run_in_threadpool

from app.services import Services
from app.store.models import ApiKey

log = logging.getLogger("vnps.api")

CHECK_S = 2.0
CLOSE_POLICY = 1008


class LiveSockets:
    """WebSockets open under each key."""

    def __init__(self) -> None:
        self._by_key: dict[str, set[WebSocket]] = {}

    @contextmanager
    def opened(self, key: ApiKey | None, ws: WebSocket) -> Iterator[None]:
        """Track `ws` under its key while the block runs (nothing is tracked with auth off)."""
        if key is None:
            yield
            return
        self._by_key.setdefault(key.id, set()).add(ws)
        try:
            yield
        finally:
            sockets = self._by_key.get(key.id, set())
            sockets.discard(ws)
            if not sockets:
                self._by_key.pop(key.id, None)

    def count(self) -> int:
        return sum(len(s) for s in self._by_key.values())

    async def close_revoked(self, services: Services) -> int:
        """Close every socket whose key has been revoked; returns how many."""
        if not self._by_key:
            return 0
        revoked = await run_in_threadpool(services.stores.keys.revoked, set(self._by_key))
        closed = 0
        for key_id in revoked:
            for ws in list(self._by_key.pop(key_id, set())):
                closed += 1
                with contextlib.suppress(Exception):  # the client may be gone already
                    await ws.send_json({"type": "error", "seq": None, "code": "unauthorized",
                                        "message": "the API key of this connection was revoked"})
                    await ws.close(CLOSE_POLICY, reason="API key revoked")
        if closed:
            log.info("closed %d socket(s) of revoked keys", closed)
        return closed

    async def watch(self, services: Services, every_s: float = CHECK_S) -> None:
        """Check for revoked keys every `every_s` seconds until cancelled."""
        while True:
            await asyncio.sleep(every_s)
            try:
                await self.close_revoked(services)
            except Exception:  # a database hiccup: try again next round
                log.exception("checking for revoked keys failed")
