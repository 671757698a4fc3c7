"""Recorded flights for the bridge tests: a straight simulated flight over the 2020 NAIP image (the map is
2012), written as a `vnps-flight/1` directory or a video file, and `vnps bridge` run as a process."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from support import NAIP_2020, REPO

from app.sim.flight import Camera, load_rgb, render_flight
from app.sim.recording import Flight, FlightWriter
from app.sim.route import Pose

ALTITUDE_M = 430.0
HEADING_DEG = 298.4  # the demo route's first heading
SPEED_MPS = 30.0
FPS = 2.0
START = (487_554.7, 5_207_166.3)  # EPSG:26914, where the demo route starts (seed 3)


@dataclass(frozen=True)
class Straight:
    """A straight, level flight: `frames` poses from START along HEADING_DEG."""

    frames: int
    noise: range = range(0)  # frames replaced by noise (no match: the track coasts, then is lost)

    def poses(self) -> list[Pose]:
        step = SPEED_MPS / FPS
        h = math.radians(HEADING_DEG)
        return [Pose(i / FPS, START[0] + i * step * math.sin(h), START[1] + i * step * math.cos(h), ALTITUDE_M,
                     HEADING_DEG) for i in range(self.frames)]

    def rendered(self) -> list[tuple[Pose, bytes]]:
        """(pose, JPEG) of every frame; the `noise` frames are random noise."""
        image, transform = load_rgb(NAIP_2020)
        rng = np.random.default_rng(0)
        out = []
        for i, f in enumerate(render_flight(image, transform, self.poses(), Camera(), seed=4)):
            jpeg = f.jpeg
            if i in self.noise:
                noise = rng.integers(0, 256, (256, 256, 3), dtype=np.uint8)
                jpeg = cv2.imencode(".jpg", noise)[1].tobytes()
            out.append((f.pose, jpeg))
        return out


def write_flight(root: Path, flight: Straight, telemetry: bool = True) -> Flight:
    """The flight as a vnps-flight/1 directory (telemetry: exact altitude and heading, or none at all)."""
    writer = FlightWriter(root, "straight", "EPSG:26914", {"width_px": 256, "height_px": 256, "hfov_deg": 60.0,
                                                           "fps": FPS}, source="simulated")
    for pose, jpeg in flight.rendered():
        tel: dict[str, float | None] = {"hfov_deg": 60.0, "altitude_m": None, "heading_deg": None}
        if telemetry:
            tel |= {"altitude_m": pose.altitude_m, "heading_deg": pose.heading_deg}
        writer.add(jpeg, pose.t, {"x": pose.x, "y": pose.y, "altitude_m": pose.altitude_m,
                                  "heading_deg": pose.heading_deg}, tel)
    return writer.close()


def write_video(path: Path, flight: Straight, fps: float = FPS) -> Path:
    """The flight's frames as an MJPG AVI file (cv2.VideoWriter)."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (256, 256))
    assert writer.isOpened(), "OpenCV cannot write MJPG video here"
    for _, jpeg in flight.rendered():
        writer.write(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR))
    writer.release()
    return path


def bridge(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    """Run `vnps bridge ARGS` (python -m app.cli, this checkout) to its end."""
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
    return subprocess.run([sys.executable, "-m", "app.cli", "bridge", *args], cwd=REPO, env=env, text=True,
                          capture_output=True, timeout=timeout_s, check=False)


def start_bridge(*args: str) -> subprocess.Popen[str]:
    """Start `vnps bridge ARGS` in the background (stderr, its log, is captured)."""
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "app.cli", "bridge", *args], cwd=REPO, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
