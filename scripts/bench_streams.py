"""Stream benchmark of the real server: N stations at R Hz for T seconds through `vnps serve` on 127.0.0.1.

Ingests the bundled 2012 NAIP map (the sample region) into a temporary data directory, starts `vnps serve` in
its own process and streams prerecorded flights rendered from the 2020 image, with telemetry, over WebSocket
(four closed circuits of 600 m radius at 30 m/s, 1257 frames a lap at 10 Hz, flown round and round; the stations
that share one start spread around it). Prints:
- the RSS floor: a process that only imports the runtime libraries the server uses;
- the server's RSS idle (ready, the region loaded by one frame, then 5 s without work: the server hands freed
  heap back once idle for `VNPS_HEAP_TRIM_S`), then sampled every 5 s under load (first minute, largest, last),
  and 5 s after the load;
- the share of frames answered (the rest were superseded by a newer frame: newest wins), the answered
  frames' stream states and the engine's time (`timing_ms.total`) per frame in each state, errors, dropped
  connections, p50 / p95 / max server latency (`latency_ms` of each fix), and per state the latency and the
  frames superseded before an answered frame of that state;
- the server's CPU per answered frame (process CPU seconds, all threads, over the frames it answered);
- the same frames through the NCC baseline tracker (`app/baselines/ncc.py`) in this process, one thread,
  decode included, and the ratio of the two CPU figures. The NCC run has no server around it: the ratio also
  holds the server's own work (WebSocket, JSON, the session registry).
A measurement script, not a test: it takes T seconds and exits 0 whatever it measures.

Usage: python scripts/bench_streams.py [--streams 16] [--hz 10] [--seconds 600] [--lap-m 3770]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import cv2
import httpx
import numpy as np
import websockets

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from app.baselines.ncc import NCCTracker  # noqa: E402
from app.eval.streamload import (  # noqa: E402
    SAMPLE_MAP,
    Frame,
    Tally,
    cpu_seconds,
    failures_logged,
    percentile,
    rss_mb,
    sample_circuits,
    served_sample,
    station_starts,
    stream,
)
from app.localize.frame import decode_image  # noqa: E402
from app.sim.flight import load_rgb  # noqa: E402

RUNTIME_IMPORTS = ("import numpy, cv2, onnxruntime, rasterio, fastapi, uvicorn, pydantic_settings, prometheus_client, "
                   "websockets, sqlite_vec, pysqlite3")


def floor_rss_mb() -> float:
    """RSS of a fresh interpreter that imports only the runtime libraries, MB."""
    code = f"{RUNTIME_IMPORTS}\nfrom pathlib import Path\n" \
           "print([l for l in Path('/proc/self/status').read_text().splitlines() if l.startswith('VmRSS:')][0])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    return int(out.split()[1]) / 1024


async def warm_up(url: str, frame: Frame) -> None:
    """One frame through one stream: the region is loaded, the encoders are too."""
    async with websockets.connect(url, max_size=2**24, open_timeout=30) as ws:
        json.loads(await asyncio.wait_for(ws.recv(), 30))
        await ws.send(json.dumps({"type": "frame", "seq": 0, "t": 0.0, **frame[0]}))
        await ws.send(frame[1])
        json.loads(await asyncio.wait_for(ws.recv(), 60))


async def load(url: str, routes: list[list[Frame]], args: argparse.Namespace, pid: int) -> tuple[Tally, list[float]]:
    """The N streams for T seconds; the server's RSS every 5 s."""
    tally, samples = Tally(), []
    until = time.monotonic() + args.seconds
    tasks = [asyncio.create_task(stream(url, frames, args.hz, until, tally, start))
             for frames, start in station_starts(routes, args.streams)]
    while time.monotonic() < until:
        await asyncio.sleep(min(5.0, max(0.0, until - time.monotonic())))
        samples.append(rss_mb(pid))
    await asyncio.gather(*tasks)
    return tally, samples


