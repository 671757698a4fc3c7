"""A closed circuit: the benchmark's streams fly it round and round without a jump."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from app.eval.streamload import failures_logged, station_starts
from app.sim.route import CircuitSpec, make_circuit


def test_a_circuit_closes_on_itself_at_constant_speed_and_turn_rate() -> None:
    spec = CircuitSpec((1000.0, 2000.0), length_m=900.0, speed_mps=30.0, fps=10.0, altitude_m=(380.0, 480.0),
                       phase_rad=1.0)
    poses = make_circuit(spec)
    assert len(poses) == 300  # 900 m at 3 m a frame
    lap = [*poses, poses[0]]  # the first pose follows the last
    steps = [math.hypot(b.x - a.x, b.y - a.y) for a, b in zip(lap, lap[1:], strict=False)]
    assert min(steps) == pytest.approx(3.0, rel=1e-3) and max(steps) == pytest.approx(3.0, rel=1e-3)
    turns = [(b.heading_deg - a.heading_deg) % 360.0 for a, b in zip(lap, lap[1:], strict=False)]
    assert turns == pytest.approx([1.2] * 300)  # 360 degrees a lap, clockwise
    for a, b in zip(lap, lap[1:], strict=False):  # the heading is the direction of travel
        travel = math.degrees(math.atan2(b.x - a.x, b.y - a.y)) % 360.0
        assert abs((travel - a.heading_deg - 0.6 + 180.0) % 360.0 - 180.0) < 1e-6
    assert all(math.hypot(p.x - 1000.0, p.y - 2000.0) == pytest.approx(900.0 / (2 * math.pi)) for p in poses)
    altitudes = [p.altitude_m for p in poses]
    assert 380.0 <= min(altitudes) < 381.0 and 479.0 < max(altitudes) <= 480.0
    assert abs(altitudes[-1] - altitudes[0]) < 1.0  # continuous across the lap
    assert [p.t for p in poses[:3]] == pytest.approx([0.0, 0.1, 0.2])


def test_stations_sharing_a_route_start_spread_around_its_lap() -> None:
    routes = [[({"r": float(r)}, bytes([i % 256])) for i in range(100)] for r in range(4)]
    starts = station_starts(routes, 16)
    assert [frames[0][0]["r"] for frames, _ in starts] == [float(i % 4) for i in range(16)]
    assert [start for _, start in starts] == [0] * 4 + [25] * 4 + [50] * 4 + [75] * 4
    assert [start for _, start in station_starts(routes, 6)] == [0, 0, 0, 0, 50, 50]


def test_the_benchmark_keeps_the_server_s_report_of_a_failed_frame(tmp_path: Path) -> None:
    log = tmp_path / "server.log"
    log.write_text("INFO ready\n"
                   "ERROR frame 7 failed (trace abc123)\n"
                   "Traceback (most recent call last):\n"
                   '  File "app/localize/session.py", line 1, in process\n'
                   "    raise ValueError\n"
                   "ValueError: bad\n"
                   "INFO next request\n")
    assert failures_logged(log) == ["ERROR frame 7 failed (trace abc123)\nTraceback (most recent call last):\n"
                                    '  File "app/localize/session.py", line 1, in process\n    raise ValueError\n'
                                    "ValueError: bad"]
    assert failures_logged(tmp_path / "missing.log") == []
