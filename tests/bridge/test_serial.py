"""MAVLink over a serial port: `vnps bridge --mavlink /dev/pts/N,57600` against a pseudo-terminal whose other
end plays the autopilot (telemetry in, GPS_INPUT out, one port opened once)."""

from __future__ import annotations

import math
import os
import select
import threading
import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from support import ServerThread

from app.sim.recording import Flight

from .conftest import sessions_in, url
from .feed import FeedRecorder
from .recorded import HEADING_DEG, bridge

TOLD_M = 415.0  # the autopilot's height (the flight file says 430 m: this one must win)


class SerialAutopilot:
    """The master end of a pty: writes HEARTBEAT, SYSTEM_TIME, ATTITUDE, GLOBAL_POSITION_INT at 20 Hz and parses
    what comes back."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        self.device = os.ttyname(self.slave)
        self.out = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.received: list[Any] = []
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._read, daemon=True),
                         threading.Thread(target=self._write, daemon=True)]

    def __enter__(self) -> SerialAutopilot:
        for t in self._threads:
            t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(5)
        os.close(self.master)
        os.close(self.slave)

    def _read(self) -> None:
        while not self._stop.is_set():
            if select.select([self.master], [], [], 0.2)[0]:
                try:
                    data = os.read(self.master, 4096)
                except OSError:
                    return
                self.received += [m for m in (self.parser.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]

    def _write(self) -> None:
        t0 = time.monotonic()
        count = 0
        while not self._stop.wait(0.05):
            boot_ms = 1000 + int((time.monotonic() - t0) * 1000)
            msgs = [self.out.attitude_encode(boot_ms, 0, 0, math.radians(HEADING_DEG - 360), 0, 0, 0),
                    self.out.global_position_int_encode(boot_ms, 470_000_000, -991_000_000, 900_000,
                                                        int(TOLD_M * 1000), 0, 0, 0, 0)]
            if count % 20 == 0:
                msgs += [self.out.heartbeat_encode(2, 3, 0, 0, 4), self.out.system_time_encode(time.time_ns() // 1000,
                                                                                             boot_ms)]
            count += 1
            os.write(self.master, b"".join(m.pack(self.out) for m in msgs))


def test_mavlink_over_a_serial_port(server: ServerThread, naip_region: Any, told_flight: Flight) -> None:
    with FeedRecorder(server.ws_url) as feed, SerialAutopilot() as autopilot:
        run = bridge("--server", url(server), "--region", naip_region[1].id, "--source", str(told_flight.root),
                     "--mavlink", f"{autopilot.device},57600", "--rate", "10")
        time.sleep(0.3)
        (session_id,) = sessions_in(run.stderr)
        fixes = [f for f in feed.fixes() if f["session_id"] == session_id]
    assert run.returncode == 0, run.stderr
    gps = [m for m in autopilot.received if m.get_type() == "GPS_INPUT"]
    by_time = {m.time_usec: m for m in gps}
    valid = [f for f in fixes if f["status"] == "tracking" and f["match"] != "ambiguous"
             and f["uncertainty_m"] <= 50.0]  # the bridge's --max-uncertainty-m default: beyond it, fix_type 0
    assert len(valid) >= 10
    for f in valid:  # the serial link carried the telemetry in and each fix out
        assert f["altitude_m"] == TOLD_M
        m = by_time[f["time_usec"]]
        assert m.fix_type == 3 and abs(m.lat - f["lat"] * 1e7) <= 0.5 and abs(m.lon - f["lon"] * 1e7) <= 0.5
    assert any(m.get_type() == "HEARTBEAT" for m in autopilot.received)
