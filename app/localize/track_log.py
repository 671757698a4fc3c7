"""A session's track: its latest points in a compact ring of columns.

A point is what the track endpoints and exports read (time, position, state, confidence, the station's time,
the uncertainty and the altitude). Held as Python dicts, one point took about 650 bytes, so sixteen streams at
10 Hz grew the server by 60 MB in ten minutes and would have reached 200 MB at the default bound; as columns
it takes 57 bytes. Points read back as the dicts they were written as (None where a value was missing).
"""

from __future__ import annotations

import numbers
import threading
from collections.abc import Iterator

import numpy as np

Point = dict[str, float | str | None]
FLOAT_FIELDS = ("t", "lat", "lon", "confidence", "uncertainty_m", "altitude_msl_m")  # the columns, in `_point` order
NO_TIME = np.iinfo(np.int64).min  # `time_usec` missing


class TrackLog:
    """The latest `max_points` track points (older ones drop); appends and reads may come from different threads."""

    def __init__(self, max_points: int) -> None:
        self.max_points = max(1, int(max_points))
        self._floats = np.empty((0, len(FLOAT_FIELDS)), np.float64)
        self._times = np.empty(0, np.int64)
        self._states = np.empty(0, np.uint8)
        self._names: list[str] = []  # state codes -> names (a handful: the tracker's states)
        self._start = 0  # index of the oldest point once the ring is full
        self._size = 0
        self._lock = threading.Lock()

    def append(self, point: Point) -> None:
        """Add a point (the keys of FLOAT_FIELDS, `state` and `time_usec`)."""
        state = str(point.get("state"))
        time_usec = point.get("time_usec")
        with self._lock:
            if state not in self._names:
                self._names.append(state)
            if self._size == len(self._times) and self._size < self.max_points:
                self._grow(min(self.max_points, max(64, 2 * self._size)))
            at = (self._start + self._size) % len(self._times)
            self._floats[at] = [_float(point.get(k)) for k in FLOAT_FIELDS]
            self._times[at] = int(time_usec) if isinstance(time_usec, numbers.Real) else NO_TIME
            self._states[at] = self._names.index(state)
            if self._size < len(self._times):
                self._size += 1
            else:
                self._start = (self._start + 1) % len(self._times)  # full: the oldest point drops

    def _grow(self, capacity: int) -> None:
        order = (self._start + np.arange(self._size)) % max(1, len(self._times))
        floats = np.empty((capacity, len(FLOAT_FIELDS)), np.float64)
        times, states = np.empty(capacity, np.int64), np.empty(capacity, np.uint8)
        floats[: self._size], times[: self._size], states[: self._size] = \
            self._floats[order], self._times[order], self._states[order]
        self._floats, self._times, self._states, self._start = floats, times, states, 0

    def points(self) -> list[Point]:
        """Every held point, oldest first."""
        with self._lock:
            order = (self._start + np.arange(self._size)) % max(1, len(self._times))
            floats, times, states = self._floats[order], self._times[order], self._states[order]
            names = list(self._names)
        return [_point(f, int(t), names[int(s)]) for f, t, s in zip(floats.tolist(), times, states, strict=True)]

    def last(self) -> Point | None:
        """The newest point (None before the first)."""
        with self._lock:
            if self._size == 0:
                return None
            at = (self._start + self._size - 1) % len(self._times)
            return _point(self._floats[at].tolist(), int(self._times[at]), self._names[int(self._states[at])])

    def __len__(self) -> int:
        return self._size

    def __iter__(self) -> Iterator[Point]:
        return iter(self.points())

    def nbytes(self) -> int:
        """Bytes the columns take."""
        return int(self._floats.nbytes + self._times.nbytes + self._states.nbytes)


def _float(value: object) -> float:
    """A number (numpy scalars included) as a float; NaN (read back as None) for anything else."""
    return float(value) if isinstance(value, numbers.Real) and not isinstance(value, bool) else float("nan")


def _point(floats: list[float], time_usec: int, state: str) -> Point:
    t, lat, lon, confidence, uncertainty, altitude = (None if v != v else v for v in floats)  # NaN: missing
    return {"t": t, "lat": lat, "lon": lon, "state": state, "confidence": confidence,
            "time_usec": None if time_usec == NO_TIME else time_usec, "uncertainty_m": uncertainty,
            "altitude_msl_m": altitude}
