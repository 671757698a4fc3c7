"""The stream benchmark's circuits through one session each, in this process, scored against their truth.

Renders `app.eval.streamload.circuit_flights` (the closed circuits `scripts/bench_streams.py` sends: sample
region, 2020 frames over the 2012 map, altitude and heading telemetry), ingests the sample map into a
temporary data directory and streams every `--every`-th frame of each lap through `StreamSession.process`:
every 1st is a 10 Hz stream that is answered in full, every 3rd what an overloaded server answers of one.
Prints per circuit: frames, the first lock, how often a track unlocked (tracking -> initializing or lost),
tracked frames, and over the claimed (tracking) frames the RMSE, the largest error, `misleading` (error above
max(50 m, 3 x uncertainty_m)) and `coverage` (error within uncertainty_m), the CPU per frame, and the frames in
each state with the engine's mean time on them (`timing_ms.total`).
A measurement script, not a test.

Usage: python scripts/stream_circuits.py [--circuits 4] [--every 3] [--laps 1] [--lap-m 3770]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from app.config import Settings  # noqa: E402
from app.eval.metrics import compute_metrics  # noqa: E402
from app.eval.streamload import SAMPLE_ALTITUDES, SAMPLE_MAP, circuit_flights  # noqa: E402
from app.localize.frame import Telemetry, decode_image  # noqa: E402
from app.services import Services, open_services  # noqa: E402
from app.sim.flight import SimFrame  # noqa: E402


def score(states: list[str], errors: list[float], radii: list[float | None]) -> str:
    """One circuit's line: locks, unlocks, and the eval's figures (`app.eval.metrics`) over the claimed frames
    (per frame: the error, NaN where nothing is claimed, and the stated radius)."""
    first = states.index("tracking") if "tracking" in states else None
    unlocks = sum(a == "tracking" and b != "tracking" for a, b in zip(states, states[1:], strict=False))
    line = f"first lock {first}, unlocks {unlocks}, tracked {states.count('tracking')} of {len(states)}"
    m = compute_metrics(errors, uncertainty_m=radii)
    if not m.fixes:
        return line
    misleading = round((m.misleading or 0.0) * m.frames)
    return (f"{line}; RMSE {m.rmse_m:.2f} m, max {m.max_m:.1f} m, misleading {misleading}, "
            f"coverage {m.coverage:.3f}")


def run(frames: list[SimFrame], every: int, laps: int, services: Services, region_id: str) -> str:
    """Stream every `every`-th frame of `laps` laps through a new session; its line."""
    engine = services.engine
    session_id, session = engine.open_session(region_id)
    states: list[str] = []
    errors: list[float] = []  # NaN: no claimed position
    radii: list[float | None] = []
    engine_ms: dict[str, list[float]] = {}
    lap_s = len(frames) * (frames[1].pose.t - frames[0].pose.t)
    c0 = time.process_time()
    try:
        for i in range(0, len(frames) * laps, every):
            f = frames[i % len(frames)]
            t = f.pose.t + (i // len(frames)) * lap_s
            result = session.process(decode_image(f.jpeg), Telemetry(f.altitude_m, f.heading_deg, 60.0), t)
            states.append(result.state)
            fix = result.fix
            engine_ms.setdefault(result.state, []).append(fix.timing_ms.get("total", 0.0))
            if result.state == "tracking" and fix.x is not None and fix.y is not None:
                errors.append(math.hypot(fix.x - f.pose.x, fix.y - f.pose.y))
            else:
                errors.append(math.nan)  # nothing claimed
            radii.append(fix.uncertainty_m)
    finally:
        engine.close_session(session_id)
    cpu = (time.process_time() - c0) * 1e3 / max(1, len(states))
    per_state = ", ".join(f"{state} {len(ms)} x {sum(ms) / len(ms):.1f} ms" for state, ms in sorted(engine_ms.items()))
    return f"{score(states, errors, radii)}; CPU {cpu:.1f} ms per frame; {per_state}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--circuits", type=int, default=4)
    parser.add_argument("--every", type=int, default=3, help="stream every n-th frame of the 10 Hz lap")
    parser.add_argument("--laps", type=int, default=1)
    parser.add_argument("--lap-m", type=float, default=3770.0, help="circuit length, metres (600 m radius)")
    args = parser.parse_args()
    laps = circuit_flights(args.circuits, 10.0, args.lap_m)
    print(f"{args.circuits} circuits of {len(laps[0])} frames at 10 Hz, 1 frame in {args.every} streamed, "
          f"{args.laps} lap(s)")
    with tempfile.TemporaryDirectory() as tmp, open_services(Settings(data_dir=Path(tmp), auth=False),
                                                             ort_threads=1) as services:
        region, _ = services.ingest_here(SAMPLE_MAP, "sample", {"altitude_m_min": SAMPLE_ALTITUDES[0],
                                                                "altitude_m_max": SAMPLE_ALTITUDES[1]})
        for i, frames in enumerate(laps):
            print(f"circuit {i}: {run(frames, args.every, args.laps, services, region.id)}", flush=True)


if __name__ == "__main__":
    main()
