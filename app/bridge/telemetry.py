"""What the autopilot says, kept by time and matched to frames: heading, roll and pitch, height above
ground, its GNSS.

Every message field is checked before use (finite, in range, the documented "unknown" values refused).
Times: the autopilot stamps ATTITUDE, GLOBAL_POSITION_INT and DISTANCE_SENSOR with its boot clock
(`time_boot_ms`); SYSTEM_TIME maps that clock to Unix time (`time_unix_usec - time_boot_ms`). Frames are
stamped with this computer's clock, so the SYSTEM_TIME mapping is used while it agrees with the arrival
times of the messages to within `CLOCK_TOLERANCE_US`; otherwise (no SYSTEM_TIME, an autopilot without a
UTC time, or clocks apart) the least-delayed arrival time of recent messages maps the boot clock.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

from app.bridge.gnss import GnssSample
from app.geo.attitude import angles_of, camera_rotation

SIGMA_95 = 2.4477
CLOCK_TOLERANCE_US = 2_000_000
MIN_UNIX_USEC = 1_420_070_400_000_000  # 2015-01-01: an earlier "Unix time" is an unset clock
EPOCH_USEC_THRESHOLD = 1_000_000_000_000_000  # GPS_RAW_INT.time_usec above this is Unix time, below it boot time
DOWNWARD = 25  # MAV_SENSOR_ROTATION_PITCH_270: a rangefinder looking down
HISTORY = 256


@dataclass(frozen=True)
class FrameTelemetry:
    """What the autopilot said at a frame's capture time (None: nothing recent enough)."""

    heading_deg: float | None  # vehicle yaw, clockwise from true north
    altitude_m: float | None  # height above ground: the rangefinder, else GLOBAL_POSITION_INT.relative_alt
    roll_deg: float | None = None  # vehicle roll, right side down positive (ATTITUDE.roll)
    pitch_deg: float | None = None  # vehicle pitch, nose up positive (ATTITUDE.pitch)


def _num(m: dict[str, Any], key: str) -> float | None:
    """A message field as a finite number (None when missing, not a number, NaN or infinite)."""
    v = m.get(key)
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) else None


def _angle_between(a: float, b: float, w: float) -> float:
    """Heading a + w * (b - a) the short way round, degrees in [0, 360)."""
    return (a + w * ((b - a + 180.0) % 360.0 - 180.0)) % 360.0


def _signed(angle_deg: float) -> float:
    """An angle in [-180, 180)."""
    return (angle_deg + 180.0) % 360.0 - 180.0


def camera_attitude(roll_deg: float, pitch_deg: float, yaw_offset_deg: float) -> tuple[float, float, float]:
    """The attitude of a camera fixed to the airframe looking down, its image top `yaw_offset_deg` clockwise
    from the nose, on a vehicle with this roll and pitch (MAVLink's: right side down, nose up positive).

    Returns (heading_offset_deg, pitch_deg, roll_deg) in the conventions of `app.geo.attitude`, from the
    camera's rotation (the vehicle's, then the mount's turn about the vertical): the camera's heading is the
    vehicle's yaw plus `heading_offset_deg`, which is the yaw offset itself when level, or with no offset, and
    otherwise differs from it by a second-order amount. With no offset the camera's roll and pitch are the
    vehicle's; at 90 degrees (image top to the right wing) the camera's pitch is minus the vehicle's roll and
    its roll the vehicle's pitch."""
    mount = camera_rotation(0.0).T @ camera_rotation(yaw_offset_deg)  # camera -> a nose-aligned camera
    heading, pitch, roll = angles_of(camera_rotation(0.0, pitch_deg, roll_deg) @ mount)
    return _signed(heading), pitch, roll