def ncc_cpu_ms(frames: list[Frame]) -> float:
    """CPU ms per frame of the NCC baseline tracker over `frames` (decode included; its first, global search
    left out: that is its initialisation)."""
    cv2.setNumThreads(1)
    image, transform = load_rgb(SAMPLE_MAP)
    tracker = NCCTracker(image, transform)
    tracker.start(None, None, frames[0][0].get("heading_deg"))
    times = []
    for i, (telemetry, jpeg) in enumerate(frames):
        c0 = time.process_time()
        tracker.step(decode_image(jpeg), dict(telemetry), float(i))
        times.append(time.process_time() - c0)
    return 1e3 * sum(times[1:]) / max(1, len(times) - 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--streams", type=int, default=16)
    parser.add_argument("--hz", type=float, default=10.0)
    parser.add_argument("--seconds", type=float, default=600.0)
    parser.add_argument("--lap-m", type=float, default=3770.0, help="circuit length, metres (600 m radius)")
    parser.add_argument("--port", type=int, default=8798)
    args = parser.parse_args()
    if not 1 <= args.streams <= 64 or not 0 < args.hz <= 50 or not 0 < args.seconds <= 3600:
        raise SystemExit("--streams 1..64, --hz up to 50, --seconds up to 3600")
    print(f"RSS floor (a process importing only the runtime libraries): {floor_rss_mb():.0f} MB", flush=True)
    routes = sample_circuits(min(args.streams, 4), args.hz, args.lap_m)
    with served_sample(args.port, "bench-streams") as served:
        pid, url = served.process.pid, served.stream_url()
        asyncio.run(warm_up(url, routes[0][0]))
        time.sleep(5.0)
        allocator = httpx.get(f"{served.base}/healthz", timeout=10).json().get("allocator", "?")
        print(f"server RSS idle (region loaded): {rss_mb(pid):.0f} MB (allocator {allocator}, VNPS_ALLOCATOR)",
              flush=True)
        cpu0, wall0 = cpu_seconds(pid), time.monotonic()
        tally, samples = asyncio.run(load(url, routes, args, pid))
        cpu, wall = cpu_seconds(pid) - cpu0, time.monotonic() - wall0
        alive = served.process.poll() is None
        time.sleep(5.0)
        after = rss_mb(pid) if alive else float("nan")
        failures = failures_logged(served.log) if tally.errors else []
    server_ms = 1e3 * cpu / max(1, tally.answered)
    first_minute = samples[min(len(samples), 12) - 1] if samples else float("nan")
    print(f"{args.streams} streams at {args.hz:g} Hz for {args.seconds:g} s on {os.cpu_count()} cores "
          f"(load average at the end {os.getloadavg()[0]:.1f})")
    print(f"frames: {tally.sent} sent, {tally.answered} answered ({tally.answered / max(1, tally.sent):.1%}), "
          f"{tally.skipped} superseded; errors {sum(tally.errors.values())} {tally.errors or ''}; "
          f"dropped connections {tally.dropped}; server alive {alive}")
    for failure in failures:  # an `internal` error: the server's own report of it
        print(f"server log:\n{failure}")
    shares = ", ".join(f"{k} {v / max(1, tally.answered):.0%}" for k, v in sorted(tally.states.items()))
    print(f"answered frames by state: {shares}")
    work = {k: sum(v) for k, v in tally.engine_ms.items()}
    print("engine time (timing_ms.total) by state: " + ", ".join(
        f"{k} {np.mean(tally.engine_ms[k]):.1f} ms per frame, {w / max(1e-9, sum(work.values())):.0%} of it"
        for k, w in sorted(work.items())))
    print(f"server latency: p50 {percentile(tally.stream_ms, 50):.1f} ms, p95 {percentile(tally.stream_ms, 95):.1f} ms, "
          f"max {max(tally.stream_ms, default=float('nan')):.1f} ms")
    print("by the answered frame's state: " + "; ".join(
        f"{k} p50 {percentile(v, 50):.0f} / p95 {percentile(v, 95):.0f} ms, "
        f"{tally.skipped_by_state.get(k, 0)} superseded before it" for k, v in sorted(tally.latency_ms.items())))
    print(f"server CPU: {cpu:.1f} s over {wall:.0f} s ({cpu / wall:.2f} cores), {server_ms:.2f} ms per answered frame")
    print(f"server RSS under load: {first_minute:.0f} MB at one minute, {max(samples, default=float('nan')):.0f} MB "
          f"largest, {samples[-1] if samples else float('nan'):.0f} MB last; 5 s after it {after:.0f} MB")
    ncc_ms = ncc_cpu_ms(routes[0])
    print(f"NCC baseline tracker, same frames in this process: {ncc_ms:.2f} ms CPU per frame; "
          f"server / NCC = {server_ms / ncc_ms:.2f}")


if __name__ == "__main__":
    main()
