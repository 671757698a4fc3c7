"""A session's track log: the points read back as written, the oldest dropped at the bound, bytes bounded."""

from __future__ import annotations

import math
import threading

import numpy as np

from app.localize.track_log import TrackLog


def _point(i: int, state: str = "tracking") -> dict[str, float | str | None]:
    return {"t": i * 0.1, "lat": 47.0 + i * 1e-6, "lon": -99.0 - i * 1e-6, "state": state, "confidence": 0.9,
            "time_usec": 1_700_000_000_000_000 + i, "uncertainty_m": 5.5, "altitude_msl_m": 612.25}


def test_points_read_back_as_they_were_written_with_missing_values_as_none() -> None:
    log = TrackLog(10)
    assert len(log) == 0 and log.last() is None and list(log) == []
    log.append(_point(1))
    log.append({"t": 2.0, "lat": None, "lon": None, "state": "lost", "confidence": 0.0, "time_usec": None,
                "uncertainty_m": None, "altitude_msl_m": None})
    first, second = log.points()
    assert first == _point(1)
    assert second == {"t": 2.0, "lat": None, "lon": None, "state": "lost", "confidence": 0.0, "time_usec": None,
                      "uncertainty_m": None, "altitude_msl_m": None}
    assert log.last() == second
    assert list(first) == ["t", "lat", "lon", "state", "confidence", "time_usec", "uncertainty_m", "altitude_msl_m"]


def test_the_oldest_points_drop_at_the_bound_in_order() -> None:
    log = TrackLog(100)
    states = ("initializing", "tracking", "lost")
    for i in range(1000):
        log.append(_point(i, states[i % 3]))
    points = log.points()
    assert len(log) == len(points) == 100
    assert [p["t"] for p in points] == [i * 0.1 for i in range(900, 1000)]
    assert [p["state"] for p in points] == [states[i % 3] for i in range(900, 1000)]
    assert log.last() == _point(999, states[999 % 3])


def test_twenty_thousand_points_take_about_a_megabyte() -> None:
    log = TrackLog(20_000)
    for i in range(25_000):
        log.append(_point(i))
    assert len(log) == 20_000
    assert log.nbytes() <= 20_000 * 60  # the same points as dicts took about 650 bytes each
    assert math.isclose(float(log.points()[0]["t"] or 0.0), 5000 * 0.1)


def test_reads_while_another_thread_appends_see_whole_points() -> None:
    log = TrackLog(500)
    stop = threading.Event()

    def write() -> None:
        i = 0
        while not stop.is_set() and i < 200_000:
            log.append(_point(i))
            i += 1

    writer = threading.Thread(target=write)
    writer.start()
    try:
        for _ in range(200):
            points = log.points()
            ts = [p["t"] for p in points]
            assert ts == sorted(ts)  # oldest first, no torn ring
            assert all(p["state"] == "tracking" and p["confidence"] == 0.9 for p in points)
    finally:
        stop.set()
        writer.join(10)


def test_numpy_numbers_are_kept_as_numbers() -> None:
    log = TrackLog(4)
    log.append({"t": np.float32(1.5), "lat": np.float64(47.25), "lon": -99.5, "state": "tracking",
                "confidence": np.float32(0.5), "time_usec": np.int64(42), "uncertainty_m": np.int32(3),
                "altitude_msl_m": None})
    point = log.points()[0]
    assert (point["t"], point["lat"], point["confidence"], point["time_usec"], point["uncertainty_m"]) == \
        (1.5, 47.25, 0.5, 42, 3.0)
    assert point["altitude_msl_m"] is None
