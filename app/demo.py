"""`vnps demo`: the service with the bundled NAIP region and a simulated flight streamed to it."""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import threading
import time
from typing import Any

import httpx
import uvicorn

from app.client import JSON, AsyncClient, Client
from app.config import REPO_DIR, Settings
from app.runtime.allocator import start_on_jemalloc
from app.sim.flight import Camera, load_rgb, render_flight
from app.sim.route import RouteSpec, make_route

SAMPLE_DIR = REPO_DIR / "data" / "naip"
MAP_FILE = "m_4709963_se_14_1_20120731.tif"  # the map: 2012
FRAMES_FILE = "m_4709963_se_14_1_20200831.tif"  # the flight sees 2020: eight years of change
SAMPLE_NAME = "naip-2012-sample"
DEMO_ALTITUDES = (380.0, 480.0)  # a 5 m/px map wants frames that cover a few hundred metres


def add_demo_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=int, default=60, help="frames to fly (default 60)")
    p.add_argument("--fps", type=float, default=2.0)
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--no-telemetry", action="store_true", help="send no heading or altitude")
    p.add_argument("--exit", action="store_true", help="stop the server after the flight")


class ServerThread:
    """uvicorn in a background thread."""

    def __init__(self, settings: Settings) -> None:
        from app.api.app import create_app, server_options

        config = uvicorn.Config(create_app(settings), host=settings.host, port=settings.port, log_level="warning",
                                **server_options(settings))
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def start(self, timeout: float = 60.0) -> None:
        self.thread.start()
        deadline = time.monotonic() + timeout
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("the server did not start")
            time.sleep(0.05)

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(10)


def ensure_sample_region(client: Client | httpx.Client) -> JSON:
    """The sample region, uploaded and ingested through the API if it is not there yet."""
    vnps = client if isinstance(client, Client) else Client(str(client.base_url), http=client)
    if (region := vnps.find_region(SAMPLE_NAME)) is not None:
        return region
    shown = ""

    def show(job: JSON) -> None:
        nonlocal shown
        line = f"  ingesting the sample region: {job['progress'] * 100:5.1f}%  {job['message'] or ''}"
        if line != shown:
            print(("\r" if sys.stdout.isatty() else "\n") + line.ljust(len(shown)), end="", flush=True)
            shown = line

    try:
        return vnps.add_region(SAMPLE_DIR / MAP_FILE, SAMPLE_NAME, on_progress=show, poll_s=0.5,
                               altitude_m_min=DEMO_ALTITUDES[0], altitude_m_max=DEMO_ALTITUDES[1])
    finally:
        print()


async def fly(base_url: str, region: JSON, args: argparse.Namespace, headers: dict[str, str]) -> list[float]:
    """Stream a simulated flight over the region; prints each fix and its error against truth."""
    image, transform = load_rgb(SAMPLE_DIR / FRAMES_FILE)
    w, h = image.shape[1] * transform.a, image.shape[0] * -transform.e
    x0, y1 = transform.c, transform.f
    spec = RouteSpec((x0 + 400, x0 + w - 400), (y1 - h + 400, y1 - 400), length_m=args.frames * 15.0,
                     speed_mps=30.0, fps=args.fps, altitude_m=DEMO_ALTITUDES, seed=args.seed)
    poses = make_route(spec)[: args.frames]
    errors: list[float] = []
    async with AsyncClient(base_url, headers=headers) as client, client.stream(region["id"]) as stream:
        print(f"  session {stream.session_id}: {len(poses)} frames, map 2012, frames rendered from 2020")
        print("   seq  state         lat        lon       error   conf  latency")
        for i, frame in enumerate(render_flight(image, transform, poses, Camera(), seed=args.seed)):
            header: dict[str, Any] = {"seq": i, "t": frame.pose.t, "hfov_deg": Camera().hfov_deg}
            if not args.no_telemetry:
                header |= {"altitude_m": frame.altitude_m, "heading_deg": frame.heading_deg}
            fix = await stream.send(header, frame.jpeg)
            if fix["type"] != "fix":
                print(f"  {i:4d}  error: {fix['message']}")
                continue
            err = math.hypot(fix["x"] - frame.pose.x, fix["y"] - frame.pose.y) if fix["x"] is not None else math.nan
            if fix["status"] == "tracking":
                errors.append(err)
            lat = f"{fix['lat']:.6f}" if fix["lat"] is not None else "-"
            lon = f"{fix['lon']:.6f}" if fix["lon"] is not None else "-"
            print(f"  {i:4d}  {fix['status']:12}  {lat:>10} {lon:>11}  {err:7.1f} m  {fix['confidence']:4.2f}"
                  f"  {fix['latency_ms']:6.1f} ms")
            await asyncio.sleep(max(0.0, 1.0 / args.fps - fix["latency_ms"] / 1e3) * 0.2)
    return errors


def cmd_demo(args: argparse.Namespace, settings: Settings) -> int:
    """Start the server, ingest the sample, fly, report, then keep serving the viewer."""
    start_on_jemalloc(settings.allocator, args.argv)  # the server thread runs in this process
    server = ServerThread(settings)
    server.start()
    base = f"http://{settings.host}:{settings.port}"
    headers: dict[str, str] = {}
    if settings.auth:
        from app.services import open_services

        with open_services(settings) as services:
            _, secret = services.stores.keys.create_key("demo", "operator")
        headers = {"Authorization": f"Bearer {secret}"}
        print(f"auth is on: the demo created an operator key for the viewer's key field:\n  {secret}")
    print(f"VNPS demo: server on {base}")
    with Client(base, headers=headers, timeout=60) as client:
        region = ensure_sample_region(client)
    print(f"  region {region['id']}: {region['cells']} cells, {region['gsd_m']:g} m/px, cell {region['cell_size_m']:g} m")
    errors = asyncio.run(fly(base, region, args, headers))
    good = [e for e in errors if math.isfinite(e)]
    if good:
        rmse = math.sqrt(sum(e * e for e in good) / len(good))
        print(f"  tracked {len(good)}/{args.frames} frames: RMSE {rmse:.1f} m, max {max(good):.1f} m")
    print(f"\nViewer: {base}/   (API docs: {base}/docs)")
    if args.exit:
        server.stop()
        return 0
    try:
        while server.thread.is_alive():
            time.sleep(1)
    except KeyboardInterrupt:
        server.stop()
    return 0



