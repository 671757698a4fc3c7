"""`vnps bridge` exit statuses: 0 at the end of a finite source, 2 on bad arguments, 1 when it cannot go on
(with the documented messages)."""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Any

import pytest
from support import ServerThread, free_port

from app.sim.recording import Flight

from .conftest import LOST_AND_FOUND, url
from .recorded import bridge

REQUIRED = ("--server", "http://127.0.0.1:9", "--region", "r1")


@pytest.mark.parametrize(("args", "message"), [
    (["--region", "r1", "--source", "."], "the following arguments are required: --server"),
    ([*REQUIRED, "--source", "/nonexistent/flight"], "is neither a flight or image directory"),
    ([*REQUIRED, "--source", "FLIGHT", "--rate", "0"], "--rate must be between"),
    ([*REQUIRED, "--source", "FLIGHT", "--hfov-deg", "nan"], "--hfov-deg must be between"),
    ([*REQUIRED, "--source", "FLIGHT", "--mavlink", "flight.tlog"], "--mavlink 'flight.tlog': expected"),
    ([*REQUIRED, "--source", "FLIGHT", "--mavlink", "udpout:127.0.0.1:1", "--mavlink-in", "udpin:0.0.0.0:2"],
     "give either --mavlink"),
    ([*REQUIRED, "--source", "FLIGHT", "--nmea-out", "ftp:host:1"], "--nmea-out 'ftp:host:1': expected"),
    ([*REQUIRED, "--source", "FLIGHT", "--sysid", "0"], "--sysid must be between 1 and 255"),
    ([*REQUIRED, "--source", "FLIGHT", "--send-attitude"], "--send-attitude needs the autopilot's telemetry"),
    (["--server", "localhost:8000", "--region", "r1", "--source", "FLIGHT"], "--server 'localhost:8000'"),
    ([*REQUIRED, "--source", "EMPTY"], "holds no images"),
])
def test_bad_arguments_exit_2(args: list[str], message: str, told_flight: Flight, tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    args = [str(told_flight.root) if a == "FLIGHT" else str(tmp_path / "empty") if a == "EMPTY" else a for a in args]
    run = bridge(*args, timeout_s=60)
    assert run.returncode == 2, run.stderr
    assert message in run.stderr


def test_an_unknown_region_exits_1(server: ServerThread, told_flight: Flight) -> None:
    run = bridge("--server", url(server), "--region", "nope", "--source", str(told_flight.root), "--rate", "20",
                 timeout_s=60)
    assert run.returncode == 1
    assert "error: the server refused the stream: region 'nope' does not exist (not_found)" in run.stderr


def test_a_service_that_never_answers_exits_1(tmp_path: Path, told_flight: Flight) -> None:
    run = bridge("--server", f"http://127.0.0.1:{free_port()}", "--region", "r1", "--source", str(told_flight.root),
                 "--rate", "20", timeout_s=60)
    assert run.returncode == 1
    assert "service unreachable" in run.stderr and "answered no frame" in run.stderr


def test_outputs_that_cannot_open_exit_1(server: ServerThread, told_flight: Flight, tmp_path: Path,
                                         naip_region: Any) -> None:
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        run = bridge("--server", url(server), "--region", naip_region[1].id, "--source", str(told_flight.root),
                     "--nmea-out", f"tcp:127.0.0.1:{port}", timeout_s=60)
    assert run.returncode == 1 and f"error: cannot listen for NMEA clients on 127.0.0.1:{port}" in run.stderr
    run = bridge("--server", url(server), "--region", naip_region[1].id, "--source", str(told_flight.root),
                 "--mavlink", "/dev/ttyVNPS-none,57600", timeout_s=60)
    assert run.returncode == 1 and "error: cannot open the MAVLink autopilot link /dev/ttyVNPS-none,57600" in run.stderr
    not_video = tmp_path / "notes.mp4"
    not_video.write_text("not a video")
    run = bridge("--server", url(server), "--region", naip_region[1].id, "--source", str(not_video), timeout_s=60)
    assert run.returncode == 1 and "error: OpenCV cannot open the video" in run.stderr


def test_a_finite_source_exits_0_after_its_last_fix(server: ServerThread, naip_region: Any, told_flight: Flight) -> None:
    run = bridge("--server", url(server), "--region", naip_region[1].id, "--source", str(told_flight.root),
                 "--rate", "10", timeout_s=120)
    assert run.returncode == 0, run.stderr
    assert f"done: {LOST_AND_FOUND.frames} frames" in run.stderr
