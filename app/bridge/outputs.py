"""What the autopilot receives: a GPS_INPUT and NMEA sentences per answer, "no position" while there is none.

Rules that keep an old position from ever reaching the autopilot as a new one:
- a fix is sent as a fix only if its capture time is within `stale_timeout_s` of now and later than the
  last fix sent (answers that arrive late or out of order go out as "no position");
- nothing is ever re-sent: while no fresh fix has gone out for `stale_timeout_s` (the service is down,
  slow, or the track is lost) a "no position" message goes out once a second instead, stamped now.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

from app.bridge.gps_input import GpsInput, fix_is_valid, gps_input_of, no_fix
from app.bridge.mavlink import Link
from app.bridge.nmea import sentences
from app.bridge.nmea_out import NmeaOut

log = logging.getLogger("vnps.bridge")
KEEPALIVE_S = 1.0


@dataclass
class Counts:
    fixes: int = 0  # sent as 3-D fixes
    no_fix: int = 0  # sent as "no position" for an answer
    stale: int = 0  # answers too old (or out of order) to send as fixes
    keepalive: int = 0  # "no position" messages while nothing fresh went out


class Outputs:
    """GPS_INPUT on `link` and/or NMEA on `nmea`, with the stale-fix rules above."""

    def __init__(self, link: Link | None, nmea: NmeaOut | None, gps_id: int, max_uncertainty_m: float,
                 stale_timeout_s: float) -> None:
        self.link, self.nmea, self.gps_id = link, nmea, gps_id
        self.max_uncertainty_m = max_uncertainty_m
        self.stale_us = int(stale_timeout_s * 1e6)
        self.last_fix_usec = -1  # capture time of the last fix sent as a fix
        self.last_fresh_wall_usec: int | None = None  # when a fix or an answer last went out
        self.last_keepalive_usec = 0
        self.counts = Counts()

    def valid(self, answer: dict[str, Any]) -> bool:
        """Whether the answer is a fix GPS_INPUT would send as 3-D (state, gate, position)."""
        return fix_is_valid(answer, self.max_uncertainty_m)

    def send_answer(self, answer: dict[str, Any], send_yaw: bool, now_usec: int) -> bool:
        """Send one stream answer (a `fix` message with `time_usec`); True when it went out as a fix."""
        time_usec = int(answer["time_usec"])
        valid = self.valid(answer)
        if valid and (now_usec - time_usec > self.stale_us or time_usec <= self.last_fix_usec):
            self.counts.stale += 1
            log.info("fix of frame %s is %.2f s old or out of order: sent as no position", answer.get("seq"),
                     (now_usec - time_usec) / 1e6)
            valid = False
        shown = answer if valid else {"time_usec": time_usec}
        if self.link is not None:
            message: GpsInput = gps_input_of(answer, self.gps_id, self.max_uncertainty_m, send_yaw) if valid \
                else no_fix(time_usec, self.gps_id)
            self.link.send_gps_input(message)
        if self.nmea is not None:
            self.nmea.send(sentences(shown, self.max_uncertainty_m))
        self.last_fresh_wall_usec = now_usec
        if valid:
            self.last_fix_usec = time_usec
            self.counts.fixes += 1
        else:
            self.counts.no_fix += 1
        return valid

    def keepalive(self, now_usec: int) -> bool:
        """Once a second while nothing fresh went out for the stale timeout: "no position", stamped now."""
        quiet = self.last_fresh_wall_usec is None or now_usec - self.last_fresh_wall_usec > self.stale_us
        if not quiet or now_usec - self.last_keepalive_usec < KEEPALIVE_S * 1e6:
            return False
        self.last_keepalive_usec = now_usec
        if self.link is not None:
            self.link.send_gps_input(no_fix(now_usec, self.gps_id))
        if self.nmea is not None:
            self.nmea.send(sentences({"time_usec": now_usec}, self.max_uncertainty_m))
        self.counts.keepalive += 1
        return True
