"""Helpers for the viewer tests: a simulated flight streamed over a real WebSocket in a thread."""

from __future__ import annotations

import asyncio
import json
import threading
from typing import Any

import websockets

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
    """Streams frames over a real WebSocket in a thread and keeps the session open until `land()`."""

    def __init__(self, ws_url: str, frames: list[tuple[dict[str, Any], bytes]], pause_s: float = 0.1) -> None:
        self.ws_url = ws_url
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
            asyncio.run(self._fly())
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc
            self.done.set()

    async def _fly(self) -> None:
        async with websockets.connect(self.ws_url, max_size=2**24) as ws:
            self.session_id = json.loads(await ws.recv())["session_id"]
            for header, jpeg in self.frames:
                await ws.send(json.dumps(header))
                await ws.send(jpeg)
                self.fixes.append(json.loads(await ws.recv()))
                await asyncio.sleep(self.pause_s)
            self.done.set()
            while not self._land.is_set():
                await asyncio.sleep(0.1)
