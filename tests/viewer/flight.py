"""Helpers for the viewer tests: a simulated flight streamed over a real WebSocket in a thread."""

from __future__ import annotations

import threading
import time
from typing import Any

from app.client import Client
from app.demo import DEMO_ALTITUDES, FRAMES_FILE, SAMPLE_DIR
from app.sim.flight import Camera, load_rgb, render_flight
from app.sim.route import RouteSpec, make_route


def flight_frames(frames: int, seed: int = 3) -> list[tuple[dict[str, Any], bytes]]:
    """(header, JPEG) pairs of a short flight rendered from the 2020 image, as `vnps demo` flies it."""
    image, transform = load_rgb(SAMPLE_DIR / FRAMES_FILE)
    w, h = image.shape[1] * transform.a, image.shape[0] * -transform.e
    x0, y1 = transform.c, transform.f
    spec = RouteSpec((x0 + 400, x0 + w - 400), (y1 - h + 400, y1 - 400), length_m=frames * 15.0,
                     speed_mps=30.0, fps=2.0, altitude_m=DEMO_ALTITUDES, seed=seed)
    poses = make_route(spec)[:frames]
    out = []
    for i, frame in enumerate(render_flight(image, transform, poses, Camera(), seed=seed)):
        header = {"type": "frame", "seq": i, "t": frame.pose.t, "hfov_deg": Camera().hfov_deg,
                  "altitude_m": frame.altitude_m, "heading_deg": frame.heading_deg}
        out.append((header, frame.jpeg))
    return out


class Flight:
    """Streams frames to a region of the server at `base_url` in a thread; keeps the session open until `land()`."""

    def __init__(self, base_url: str, region_id: str, frames: list[tuple[dict[str, Any], bytes]],
                 pause_s: float = 0.1) -> None:
        self.base_url, self.region_id = base_url, region_id
        self.frames = frames
        self.pause_s = pause_s
        self.fixes: list[dict[str, Any]] = []
        self.session_id: str | None = None
        self.error: BaseException | None = None
        self.done = threading.Event()
        self._land = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> Flight:
        self._thread.start()
        return self

    def land(self, timeout: float = 30.0) -> None:
        """Close the stream (the session ends) and wait for the thread."""
        self._land.set()
        self._thread.join(timeout)

    def _run(self) -> None:
        try:
            with Client(self.base_url) as vnps, vnps.stream(self.region_id) as stream:
                self.session_id = stream.session_id
                for fix in stream.send_all(self.frames):
                    self.fixes.append(fix)
                    time.sleep(self.pause_s)
                self.done.set()
                self._land.wait()
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc
            self.done.set()
