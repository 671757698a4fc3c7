"""A video file made here (cv2.VideoWriter from simulated frames) through `vnps bridge` end to end: decoded,
paced by its timestamps, given the autopilot's telemetry, localized, and sent on as GPS_INPUT."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from support import ServerThread, free_port

from app.sim.recording import from_lonlat

from .autopilot import Autopilot
from .conftest import sessions_in, url
from .feed import FeedRecorder
from .recorded import ALTITUDE_M, HEADING_DEG, Straight, bridge, write_video

VIDEO = Straight(28)
VIDEO_FPS = 4.0


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_video(tmp_path_factory.mktemp("video") / "flight.avi", VIDEO, fps=VIDEO_FPS)


def test_a_video_file_goes_through_the_bridge(server: ServerThread, naip_region: Any, video: Path) -> None:
    port = free_port()
    with FeedRecorder(server.ws_url) as feed, \
            Autopilot(f"udpin:127.0.0.1:{port}", yaw_deg=HEADING_DEG, relative_alt_m=ALTITUDE_M) as autopilot:
        run = bridge("--server", url(server), "--region", naip_region[1].id, "--source", str(video),
                     "--mavlink", f"udpout:127.0.0.1:{port}", "--hfov-deg", "60", "--rate", str(VIDEO_FPS))
        assert run.returncode == 0, run.stderr
        (session_id,) = sessions_in(run.stderr)
        fixes = [f for f in feed.wait_fixes(1) if f["session_id"] == session_id]
    assert f"video {video.name} ({VIDEO_FPS:g} fps)" in run.stderr
    assert len(fixes) >= len(VIDEO.poses()) - 2
    assert [f["t"] for f in fixes] == sorted(f["t"] for f in fixes)
    for f in fixes:  # the video's own timestamps, frame index / fps
        assert f["t"] == pytest.approx(f["seq"] / VIDEO_FPS, abs=1e-6)
    gps = {m.fields["time_usec"]: m.fields for m in autopilot.messages("GPS_INPUT")}
    poses = VIDEO.poses()
    tracked = 0
    for f in fixes:
        g = gps[f["time_usec"]]
        if g["fix_type"] != 3:
            continue
        tracked += 1
        x, y = from_lonlat("EPSG:26914", [g["lon"] / 1e7], [g["lat"] / 1e7])
        truth = poses[f["seq"]]
        assert math.hypot(x[0] - truth.x, y[0] - truth.y) < 30.0  # the decoded frames were placed where flown
    assert tracked >= 10


def test_a_half_rate_keeps_every_other_frame(server: ServerThread, naip_region: Any, video: Path) -> None:
    port = free_port()
    with FeedRecorder(server.ws_url) as feed, \
            Autopilot(f"udpin:127.0.0.1:{port}", yaw_deg=HEADING_DEG, relative_alt_m=ALTITUDE_M):
        run = bridge("--server", url(server), "--region", naip_region[1].id, "--source", str(video),
                     "--mavlink", f"udpout:127.0.0.1:{port}", "--hfov-deg", "60", "--rate", str(VIDEO_FPS / 2))
        assert run.returncode == 0, run.stderr
        (session_id,) = sessions_in(run.stderr)
        seqs = [f["seq"] for f in feed.wait_fixes(1) if f["session_id"] == session_id]
    # paced by the video's clock, subsampled by the rate (a frame may still be dropped while a slow one is matched)
    assert seqs == sorted(seqs) and all(s % 2 == 0 for s in seqs) and len(seqs) >= len(VIDEO.poses()) // 2 - 2
