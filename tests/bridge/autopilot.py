"""A stand-in autopilot for the bridge tests: a real pymavlink endpoint on loopback that sends HEARTBEAT,
SYSTEM_TIME, ATTITUDE, GLOBAL_POSITION_INT (and, when asked, GPS_RAW_INT) and records what it receives."""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("ardupilotmega")

Position = Callable[[float], tuple[float, float] | None]  # seconds since start -> (lat, lon), or None: no fix yet


@dataclass
class Received:
    """A message the autopilot got: its name, fields and arrival time (time.time())."""

    kind: str
    fields: dict[str, Any]
    at: float


@dataclass
class Autopilot:
    """Listens on `conn` (udpin:127.0.0.1:PORT) and, once the bridge has spoken, streams telemetry back at `rate_hz`.

    `yaw_deg`, `roll_deg`, `pitch_deg`, `relative_alt_m`: what ATTITUDE and GLOBAL_POSITION_INT say (roll right
    side down, pitch nose up positive); `gnss`: GPS_RAW_INT positions over
    time (None: no GPS_RAW_INT). `silence()` stops every message (the link goes quiet), `speak()` resumes.
    """

    conn: str
    yaw_deg: float = 0.0
    relative_alt_m: float = 100.0
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    gnss: Position | None = None
    gnss_h_acc_mm: int = 2000
    rate_hz: float = 20.0
    received: list[Received] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.link = mavutil.mavlink_connection(self.conn, source_system=1, source_component=1)
        self._stop = threading.Event()
        self._quiet = threading.Event()
        self._lock = threading.Lock()
        self.t0 = time.monotonic()
        self.boot_ms0 = 5_000  # booted a few seconds ago
        self.sent = 0
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._writer = threading.Thread(target=self._write, daemon=True)

    def __enter__(self) -> Autopilot:
        self._reader.start()
        self._writer.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._reader.join(5)
        self._writer.join(5)
        self.link.close()

    def silence(self) -> None:
        self._quiet.set()

    def speak(self) -> None:
        self._quiet.clear()

    def messages(self, kind: str) -> list[Received]:
        with self._lock:
            return [m for m in self.received if m.kind == kind]

    def _read(self) -> None:
        while not self._stop.is_set():
            msg = self.link.recv_match(blocking=True, timeout=0.2)
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            with self._lock:
                self.received.append(Received(msg.get_type(), msg.to_dict(), time.time()))

    def _write(self) -> None:
        last_second = -1
        while not self._stop.wait(1.0 / self.rate_hz):
            if self._quiet.is_set() or not self.messages("HEARTBEAT"):  # udpin: we answer once the bridge spoke
                continue
            elapsed = time.monotonic() - self.t0
            boot_ms = self.boot_ms0 + int(elapsed * 1000)
            mav = self.link.mav
            if int(elapsed) != last_second:
                last_second = int(elapsed)
                mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                   0, 0, 4)
                mav.system_time_send(time.time_ns() // 1000, boot_ms)
            yaw = math.radians((self.yaw_deg + 180.0) % 360.0 - 180.0)
            mav.attitude_send(boot_ms, math.radians(self.roll_deg), math.radians(self.pitch_deg), yaw, 0.0, 0.0, 0.0)
            mav.global_position_int_send(boot_ms, 470_000_000, -991_000_000, 900_000,
                                         int(self.relative_alt_m * 1000), 0, 0, 0, int(self.yaw_deg * 100) % 36000)
            where = self.gnss(elapsed) if self.gnss is not None else None
            if where is not None:
                lat, lon = where
                mav.gps_raw_int_send(time.time_ns() // 1000, 3, round(lat * 1e7), round(lon * 1e7), 900_000,
                                     120, 65535, 0, 65535, 12, 0, self.gnss_h_acc_mm, 0, 0, 0, 0)
            self.sent += 1
