"""The hypothesis-bank lock against the earlier lone-fix lock, in one process on the same flights: CPU time per
frame by tracking phase, frames claimed and misleading fixes (off by more than max(50 m, 3 x uncertainty_m)).

Streams recorded flights (vnps-flight/1 directories, e.g. the NAIP ones `vnps eval --full` writes to its cache)
through the engine over the NAIP 2012 map, with their telemetry. A measurement script, not a test.
Usage: python scripts/bench_lock.py MAP.tif FLIGHT_DIR [FLIGHT_DIR ...] [--altitudes 346 693]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np
from profile_stages import sent_telemetry
from rasterio.warp import transform as warp_transform

from app.config import Settings
from app.localize.config import PRESETS, EngineConfig
from app.localize.frame import decode_image
from app.services import open_services
from app.sim.recording import read_flight


def run(map_tif: Path, flights: list[Path], altitudes: tuple[float, float], config: EngineConfig
        ) -> tuple[dict[str, list[float]], int, int, int]:
    """(CPU ms per frame by phase, frames, claimed, misleading) of every flight through one engine."""
    phases: dict[str, list[float]] = {}
    frames = claimed = misleading = 0
    with tempfile.TemporaryDirectory() as tmp, open_services(Settings(data_dir=Path(tmp), auth=False), ort_threads=1,
                                                             engine_config=config) as services:
        params = {"altitude_m_min": altitudes[0], "altitude_m_max": altitudes[1]}
        region, _ = services.ingest_here(map_tif, "bench", params)
        engine = services.engine
        for root in flights:
            flight = read_flight(root)
            session_id, session = engine.open_session(region.id)
            crs = session.cache.get(region.id).crs
            for f in flight.frames:
                telemetry = sent_telemetry(f, True)
                rgb = decode_image(flight.jpeg(f))
                young = session.state == "tracking" and session._track_fixes < config.lock.challenge_fixes
                phase = "young track" if young else session.state
                c0 = time.process_time()
                result = session.process(rgb, telemetry, f.t)
                phases.setdefault(phase, []).append((time.process_time() - c0) * 1e3)
                frames += 1
                fix = result.fix
                if result.state != "tracking" or fix.x is None or fix.y is None:
                    continue
                xs, ys = warp_transform(flight.crs, crs, [f.truth["x"]], [f.truth["y"]])
                error = math.hypot(fix.x - xs[0], fix.y - ys[0])
                claimed += 1
                misleading += error > max(50.0, 3.0 * float(fix.uncertainty_m or 0.0))
            engine.close_session(session_id)
    return phases, frames, claimed, misleading


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("map", type=Path)
    parser.add_argument("flights", type=Path, nargs="+")
    parser.add_argument("--altitudes", type=float, nargs=2, default=(346.0, 693.0))
    args = parser.parse_args()
    totals = {}
    for name in ("ours", "ours -lock"):
        phases, frames, claimed, misleading = run(args.map, args.flights, tuple(args.altitudes), PRESETS[name])
        cpu = sum(sum(v) for v in phases.values())
        totals[name] = cpu / max(frames, 1)
        print(f"{name}: {frames} frames, {claimed} claimed, {misleading} misleading, CPU {totals[name]:.1f} ms/frame")
        for phase, ms in sorted(phases.items()):
            print(f"  {phase:12s} {len(ms):5d} frames  mean {np.mean(ms):6.1f} ms  p50 {np.median(ms):6.1f} ms")
    print(f"CPU per frame, hypothesis bank / lone-fix lock: {totals['ours'] / totals['ours -lock']:.2f}")


if __name__ == "__main__":
    main()
