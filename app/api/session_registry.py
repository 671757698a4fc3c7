"""This process's side of the shared session registry (`app.store.sql_sessions`): it records the streams this
process holds, so that `GET /v1/sessions` on any process of the database lists them too.

Writes are bounded: one when a session opens, at most one a second while its fixes change it, one when it
closes, and one statement every `lease / 3` seconds touching all of this process's open sessions. A failed
write is logged and never harms the stream."""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import uuid
from dataclasses import dataclass
from typing import Any

from app.localize.roaming import LiveSession
from app.store.interfaces import SessionRegistry
from app.store.models import SessionRecord

log = logging.getLogger("vnps.sessions")

MIN_WRITE_INTERVAL_S = 1.0  # at most one summary write per session per this
KEEP_CLOSED_S = 600.0  # closed rows older than this are pruned
LAST_FIX_FIELDS = ("t", "lat", "lon", "state", "confidence")


def new_instance_id() -> str:
    """An id for this API process: host, pid and a random part (a restarted pid is another instance)."""
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:6]}"


def uncertainty_of(session: LiveSession) -> float | None:
    """The session's 95 % radius in metres while it tracks, else None."""
    if session.reported_state != "tracking" or not session.filter.initialised:
        return None
    return round(float(session.filter.position_sigma) * 2.0, 2)


def last_fix_of(session: LiveSession) -> dict[str, Any] | None:
    """The latest point of the session's track (t, lat, lon, state, confidence), or None."""
    last = session.track.last()
    return {k: last[k] for k in LAST_FIX_FIELDS} if last else None


@dataclass
class _Mirrored:
    session: LiveSession
    opened_at: float  # seconds since the epoch
    written: float  # time.monotonic() of the last write


class SessionMirror:
    """Keeps this process's sessions in the shared registry."""

    def __init__(self, registry: SessionRegistry, instance: str, min_interval_s: float = MIN_WRITE_INTERVAL_S) -> None:
        self.registry = registry
        self.instance = instance
        self.min_interval_s = min_interval_s
        self._open: dict[str, _Mirrored] = {}
        self._lock = threading.Lock()

    def _write(self, session_id: str, session: LiveSession, closed: bool = False) -> None:
        with self._lock:
            entry = self._open.get(session_id)
            opened_at = entry.opened_at if entry is not None else time.time()
            if closed:
                self._open.pop(session_id, None)
            else:
                self._open[session_id] = _Mirrored(session, opened_at, time.monotonic())
        record = SessionRecord(
            id=session_id, region_id=session.region_id, instance=self.instance, state=session.reported_state,
            frames=session.frames, heading_deg=session.heading_deg, uncertainty_m=uncertainty_of(session),
            last_fix=last_fix_of(session), opened_at=opened_at,
        )
        try:
            self.registry.record(record, closed=closed)
        except Exception:  # the database is down or busy: the stream goes on, the next write catches up
            log.warning("recording session %s in the shared registry failed", session_id, exc_info=True)

    def opened(self, session_id: str, session: LiveSession) -> None:
        """Record a session this process just opened."""
        self._write(session_id, session)

    def due(self, session_id: str) -> bool:
        """Whether a summary write of this open session is allowed now (one a second at most)."""
        with self._lock:
            entry = self._open.get(session_id)
        return entry is not None and time.monotonic() - entry.written >= self.min_interval_s

    def updated(self, session_id: str, session: LiveSession) -> bool:
        """Write the session's summary if one is due; returns whether it wrote."""
        if not self.due(session_id):
            return False
        self._write(session_id, session)
        return True

    def closed(self, session_id: str, session: LiveSession) -> None:
        """Record the final summary of a session this process closed."""
        self._write(session_id, session, closed=True)

    def open_ids(self) -> set[str]:
        """The sessions this process has recorded as open."""
        with self._lock:
            return set(self._open)

    def beat(self, live: dict[str, LiveSession]) -> None:
        """Close recorded sessions that are no longer `live` here, touch the others, prune old rows."""
        try:
            with self._lock:
                gone = [(sid, entry.session) for sid, entry in self._open.items() if sid not in live]
            for session_id, session in gone:  # closed without its stream telling (idle expiry)
                self._write(session_id, session, closed=True)
            self.registry.beat(self.instance)
            self.registry.prune(KEEP_CLOSED_S)
        except Exception:
            log.warning("touching this process's sessions in the shared registry failed", exc_info=True)

    def stop(self) -> None:
        """Close every session of this process in the registry (it is shutting down)."""
        try:
            self.registry.close_instance(self.instance)
        except Exception:
            log.warning("closing this process's sessions in the shared registry failed", exc_info=True)
