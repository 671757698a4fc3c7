"""Soak test of the real server: N streams at R Hz for T seconds plus one-shots, through `vnps serve` on 127.0.0.1.

Ingests the bundled 2012 NAIP map into a temporary data directory, starts `vnps serve` in its own process,
streams simulated flights rendered from the 2020 image (closed circuits flown round and round), sends
one-shot requests at a fixed rate, and prints: dropped connections, errors, the share of frames answered
(the rest were superseded by a newer frame: newest wins), p50/p95 server latency, and the server's RSS
after the first minute and at the end. Exits 1 when a target is missed (0 dropped, 0 errors, RSS at the end
within 10 % of the first minute's). Not a test: it takes T seconds.

Usage: python scripts/soak.py [--streams 8] [--hz 10] [--seconds 600] [--oneshots-per-s 2]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from app.eval.streamload import (  # noqa: E402
    Frame,
    Served,
    Tally,
    percentile,
    post_localize,
    rss_mb,
    sample_circuits,
    served_sample,
    station_starts,
    stream,
)


async def oneshots(base: str, region_id: str, frames: list[Frame], per_s: float,
                   until: float, tally: Tally, max_in_flight: int = 4) -> None:
    """One-shot requests at `per_s` a second (at most `max_in_flight` at a time: the rest count as backlog)."""
    in_flight: set[asyncio.Task[None]] = set()
    async with httpx.AsyncClient(base_url=base, timeout=120) as client:

        async def one(i: int) -> None:
            telemetry, jpeg = frames[(i * 7) % len(frames)]
            try:
                r = await post_localize(client, region_id, telemetry, jpeg)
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


async def soak(args: argparse.Namespace, served: Served) -> tuple[Tally, float, float]:
    routes = sample_circuits(min(args.streams, 4), args.hz, args.lap_m)
    tally = Tally()
    start = time.monotonic()
    until = start + args.seconds
    url, pid = served.stream_url(), served.process.pid
    tasks = [asyncio.create_task(stream(url, frames, args.hz, until, tally, start))
             for frames, start in station_starts(routes, args.streams)]
    tasks.append(asyncio.create_task(oneshots(served.base, served.region_id, routes[0], args.oneshots_per_s, until,
                                              tally)))
    await asyncio.sleep(min(60.0, args.seconds))
    first_minute = rss_mb(pid)
    print(f"after {min(60.0, args.seconds):.0f} s: RSS {first_minute:.0f} MB, {tally.sent} frames sent", flush=True)
    await asyncio.gather(*tasks)
    return tally, first_minute, rss_mb(pid)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--streams", type=int, default=8)
    parser.add_argument("--hz", type=float, default=10.0)
    parser.add_argument("--seconds", type=float, default=600.0)
    parser.add_argument("--oneshots-per-s", type=float, default=2.0)
    parser.add_argument("--lap-m", type=float, default=3770.0, help="circuit length, metres (600 m radius)")
    parser.add_argument("--port", type=int, default=8799)
    args = parser.parse_args()
    with served_sample(args.port, "soak") as served:
        tally, first, last = asyncio.run(soak(args, served))
        alive = served.process.poll() is None
    return report(args, tally, first, last, alive)


def report(args: argparse.Namespace, tally: Tally, first: float, last: float, alive: bool) -> int:
    errors = sum(tally.errors.values())
    growth = (last - first) / first
    print(f"soak: {args.streams} streams at {args.hz:g} Hz and {args.oneshots_per_s:g} one-shots/s for "
          f"{args.seconds:g} s, on {os.cpu_count()} cores")
    print(f"dropped connections: {tally.dropped}; errors: {errors} {tally.errors or ''}; server alive: {alive}")
    print(f"stream frames: {tally.sent} sent, {tally.answered} answered ({tally.answered / max(1, tally.sent):.1%}), "
          f"{tally.skipped} superseded by a newer frame")
    print(f"stream server latency: p50 {percentile(tally.stream_ms, 50):.0f} ms, "
          f"p95 {percentile(tally.stream_ms, 95):.0f} ms")
    print(f"one-shots: {tally.oneshots} answered, {tally.oneshots_backlogged} not sent (4 in flight); "
          f"p50 {percentile(tally.oneshot_ms, 50):.0f} ms, p95 {percentile(tally.oneshot_ms, 95):.0f} ms")
    print(f"server RSS: {first:.0f} MB after the first minute, {last:.0f} MB at the end ({growth:+.1%})")
    ok = tally.dropped == 0 and errors == 0 and abs(growth) <= 0.10 and alive
    print("targets met" if ok else "TARGETS MISSED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
