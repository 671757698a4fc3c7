"""Soak test of the real server: N streams at R Hz for T seconds plus one-shots, through `vnps serve` on 127.0.0.1.

Ingests the bundled 2012 NAIP map into a temporary data directory, starts `vnps serve` in its own process,
streams simulated flights rendered from the 2020 image (each a loop played forward and back, so positions
stay continuous), sends one-shot requests at a fixed rate, and prints: dropped connections, errors, the share
of frames answered (the rest were superseded by a newer frame: newest wins), p50/p95 server latency, and the
server's RSS after the first minute and at the end. Exits 1 when a target is missed (0 dropped, 0 errors,
RSS at the end within 10 % of the first minute's). Not a test: it takes T seconds.

Usage: python scripts/soak.py [--streams 8] [--hz 10] [--seconds 600] [--oneshots-per-s 2]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
import websockets

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from app.sim.flight import Camera, load_rgb, render_flight  # noqa: E402
from app.sim.route import RouteSpec, make_route  # noqa: E402

NAIP = REPO / "data" / "naip"
MAP, FRAMES_FROM = NAIP / "m_4709963_se_14_1_20120731.tif", NAIP / "m_4709963_se_14_1_20200831.tif"
ALTITUDES = (380.0, 480.0)


@dataclass
class Tally:
    """What the clients saw."""

    sent: int = 0
    answered: int = 0
    skipped: int = 0
    dropped: int = 0
    errors: dict[str, int] = field(default_factory=dict)
    stream_ms: list[float] = field(default_factory=list)
    oneshot_ms: list[float] = field(default_factory=list)
    oneshots: int = 0
    oneshots_backlogged: int = 0

    def error(self, code: str) -> None:
        self.errors[code] = self.errors.get(code, 0) + 1


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def flights(n_routes: int, hz: float, frames_per_route: int) -> list[list[tuple[dict[str, float], bytes]]]:
    """(telemetry, JPEG) per frame of each route, played forward then back (a continuous loop)."""
    image, transform = load_rgb(FRAMES_FROM)
    w, h = image.shape[1] * transform.a, image.shape[0] * -transform.e
    out = []
    for seed in range(n_routes):
        spec = RouteSpec((transform.c + 400, transform.c + w - 400), (transform.f - h + 400, transform.f - 400),
                         length_m=frames_per_route * 30.0 / hz, speed_mps=30.0, fps=hz, altitude_m=ALTITUDES,
                         seed=100 + seed)
        frames = [({"altitude_m": f.altitude_m, "heading_deg": f.heading_deg, "hfov_deg": 60.0}, f.jpeg)
                  for f in render_flight(image, transform, make_route(spec)[:frames_per_route], Camera(), seed=seed)]
        out.append(frames + frames[-2:0:-1])
    return out


async def stream(url: str, frames: list[tuple[dict[str, float], bytes]], hz: float, until: float,
                 tally: Tally) -> None:
    """One station: a frame every 1/hz s until `until`; reconnects (counting a drop) if the server closes."""
    seq = 0
    while time.monotonic() < until:
        try:
            async with websockets.connect(url, max_size=2**24, open_timeout=30) as ws:
                json.loads(await asyncio.wait_for(ws.recv(), 30))

                async def receive() -> None:
                    async for raw in ws:
                        message = json.loads(raw)
                        if message["type"] == "fix":
                            tally.answered += 1
                            tally.skipped += int(message["skipped"])
                            tally.stream_ms.append(float(message["latency_ms"]))
                        else:
                            tally.error(f"stream:{message.get('code')}")

                receiver = asyncio.create_task(receive())
                start, first = time.monotonic(), seq
                while time.monotonic() < until and not receiver.done():
                    telemetry, jpeg = frames[seq % len(frames)]
                    await ws.send(json.dumps({"type": "frame", "seq": seq, "t": seq / hz, **telemetry}))
                    await ws.send(jpeg)
                    seq += 1
                    tally.sent += 1
                    await asyncio.sleep(max(0.0, start + (seq - first) / hz - time.monotonic()))
                if receiver.done():  # the server closed this stream
                    raise websockets.ConnectionClosed(None, None)
                await asyncio.sleep(1.0)  # the last answers
                receiver.cancel()
                return
        except (websockets.ConnectionClosed, OSError, TimeoutError):
            tally.dropped += 1
            await asyncio.sleep(1.0)


async def oneshots(base: str, region_id: str, frames: list[tuple[dict[str, float], bytes]], per_s: float,
                   until: float, tally: Tally, max_in_flight: int = 4) -> None:
    """One-shot requests at `per_s` a second (at most `max_in_flight` at a time: the rest count as backlog)."""
    in_flight: set[asyncio.Task[None]] = set()
    async with httpx.AsyncClient(base_url=base, timeout=120) as client:

        async def one(i: int) -> None:
            telemetry, jpeg = frames[(i * 7) % len(frames)]
            form = {"region_id": region_id, **{k: str(v) for k, v in telemetry.items()}}
            try:
                r = await client.post("/v1/localize", data=form, files={"image": ("f.jpg", jpeg, "image/jpeg")})
            except httpx.HTTPError as exc:
                tally.error(f"oneshot:{type(exc).__name__}")
                return
            if r.status_code != 200:
                tally.error(f"oneshot:{r.status_code}")
                return
            tally.oneshots += 1
            tally.oneshot_ms.append(float(r.json()["timing_ms"]["total"]))

        i, start = 0, time.monotonic()
        while time.monotonic() < until:
            in_flight = {t for t in in_flight if not t.done()}
            if len(in_flight) < max_in_flight:
                in_flight.add(asyncio.create_task(one(i)))
            else:
                tally.oneshots_backlogged += 1
            i += 1
            await asyncio.sleep(max(0.0, start + i / per_s - time.monotonic()))
        if in_flight:
            await asyncio.wait(in_flight, timeout=120)


async def soak(args: argparse.Namespace, base: str, region_id: str, pid: int) -> tuple[Tally, float, float]:
    routes = flights(min(args.streams, 8), args.hz, args.frames_per_route)
    tally = Tally()
    start = time.monotonic()
    until = start + args.seconds
    url = f"{base.replace('http', 'ws', 1)}/v1/stream?region_id={region_id}"
    tasks = [asyncio.create_task(stream(url, routes[i % len(routes)], args.hz, until, tally))
             for i in range(args.streams)]
    tasks.append(asyncio.create_task(oneshots(base, region_id, routes[0], args.oneshots_per_s, until, tally)))
    await asyncio.sleep(min(60.0, args.seconds))
    first_minute = rss_mb(pid)
    print(f"after {min(60.0, args.seconds):.0f} s: RSS {first_minute:.0f} MB, {tally.sent} frames sent", flush=True)
    await asyncio.gather(*tasks)
    return tally, first_minute, rss_mb(pid)


def start_server(data: Path, port: int) -> subprocess.Popen[bytes]:
    env = os.environ | {"VNPS_DATA_DIR": str(data), "VNPS_AUTH": "false", "PYTHONPATH": str(REPO)}
    log = (data / "server.log").open("wb")
    return subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--no-worker", "--host", "127.0.0.1",
                             "--port", str(port)], cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--streams", type=int, default=8)
    parser.add_argument("--hz", type=float, default=10.0)
    parser.add_argument("--seconds", type=float, default=600.0)
    parser.add_argument("--oneshots-per-s", type=float, default=2.0)
    parser.add_argument("--frames-per-route", type=int, default=150)
    parser.add_argument("--port", type=int, default=8799)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="vnps-soak-") as tmp:
        data = Path(tmp)
        env = os.environ | {"VNPS_DATA_DIR": str(data), "PYTHONPATH": str(REPO)}
        ingested = subprocess.run([sys.executable, "-m", "app.cli", "ingest", str(MAP), "--name", "soak",
                                   "--altitude-m-min", str(ALTITUDES[0]), "--altitude-m-max", str(ALTITUDES[1])],
                                  cwd=REPO, env=env, capture_output=True, text=True, check=True)
        region_id = json.loads(ingested.stdout.strip().splitlines()[-1])["region"]
        server = start_server(data, args.port)
        base = f"http://127.0.0.1:{args.port}"
        try:
            deadline = time.monotonic() + 90
            while not _ready(base):
                if time.monotonic() > deadline or server.poll() is not None:
                    raise SystemExit("the server did not become ready")
                time.sleep(0.5)
            tally, first, last = asyncio.run(soak(args, base, region_id, server.pid))
            alive = server.poll() is None
        finally:
            server.terminate()
            server.wait(20)
    return report(args, tally, first, last, alive)


def _ready(base: str) -> bool:
    try:
        return httpx.get(f"{base}/readyz", timeout=5).status_code == 200
    except httpx.HTTPError:
        return False


def report(args: argparse.Namespace, tally: Tally, first: float, last: float, alive: bool) -> int:
    def pct(values: list[float], q: float) -> float:
        return float(np.percentile(values, q)) if values else float("nan")

    errors = sum(tally.errors.values())
    growth = (last - first) / first
    print(f"soak: {args.streams} streams at {args.hz:g} Hz and {args.oneshots_per_s:g} one-shots/s for "
          f"{args.seconds:g} s, on {os.cpu_count()} cores")
    print(f"dropped connections: {tally.dropped}; errors: {errors} {tally.errors or ''}; server alive: {alive}")
    print(f"stream frames: {tally.sent} sent, {tally.answered} answered ({tally.answered / max(1, tally.sent):.1%}), "
          f"{tally.skipped} superseded by a newer frame")
    print(f"stream server latency: p50 {pct(tally.stream_ms, 50):.0f} ms, p95 {pct(tally.stream_ms, 95):.0f} ms")
    print(f"one-shots: {tally.oneshots} answered, {tally.oneshots_backlogged} not sent (4 in flight); "
          f"p50 {pct(tally.oneshot_ms, 50):.0f} ms, p95 {pct(tally.oneshot_ms, 95):.0f} ms")
    print(f"server RSS: {first:.0f} MB after the first minute, {last:.0f} MB at the end ({growth:+.1%})")
    ok = tally.dropped == 0 and errors == 0 and abs(growth) <= 0.10 and alive
    print("targets met" if ok else "TARGETS MISSED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
