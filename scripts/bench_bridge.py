"""End-to-end latency of `vnps bridge`: frame in -> GPS_INPUT out, against the service's own latency.

A real server (uvicorn, the bundled 2012 NAIP region ingested through the API), the demo's simulated flight
over the 2020 image written as a vnps-flight/1 directory, `vnps bridge` run as a process streaming it with
its telemetry, and a real pymavlink endpoint on 127.0.0.1 receiving GPS_INPUT. For every frame:
- end to end: when the endpoint received the frame's GPS_INPUT minus the frame's capture time (the instant
  the bridge took it from the source, carried in GPS_INPUT.time_usec; one clock, one machine);
- service: the fix's `latency_ms` (frame received -> fix sent, measured by the server), read from its feed.
Prints p50 / p95 of both and their ratio. It is not a test.

Usage: python scripts/bench_bridge.py [--frames 60] [--rate 4] [--data DIR]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import websockets

from app.client import Client
from app.config import REPO_DIR, Settings
from app.demo import DEMO_ALTITUDES, FRAMES_FILE, SAMPLE_DIR, ServerThread, ensure_sample_region
from app.sim.flight import Camera, load_rgb, render_flight
from app.sim.recording import FlightWriter
from app.sim.route import RouteSpec, make_route


def write_flight(root: Path, frames: int, seed: int = 3) -> None:
    """The demo's route (30 m/s, 2 fps, 380-480 m) over the 2020 image, with its noisy telemetry."""
    image, transform = load_rgb(SAMPLE_DIR / FRAMES_FILE)
    w, h = image.shape[1] * transform.a, image.shape[0] * -transform.e
    spec = RouteSpec((transform.c + 400, transform.c + w - 400), (transform.f - h + 400, transform.f - 400),
                     length_m=frames * 15.0, speed_mps=30.0, fps=2.0, altitude_m=DEMO_ALTITUDES, seed=seed)
    writer = FlightWriter(root, "bench", "EPSG:26914", {"width_px": 256, "hfov_deg": 60.0}, source="simulated")
    for f in render_flight(image, transform, make_route(spec)[:frames], Camera(), seed=seed):
        p = f.pose
        writer.add(f.jpeg, p.t, {"x": p.x, "y": p.y}, {"altitude_m": f.altitude_m, "heading_deg": f.heading_deg,
                                                         "hfov_deg": 60.0})
    writer.close()


class Endpoint:
    """A pymavlink endpoint listening on 127.0.0.1: every GPS_INPUT with its arrival time."""

    def __init__(self) -> None:
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil

        mavutil.set_dialect("ardupilotmega")
        import socket

        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.link = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.port}")
        self.received: list[tuple[int, dict[str, Any]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            msg = self.link.recv_match(type="GPS_INPUT", blocking=True, timeout=0.2)
            if msg is not None:
                self.received.append((time.time_ns() // 1000, msg.to_dict()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.link.close()


class Feed:
    """The server's fixes (its live feed), with their latency_ms."""

    def __init__(self, ws_url: str) -> None:
        self.fixes: list[dict[str, Any]] = []
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run(ws_url + "/v1/events")), daemon=True)
        self._thread.start()
        self._ready.wait(10)

    async def _run(self, url: str) -> None:
        async with websockets.connect(url) as ws:
            self._ready.set()
            while not self._stop.is_set():
                try:
                    event = json.loads(await asyncio.wait_for(ws.recv(), 0.2))
                except TimeoutError:
                    continue
                if event.get("type") == "fix":
                    self.fixes.append(event)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--rate", type=float, default=4.0, help="frames a second the bridge sends")
    parser.add_argument("--data", type=Path, help="data dir to reuse (default: a fresh temporary one)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="vnps-bench-bridge-") as tmp:
        return run(args, args.data or Path(tmp) / "data", Path(tmp))


def run(args: argparse.Namespace, data: Path, tmp: Path) -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    settings = Settings(data_dir=data, auth=False, host="127.0.0.1", port=port, run_worker=True, ort_threads=1)
    server = ServerThread(settings)
    server.start()
    endpoint = Endpoint()
    try:
        base = f"http://127.0.0.1:{port}"
        with Client(base, timeout=600) as client:
            region = ensure_sample_region(client)
        flight = tmp / "flight"
        write_flight(flight, args.frames)
        feed = Feed(f"ws://127.0.0.1:{port}")
        env = dict(os.environ, PYTHONPATH=str(REPO_DIR))
        t0 = time.perf_counter()
        run = subprocess.run([sys.executable, "-m", "app.cli", "bridge", "--server", base, "--region", region["id"],
                              "--source", str(flight), "--mavlink-out", f"udpout:127.0.0.1:{endpoint.port}",
                              "--rate", str(args.rate)], cwd=REPO_DIR, env=env, capture_output=True, text=True,
                             timeout=600, check=False)
        elapsed = time.perf_counter() - t0
        time.sleep(0.5)
        feed.close()
    finally:
        endpoint.close()
        server.stop()
    if run.returncode != 0:
        print(run.stderr, file=sys.stderr)
        return run.returncode
    fixes = {f["time_usec"]: f for f in feed.fixes}
    e2e, service, valid = [], [], 0
    for arrived, g in endpoint.received:
        fix = fixes.get(g["time_usec"])
        if fix is None:
            continue  # a "no position" keepalive, not the answer to a frame
        e2e.append((arrived - g["time_usec"]) / 1e3)
        service.append(float(fix["latency_ms"]))
        valid += g["fix_type"] == 3
    if not e2e:
        print("no GPS_INPUT matched a fix", file=sys.stderr)
        return 1
    print(f"{len(e2e)} frames ({valid} sent as 3-D fixes) in {elapsed:.1f} s at --rate {args.rate:g}")
    print(f"end to end, frame in -> GPS_INPUT out: p50 {pct(e2e, 50):.1f} ms, p95 {pct(e2e, 95):.1f} ms")
    print(f"service, frame received -> fix sent:  p50 {pct(service, 50):.1f} ms, p95 {pct(service, 95):.1f} ms")
    print(f"ratio end to end / service: p50 {pct(e2e, 50) / pct(service, 50):.2f}, "
          f"p95 {pct(e2e, 95) / pct(service, 95):.2f}")
    overhead = [a - b for a, b in zip(e2e, service, strict=True)]
    print(f"bridge + transport overhead (end to end - service): p50 {pct(overhead, 50):.1f} ms, "
          f"p95 {pct(overhead, 95):.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
