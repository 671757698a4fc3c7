"""Events shared by every process on one PostgreSQL database (LISTEN/NOTIFY): the live feed's session events.

Sending never blocks the caller (the event loop): events wait in a bounded outbox that one thread sends on its
own connection; another thread listens on a second connection and hands each event sent by another process to
the receiver. A process does not receive its own events back (each carries its sender's id).
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import uuid
from collections.abc import Callable
from typing import Any

import psycopg

from app.store.postgres.database import Conn, connect

log = logging.getLogger("vnps.store")

CHANNEL = "vnps_events"
MAX_PAYLOAD = 7900  # NOTIFY payloads stop at 8000 bytes
OUTBOX = 1024  # events waiting to be sent; the oldest goes when it is full
WAIT_S = 0.5  # how long a thread waits before it looks at the stop flag again
RETRY_S = (0.5, 1.0, 2.0, 5.0)  # back-off between reconnections

Receiver = Callable[[dict[str, Any]], None]


class PgEventChannel:
    """One process's end of the `vnps_events` channel."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.origin = uuid.uuid4().hex
        self._outbox: queue.Queue[str] = queue.Queue(OUTBOX)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()

    def send(self, event: dict[str, Any]) -> None:
        """Queue an event for the other processes (dropped when larger than a NOTIFY payload)."""
        payload = json.dumps({"origin": self.origin, "event": event}, separators=(",", ":"))
        if len(payload.encode()) > MAX_PAYLOAD:
            log.warning("event %s of %d bytes is too large to share between processes", event.get("type"), len(payload))
            return
        self._start("vnps-events-send", self._send_loop)
        while True:
            try:
                self._outbox.put_nowait(payload)
                return
            except queue.Full:
                try:
                    self._outbox.get_nowait()  # a slow database drops old events, as a slow viewer does
                except queue.Empty:
                    pass

    def listen(self, receive: Receiver) -> None:
        """Hand `receive` (from a background thread) every event another process sends from now on."""
        self._start("vnps-events-listen", lambda: self._listen_loop(receive))

    def close(self) -> None:
        """Stop both threads (each within about WAIT_S)."""
        self._stop.set()
        for thread in self._threads:
            thread.join(WAIT_S * 4)

    def _start(self, name: str, target: Callable[[], None]) -> None:
        with self._lock:
            if self._stop.is_set() or any(t.name == name for t in self._threads):
                return
            thread = threading.Thread(target=target, name=name, daemon=True)
            self._threads.append(thread)
            thread.start()

    def _connected(self, work: Callable[[Conn], None]) -> None:
        """Run `work` on a fresh connection until stopped, reconnecting with a back-off when it drops."""
        failures = 0
        while not self._stop.is_set():
            try:
                with connect(self.url) as conn:
                    failures = 0
                    work(conn)
            except psycopg.Error as exc:
                delay = RETRY_S[min(failures, len(RETRY_S) - 1)]
                failures += 1
                log.warning("event channel connection lost (%s); retrying in %.1f s", type(exc).__name__, delay)
                self._stop.wait(delay)

    def _send_loop(self) -> None:
        def work(conn: Conn) -> None:
            while not self._stop.is_set():
                try:
                    payload = self._outbox.get(timeout=WAIT_S)
                except queue.Empty:
                    continue
                conn.execute("SELECT pg_notify(%s, %s)", (CHANNEL, payload))

        self._connected(work)

    def _listen_loop(self, receive: Receiver) -> None:
        def work(conn: Conn) -> None:
            conn.execute(f"LISTEN {CHANNEL}")
            while not self._stop.is_set():
                for note in conn.notifies(timeout=WAIT_S):
                    message = json.loads(note.payload)
                    if message.get("origin") == self.origin:
                        continue
                    try:
                        receive(message["event"])
                    except Exception:  # a receiver's failure must not stop the feed
                        log.exception("delivering a shared event failed")

        self._connected(work)
