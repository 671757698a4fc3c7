"""One-shot benchmark of the real server: `POST /v1/localize` on the sample region through `vnps serve` on 127.0.0.1.

Ingests the bundled 2012 NAIP map (the sample region) into a temporary data directory, starts `vnps serve` in its
own process and sends it frames rendered from the 2020 image (the same flights `scripts/bench_streams.py` plays),
twice: with telemetry (altitude, heading, HFOV) and without (HFOV only). For each it prints:
- one request at a time over N frames: p50 / p95 / max of the server's time (`timing_ms.total`) and of the
  client's round trip (upload, multipart parsing, decoding and the JSON answer included), the fixes' statuses,
  and the server's CPU per request;
- C requests at once, R rounds: p50 / p95 / max round trip (the server runs VNPS_WORK_CONCURRENCY of them at a
  time; the others wait for the gate).
A measurement script, not a test: it exits 0 whatever it measures.

Usage: python scripts/bench_oneshot.py [--frames 40] [--concurrent 20] [--rounds 3]
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from app.eval.streamload import (  # noqa: E402
    Frame,
    cpu_seconds,
    percentile,
    post_localize,
    sample_loops,
    served_sample,
)

WITHOUT_TELEMETRY = ("altitude_m", "heading_deg")


@dataclass
class Timings:
    """What one series of requests measured."""

    server_ms: list[float] = field(default_factory=list)
    round_trip_ms: list[float] = field(default_factory=list)
    statuses: Counter[str] = field(default_factory=Counter)

    def summary(self, values: list[float]) -> str:
        """p50 / p95 / max of `values`, ms."""
        return (f"p50 {percentile(values, 50):.0f} ms, p95 {percentile(values, 95):.0f} ms, "
                f"max {max(values, default=float('nan')):.0f} ms")


async def one(client: httpx.AsyncClient, region_id: str, frame: Frame, telemetry: bool, out: Timings) -> None:
    """One request; its times and status (an HTTP error counts by its code)."""
    fields = {k: v for k, v in frame[0].items() if telemetry or k not in WITHOUT_TELEMETRY}
    start = time.perf_counter()
    r = await post_localize(client, region_id, fields, frame[1])
    out.round_trip_ms.append((time.perf_counter() - start) * 1e3)
    if r.status_code != 200:
        out.statuses[f"http {r.status_code}"] += 1
        return
    answer = r.json()
    out.statuses[str(answer["status"])] += 1
    out.server_ms.append(float(answer["timing_ms"]["total"]))


async def sequential(base: str, region_id: str, frames: list[Frame], telemetry: bool) -> Timings:
    """One request at a time over `frames`."""
    out = Timings()
    async with httpx.AsyncClient(base_url=base, timeout=120) as client:
        for frame in frames:
            await one(client, region_id, frame, telemetry, out)
    return out


async def concurrent(base: str, region_id: str, frames: list[Frame], telemetry: bool, at_once: int,
                     rounds: int) -> Timings:
    """`rounds` rounds of `at_once` requests sent together."""
    out = Timings()
    limits = httpx.Limits(max_connections=at_once, max_keepalive_connections=at_once)
    async with httpx.AsyncClient(base_url=base, timeout=120, limits=limits) as client:
        for r in range(rounds):
            batch = [frames[(r * at_once + i) % len(frames)] for i in range(at_once)]
            await asyncio.gather(*(one(client, region_id, f, telemetry, out) for f in batch))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--concurrent", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--port", type=int, default=8799)
    args = parser.parse_args()
    if not 1 <= args.frames <= 1000 or not 1 <= args.concurrent <= 64 or not 1 <= args.rounds <= 50:
        raise SystemExit("--frames 1..1000, --concurrent 1..64, --rounds 1..50")
    per_route = 30
    routes = sample_loops(-(-args.frames // per_route), 1.0, per_route)  # a frame a second: 30 m apart
    frames = [f for route in routes for f in route[:per_route]][: args.frames]
    with served_sample(args.port, "bench-oneshot") as served:
        pid = served.process.pid
        asyncio.run(sequential(served.base, served.region_id, frames[:1], True))  # the region and encoders loaded
        for telemetry in (True, False):
            label = "with telemetry" if telemetry else "without telemetry (HFOV only)"
            cpu0 = cpu_seconds(pid)
            alone = asyncio.run(sequential(served.base, served.region_id, frames, telemetry))
            cpu_ms = 1e3 * (cpu_seconds(pid) - cpu0) / max(1, len(frames))
            print(f"one-shots {label}, {len(frames)} one at a time:")
            print(f"  server time {alone.summary(alone.server_ms)}; round trip {alone.summary(alone.round_trip_ms)}")
            print(f"  statuses {dict(alone.statuses)}; server CPU {cpu_ms:.0f} ms per one-shot")
            crowd = asyncio.run(concurrent(served.base, served.region_id, frames, telemetry, args.concurrent,
                                           args.rounds))
            print(f"  {args.concurrent} at once, {args.rounds} rounds: round trip {crowd.summary(crowd.round_trip_ms)}; "
                  f"statuses {dict(crowd.statuses)}", flush=True)


if __name__ == "__main__":
    main()
