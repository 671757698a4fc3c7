"""MAVLink links (pymavlink, MAVLink 2): a reader thread per link that feeds the autopilot state, and
serialised writes that never raise (a silent or broken link must not stop the bridge).

Connection strings: `udpin:HOST:PORT`, `udpout:HOST:PORT`, `udp:HOST:PORT` (listen), `tcp:HOST:PORT`,
`tcpin:HOST:PORT`, or a serial device `/dev/ttyACM0,57600` (also written `serial:/dev/ttyACM0,57600`).
"""

from __future__ import annotations

import logging
import os
import re
import threading
import time
from collections.abc import Callable
from typing import Any

from app.bridge.clock import now_usec
from app.bridge.gps_input import GpsInput

log = logging.getLogger("vnps.bridge")

NETWORK = re.compile(r"^(udpin|udpout|udp|tcp|tcpin):[^:\s]+:\d{1,5}$")
SERIAL = re.compile(r"^(serial:)?(/dev/[\w./-]+|COM\d+)([,:]\d{3,7})?$")
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_CMD_SET_MESSAGE_INTERVAL = 511
STREAMS_US = {"ATTITUDE": 100_000, "GLOBAL_POSITION_INT": 200_000, "SYSTEM_TIME": 1_000_000,
              "GPS_RAW_INT": 200_000, "GPS2_RAW": 200_000, "DISTANCE_SENSOR": 100_000}
MESSAGE_IDS = {"ATTITUDE": 30, "GLOBAL_POSITION_INT": 33, "SYSTEM_TIME": 2, "GPS_RAW_INT": 24, "GPS2_RAW": 124,
               "DISTANCE_SENSOR": 132}
SEVERITY = {"critical": 2, "warning": 4, "notice": 5, "info": 6}

OnMessage = Callable[[str, dict[str, Any], int], None]


def _interval_request(target: tuple[int, int], message_id: int, interval_us: int) -> Callable[[Any], None]:
    def send(mav: Any) -> None:
        mav.command_long_send(target[0], target[1], MAV_CMD_SET_MESSAGE_INTERVAL, 0, message_id, interval_us,
                              0, 0, 0, 0, 0)

    return send


class LinkFailed(Exception):
    """A MAVLink link could not be opened (exit status 1)."""


def valid_connection(conn: str) -> bool:
    """Whether `conn` is one of the connection strings above (files and other pymavlink forms are refused)."""
    return bool(NETWORK.match(conn) or SERIAL.match(conn))


def _device(conn: str) -> tuple[str, int]:
    """pymavlink's device string and baud rate for a connection string."""
    match = SERIAL.match(conn)
    if match is None:
        return conn, 115200
    baud = int(match.group(3)[1:]) if match.group(3) else 115200
    return match.group(2), baud


class Link:
    """One MAVLink connection: `start(on_message)` reads it in a thread; the `send_*` methods write to it."""

    def __init__(self, conn: str, sysid: int, compid: int, name: str) -> None:
        self.conn_string, self.sysid, self.compid, self.name = conn, sysid, compid, name
        self.conn: Any = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.sent = 0
        self.write_errors = 0
        self.received = 0
        self._asked: set[tuple[int, int]] = set()  # autopilots whose message rates were requested

    def open(self) -> Link:
        os.environ.setdefault("MAVLINK20", "1")  # GPS_INPUT's yaw is a MAVLink 2 extension field
        from pymavlink import mavutil

        mavutil.set_dialect("ardupilotmega")
        device, baud = _device(self.conn_string)
        try:
            self.conn = mavutil.mavlink_connection(device, baud=baud, source_system=self.sysid,
                                                   source_component=self.compid, autoreconnect=True, retries=1)
        except Exception as exc:  # pymavlink raises OSError, serial.SerialException and more
            raise LinkFailed(f"cannot open the MAVLink {self.name} link {self.conn_string}: {exc}") from exc
        return self

    def start(self, on_message: OnMessage | None) -> None:
        """Read the link in a daemon thread, handing each message's (name, fields, arrival time) on."""
        self._thread = threading.Thread(target=self._read, args=(on_message,), daemon=True,
                                        name=f"mavlink-{self.name}")
        self._thread.start()

    def _read(self, on_message: OnMessage | None) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.5)
            except Exception as exc:  # an unplugged serial port, a closed socket: wait and go on
                log.warning("MAVLink %s link read failed (%s); retrying", self.name, exc)
                self._stop.wait(1.0)
                continue
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "BAD_DATA":
                continue
            self.received += 1
            fields = msg.to_dict()
            if kind == "HEARTBEAT":
                self._autopilot_seen(msg, fields)
            if on_message is not None:
                on_message(kind, fields, now_usec())

    def _autopilot_seen(self, msg: Any, fields: dict[str, Any]) -> None:
        if fields.get("autopilot") == MAV_AUTOPILOT_INVALID or fields.get("type") == MAV_TYPE_GCS:
            return
        target = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        if target in self._asked:
            return
        self._asked.add(target)
        for name, interval in STREAMS_US.items():
            self._write(_interval_request(target, MESSAGE_IDS[name], interval))
        log.info("autopilot %d/%d on the %s link: asked for telemetry rates", *target, self.name)

    def _write(self, send: Callable[[Any], None]) -> bool:
        with self._lock:
            try:
                send(self.conn.mav)
            except Exception as exc:  # a write must never stop the bridge
                self.write_errors += 1
                if self.write_errors in (1, 10, 100) or self.write_errors % 1000 == 0:
                    log.warning("MAVLink %s link write failed (%d so far): %s", self.name, self.write_errors, exc)
                return False
        self.sent += 1
        return True

    def send_gps_input(self, g: GpsInput) -> bool:
        """One GPS_INPUT message."""
        return self._write(lambda m: m.gps_input_send(*g.args()))

    def send_heartbeat(self) -> bool:
        """Our HEARTBEAT (an onboard controller, not an autopilot): also how a `udpin` peer learns our address."""
        return self._write(lambda m: m.heartbeat_send(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, 0))

    def send_statustext(self, severity: str, text: str) -> bool:
        """A STATUSTEXT (at most 50 characters) at `severity` (critical, warning, notice, info)."""
        body = text.encode("ascii", errors="replace")[:50]
        return self._write(lambda m: m.statustext_send(SEVERITY[severity], body))

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        if self.conn is not None:
            try:
                self.conn.close()
            except Exception:  # closing a broken port
                pass


def wait_closed(links: list[Link], timeout_s: float = 2.0) -> None:
    """Close every link (bounded in time)."""
    deadline = time.monotonic() + timeout_s
    for link in links:
        if time.monotonic() < deadline:
            link.close()