class AutopilotState:
    """Thread-safe store of recent autopilot messages; `handle` from the link's reader, the lookups from the loop."""

    def __init__(self, max_age_s: float = 1.0) -> None:
        self.max_age_us = int(max_age_s * 1e6)
        self._lock = threading.Lock()
        self._yaw: deque[tuple[int, float]] = deque(maxlen=HISTORY)  # (boot ms, degrees)
        self._roll: deque[tuple[int, float]] = deque(maxlen=HISTORY)  # (boot ms, degrees in [0, 360))
        self._pitch: deque[tuple[int, float]] = deque(maxlen=HISTORY)  # (boot ms, degrees in [0, 360))
        self._rel_alt: deque[tuple[int, float]] = deque(maxlen=HISTORY)  # (boot ms, m)
        self._range: deque[tuple[int, float]] = deque(maxlen=HISTORY)  # (boot ms, m)
        self._gnss: dict[str, deque[GnssSample]] = {}
        self._system_offset: int | None = None  # Unix us - boot us, from SYSTEM_TIME
        self._arrival: deque[int] = deque(maxlen=64)  # arrival Unix us - boot us of recent messages
        self._last_boot_ms = -1
        self.last_heard_usec: int | None = None  # arrival time of the last valid message
        self.rejected = 0  # messages or fields refused as invalid
        self.clock_note: str | None = None

    # --- input -------------------------------------------------------------------------------------

    def handle(self, kind: str, m: dict[str, Any], received_usec: int) -> None:
        """Take one message (`kind` = its MAVLink name, `m` its fields) that arrived at `received_usec`."""
        with self._lock:
            handler = getattr(self, f"_on_{kind.lower()}", None)
            if handler is None:
                return
            if handler(m, received_usec) is False:
                self.rejected += 1
            else:
                self.last_heard_usec = received_usec

    def _boot(self, m: dict[str, Any], received_usec: int) -> int | None:
        value = _num(m, "time_boot_ms")
        if value is None or not 0 <= value < 2**32:
            return None
        boot_ms = int(value)
        if boot_ms + 5_000 < self._last_boot_ms:  # the autopilot rebooted: its old times mean nothing now
            self._reset_clock()
        self._last_boot_ms = max(self._last_boot_ms, boot_ms)
        self._arrival.append(received_usec - boot_ms * 1000)
        return boot_ms

    def _reset_clock(self) -> None:
        self._yaw.clear()
        self._roll.clear()
        self._pitch.clear()
        self._rel_alt.clear()
        self._range.clear()
        self._arrival.clear()
        self._system_offset = None
        self._last_boot_ms = -1

    def _on_system_time(self, m: dict[str, Any], received_usec: int) -> bool:
        unix, boot_ms = _num(m, "time_unix_usec"), self._boot(m, received_usec)
        if boot_ms is None or unix is None or unix < MIN_UNIX_USEC:
            return False
        self._system_offset = int(m["time_unix_usec"]) - boot_ms * 1000  # exact: the float may round
        return True

    def _on_attitude(self, m: dict[str, Any], received_usec: int) -> bool:
        boot_ms, yaw = self._boot(m, received_usec), _num(m, "yaw")
        if boot_ms is None or yaw is None or abs(yaw) > 4 * math.pi:
            return False
        self._yaw.append((boot_ms, math.degrees(yaw) % 360.0))
        roll, pitch = _num(m, "roll"), _num(m, "pitch")
        if roll is not None and pitch is not None and abs(roll) <= math.pi and abs(pitch) <= math.pi / 2:
            self._roll.append((boot_ms, math.degrees(roll) % 360.0))  # kept as headings: interpolated across +-180
            self._pitch.append((boot_ms, math.degrees(pitch) % 360.0))
        elif "roll" in m or "pitch" in m:
            self.rejected += 1  # the yaw is used, the tilt is not
        return True

    def _on_distance_sensor(self, m: dict[str, Any], received_usec: int) -> bool:
        boot_ms = self._boot(m, received_usec)
        d, lo, hi = _num(m, "current_distance"), _num(m, "min_distance"), _num(m, "max_distance")
        if boot_ms is None or m.get("orientation") != DOWNWARD or d is None or lo is None or hi is None:
            return False
        if not lo <= d <= hi or d <= 0:
            return False
        self._range.append((boot_ms, d / 100.0))  # cm
        return True

    def _on_global_position_int(self, m: dict[str, Any], received_usec: int) -> bool:
        boot_ms, rel = self._boot(m, received_usec), _num(m, "relative_alt")
        if boot_ms is None or rel is None or not -1e6 <= rel <= 2e7:  # mm
            return False
        self._rel_alt.append((boot_ms, rel / 1000.0))
        self._gnss_sample("GLOBAL_POSITION_INT", m, self.boot_to_unix(boot_ms * 1000, received_usec), None)
        return True

    def _on_gps_raw_int(self, m: dict[str, Any], received_usec: int) -> bool:
        return self._raw("GPS_RAW_INT", m, received_usec)

    def _on_gps2_raw(self, m: dict[str, Any], received_usec: int) -> bool:
        return self._raw("GPS2_RAW", m, received_usec)

    def _raw(self, source: str, m: dict[str, Any], received_usec: int) -> bool:
        stamp, fix_type, h_acc = _num(m, "time_usec"), _num(m, "fix_type"), _num(m, "h_acc")
        if stamp is None or fix_type is None or stamp < 0 or fix_type < 3:
            return False
        exact = int(m["time_usec"])
        when = exact if stamp >= EPOCH_USEC_THRESHOLD else self.boot_to_unix(exact, received_usec)
        radius = h_acc / 1000.0 * SIGMA_95 if h_acc is not None and 0 < h_acc < 2**32 - 1 else None  # mm, 1-sigma
        return self._gnss_sample(source, m, when, radius)

    def _gnss_sample(self, source: str, m: dict[str, Any], when: int | None, radius: float | None) -> bool:
        lat_e7, lon_e7 = _num(m, "lat"), _num(m, "lon")
        if when is None or lat_e7 is None or lon_e7 is None or (lat_e7 == 0 and lon_e7 == 0):
            return False
        lat, lon = lat_e7 / 1e7, lon_e7 / 1e7
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return False
        self._gnss.setdefault(source, deque(maxlen=HISTORY)).append(GnssSample(when, lat, lon, radius, source))
        return True

    # --- clocks ------------------------------------------------------------------------------------

    def _arrival_offset(self) -> int | None:
        return min(self._arrival) if self._arrival else None  # the least-delayed recent message

    def boot_to_unix(self, boot_us: int, received_usec: int | None = None) -> int | None:
        """Unix microseconds of an autopilot boot-clock time (see the module docstring)."""
        arrival = self._arrival_offset()
        system = self._system_offset
        if system is not None and (arrival is None or abs(system - arrival) <= CLOCK_TOLERANCE_US):
            self.clock_note = None
            return boot_us + system
        if system is not None and arrival is not None:
            self.clock_note = f"the autopilot's UTC clock is {(system - arrival) / 1e6:+.1f} s from ours"
        if arrival is not None:
            return boot_us + arrival
        return received_usec

    # --- lookups -----------------------------------------------------------------------------------

    def _value_at(self, samples: deque[tuple[int, float]], time_usec: int, angle: bool) -> float | None:
        if not samples:
            return None
        pts = [(self.boot_to_unix(ms * 1000), v) for ms, v in samples]
        stamped = [(t, v) for t, v in pts if t is not None]
        before = [(t, v) for t, v in stamped if t <= time_usec]
        after = [(t, v) for t, v in stamped if t > time_usec]
        if before and after:
            (t0, v0), (t1, v1) = before[-1], after[0]
            if t1 - t0 <= 2 * self.max_age_us:
                w = (time_usec - t0) / (t1 - t0)
                return _angle_between(v0, v1, w) if angle else v0 + w * (v1 - v0)
        near = min(stamped, key=lambda tv: abs(tv[0] - time_usec), default=None)
        if near is None or abs(near[0] - time_usec) > self.max_age_us:
            return None
        return near[1]

    def at(self, time_usec: int) -> FrameTelemetry:
        """Heading, roll, pitch and height above ground at a frame's capture time (None where nothing is recent
        enough)."""
        with self._lock:
            heading = self._value_at(self._yaw, time_usec, angle=True)
            roll = self._value_at(self._roll, time_usec, angle=True)
            pitch = self._value_at(self._pitch, time_usec, angle=True)
            altitude = self._value_at(self._range, time_usec, angle=False)
            if altitude is None:
                altitude = self._value_at(self._rel_alt, time_usec, angle=False)
        if altitude is not None and not 0.5 <= altitude <= 20000:  # on the ground, or nonsense: say nothing
            altitude = None
        if roll is None or pitch is None:
            return FrameTelemetry(heading, altitude)
        return FrameTelemetry(heading, altitude, _signed(roll), _signed(pitch))

    def gnss_at(self, time_usec: int, sources: tuple[str, ...]) -> GnssSample | None:
        """The sample nearest `time_usec` from the first of `sources` that has one within max age."""
        with self._lock:
            for source in sources:
                samples = self._gnss.get(source)
                if not samples:
                    continue
                best = min(samples, key=lambda s: abs(s.time_usec - time_usec))
                if abs(best.time_usec - time_usec) <= self.max_age_us:
                    return best
        return None
