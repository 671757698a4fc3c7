"""Stream simulated flights through the engine in-process and print RMSE, max and latency per flight.

The quick way to measure the matcher while changing it (the full, API-level comparison with the
baselines is `vnps eval`). Frames come from `--frames-from` (another date of the map, or the map itself).
Usage:
  python scripts/stream_engine.py --map data/naip/m_4709963_se_14_1_20120731.tif \\
      --frames-from data/naip/m_4709963_se_14_1_20200831.tif --altitudes 380 480 --speed 30 --margin 400
  python scripts/stream_engine.py --map turku_mosaic.tif --altitudes 60 120 --speed 10 --margin 60 --no-telemetry
"""

from __future__ import annotations

import argparse
import math
import tempfile
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from app.config import Settings
from app.localize.frame import Telemetry, decode_image
from app.services import open_services
from app.sim.flight import Camera, load_rgb, render_flight
from app.sim.route import RouteSpec, make_route


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--map", type=Path, required=True)
    parser.add_argument("--frames-from", type=Path, help="raster the frames are rendered from (default: the map)")
    parser.add_argument("--altitudes", type=float, nargs=2, default=(60.0, 120.0))
    parser.add_argument("--speed", type=float, default=10.0, help="m/s")
    parser.add_argument("--fps", type=float, default=2.0)
    parser.add_argument("--margin", type=float, default=60.0, help="metres kept from the map edge")
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--no-telemetry", action="store_true", help="send neither heading nor altitude")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp, ExitStack() as stack:
        settings = Settings(data_dir=Path(tmp), auth=False)
        params = {"altitude_m_min": args.altitudes[0], "altitude_m_max": args.altitudes[1]}
        with open_services(settings, ort_threads=2) as services:  # ingestion at two threads
            region, _ = services.ingest_here(args.map, "stream", params)
        services = stack.enter_context(open_services(settings, ort_threads=1))  # the engine at one
        engine = services.engine
        image, transform = load_rgb(args.frames_from or args.map)
        w, h = image.shape[1] * transform.a, image.shape[0] * -transform.e
        m = args.margin
        for seed in args.seeds:
            spec = RouteSpec((transform.c + m, transform.c + w - m), (transform.f - h + m, transform.f - m),
                             length_m=args.frames * args.speed / args.fps, speed_mps=args.speed, fps=args.fps,
                             altitude_m=tuple(args.altitudes), seed=seed)  # type: ignore[arg-type]
            session_id, session = engine.open_session(region.id)
            errors, times, states, methods = [], [], [], []
            for f in render_flight(image, transform, make_route(spec)[: args.frames], Camera(), seed=seed):
                tel = Telemetry(hfov_deg=60.0) if args.no_telemetry else Telemetry(f.altitude_m, f.heading_deg, 60.0)
                res = session.process(decode_image(f.jpeg), tel, f.pose.t)
                times.append(res.fix.timing_ms["total"])
                states.append(res.state[0])
                methods.append({"keypoints": "k", "orientation": "o"}.get(str(res.fix.method), "-"))
                if res.state == "tracking" and res.fix.x is not None:
                    errors.append(math.hypot(res.fix.x - f.pose.x, res.fix.y - f.pose.y))
            engine.close_session(session_id)
            e = np.array(errors)
            rmse = math.sqrt(float(np.mean(e**2))) if len(e) else math.nan
            worst = e.max() if len(e) else math.nan
            print(f"seed {seed}: tracked {len(e)}/{args.frames}  RMSE {rmse:.2f} m  max {worst:.2f} m"
                  f"  p50 {np.median(times):.1f} ms  p95 {np.percentile(times, 95):.1f} ms  states {''.join(states)}"
                  f"  methods {''.join(methods)}")


if __name__ == "__main__":
    main()
