"""CLI commands of the simulation package: `vnps simulate`, `vnps replay`."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from app.config import Settings


def register(sub: argparse._SubParsersAction) -> None:
    """Add `simulate` and `replay` to the `vnps` parser."""
    p = sub.add_parser(
        "simulate", help="Fly a paper route (R1/R2/R3) over a map and write the flight to a directory.",
        description="Fly a paper route over a map and write DIR/flight.json + DIR/frames/*.jpg "
                    "(format: app/sim/recording.py).\n\nexample:\n  vnps simulate --map data/naip/"
                    "m_4709963_se_14_1_20120731.tif --frames-from data/naip/m_4709963_se_14_1_20200831.tif "
                    "--route R1 --out /tmp/flight_r1",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--map", type=Path, required=True, help="the map GeoTIFF (sets the CRS and the scaling)")
    p.add_argument("--frames-from", type=Path, help="raster the frames are rendered from (default: the map)")
    p.add_argument("--route", default="R1", choices=["R1", "R2", "R3"])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--length-factor", type=float, default=1.0, help="scale the paper route length")
    p.add_argument("--speed", type=float, default=10.0, help="m/s (default 10)")
    p.add_argument("--fps", type=float, default=1.0)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--height", type=int, default=None)
    p.add_argument("--hfov", type=float, default=60.0)
    p.add_argument("--no-altitude", action="store_true", help="withhold altitude telemetry")
    p.add_argument("--no-heading", action="store_true", help="withhold heading telemetry")
    p.add_argument("--attitude", default="gimbal", choices=["gimbal", "tilted", "level"],
                   help="camera roll/pitch model (app/sim/attitude.py): gimbal ~1.5 deg (default), "
                        "tilted 0-20 deg (body-fixed camera), level (nadir)")
    p.add_argument("--no-attitude", action="store_true", help="withhold roll/pitch telemetry")
    p.add_argument("--altitudes", type=float, nargs=2, metavar=("MIN", "MAX"),
                   help="altitude range to scale instead of the paper's 60-120 m")
    p.add_argument("--no-occluders", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_simulate)


    p = sub.add_parser(
        "replay", help="Stream a flight directory to a running server and print each fix's error.",
        description="Stream DIR/flight.json + frames to /v1/stream of a running server (simulated or recorded "
                    "flights).\n\nexample:\n  vnps replay /tmp/flight_r1 --region 1a2b3c4d5e6f --url ws://127.0.0.1:8000 "
                    "--api-key $KEY",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("flight", type=Path)
    p.add_argument("--region", required=True)
    p.add_argument("--url", default="ws://127.0.0.1:8000")
    p.add_argument("--api-key", default=os.environ.get("VNPS_API_KEY"))
    p.add_argument("--no-telemetry", action="store_true", help="send no altitude, heading, roll or pitch")
    p.add_argument("--no-attitude", action="store_true", help="send altitude and heading but not roll/pitch")
    p.set_defaults(func=cmd_replay)


def cmd_simulate(args: argparse.Namespace, settings: Settings) -> int:
    from app.sim.attitude import PRESETS
    from app.sim.flight import Camera, Occluders, TelemetryNoise
    from app.sim.simulate import SimConfig, describe_scaling, simulate

    cam = Camera(width_px=args.width, height_px=args.height, hfov_deg=args.hfov, fps=args.fps,
                 attitude=PRESETS[args.attitude])
    noise = TelemetryNoise(send_altitude=not args.no_altitude, send_heading=not args.no_heading,
                           send_attitude=not args.no_attitude)
    cfg = SimConfig(route=args.route, speed_mps=args.speed, camera=cam, noise=noise,
                    occluders=None if args.no_occluders else Occluders(), length_factor=args.length_factor,
                    seed=args.seed, altitude_m=tuple(args.altitudes) if args.altitudes else None)
    flight = simulate(args.map, args.frames_from or args.map, args.out, cfg)
    print(f"{args.out}/flight.json: {describe_scaling(flight)}")
    return 0


def cmd_replay(args: argparse.Namespace, settings: Settings) -> int:
    from app.sim.recording import read_flight
    from app.sim.replay import replay

    errors = replay(args.url.rstrip("/"), args.region, read_flight(args.flight), not args.no_telemetry, args.api_key,
                    attitude=not args.no_attitude)
    return 0 if errors else 1

