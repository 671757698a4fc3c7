"""CLI commands of the simulation package: `vnps simulate`, `vnps eval`."""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from app.config import REPO_DIR, Settings

DEFAULT_DATA = REPO_DIR.parent / "shared" / "data"
DEFAULT_CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "vnps-eval"


def register(sub: argparse._SubParsersAction) -> None:
    """Add `simulate` and `eval` to the `vnps` parser."""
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
    p.add_argument("--no-occluders", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser(
        "eval", help="Stream flights through the service and the baselines; write a report.",
        description="Stream flights through the real service API and each baseline; write report.md, "
                    "report.json and PNG plots.\n\nexamples:\n  vnps eval --quick --out /tmp/vnps-quick\n"
                    "  vnps eval --full --data ../shared/data --out docs/eval",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="short route on a bundled NAIP crop (< 2 min)")
    mode.add_argument("--full", action="store_true", help="every scenario (needs --data)")
    p.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the shared data dir")
    p.add_argument("--out", type=Path, help="report directory (default: docs/eval for --full, a tmp dir else)")
    p.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="mosaics, crops and flights (not the repo)")
    p.add_argument("--scenarios", help="comma-separated subset of the full scenarios")
    p.add_argument("--flight", type=Path, action="append", help="evaluate this flight dir (with --map)")
    p.add_argument("--map", type=Path, help="map GeoTIFF of --flight")
    p.add_argument("--methods", help="comma-separated methods (ours, 'ours -sparse', ncc, sift, vo, ae, cnn)")
    p.add_argument("--no-plots", action="store_true")
    p.set_defaults(func=cmd_eval)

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
    p.add_argument("--no-telemetry", action="store_true", help="send neither altitude nor heading")
    p.set_defaults(func=cmd_replay)


def cmd_simulate(args: argparse.Namespace, settings: Settings) -> int:
    from app.sim.flight import Camera, Occluders, TelemetryNoise
    from app.sim.simulate import SimConfig, describe_scaling, simulate

    cam = Camera(width_px=args.width, height_px=args.height, hfov_deg=args.hfov, fps=args.fps)
    noise = TelemetryNoise(send_altitude=not args.no_altitude, send_heading=not args.no_heading)
    cfg = SimConfig(route=args.route, speed_mps=args.speed, camera=cam, noise=noise,
                    occluders=None if args.no_occluders else Occluders(), length_factor=args.length_factor,
                    seed=args.seed)
    flight = simulate(args.map, args.frames_from or args.map, args.out, cfg)
    print(f"{args.out}/flight.json: {describe_scaling(flight)}")
    return 0


def cmd_replay(args: argparse.Namespace, settings: Settings) -> int:
    from app.sim.recording import read_flight
    from app.sim.replay import replay

    errors = replay(args.url.rstrip("/"), args.region, read_flight(args.flight), not args.no_telemetry, args.api_key)
    return 0 if errors else 1


def resolve_models(settings: Settings, cache: Path) -> tuple[Path, str]:
    """The shipped encoders when present, else a tiny random pair built in the cache (development only)."""
    import json

    from app.sim.tiny_models import build_tiny_models, shipped_models_present

    if shipped_models_present(settings.model_dir):
        # a snapshot: the models may be re-exported while a long eval runs (every server must load the same ones)
        raw = (settings.model_dir / "manifest.json").read_bytes()
        manifest = json.loads(raw)
        version = str(manifest.get("version", "unknown"))
        digest = hashlib.sha1(raw).hexdigest()[:10]  # versions repeat across training runs: key by content
        snap = cache / "models" / f"{version}-{digest}"
        if not (snap / "manifest.json").exists():
            shutil.rmtree(snap, ignore_errors=True)
            shutil.copytree(settings.model_dir, snap)
        trained = manifest.get("training", {})
        return snap, (f"{settings.model_dir} (version {version}, created {manifest.get('created_at', '?')}, "
                      f"{trained.get('steps', '?')} training steps, snapshot {snap})")
    out = build_tiny_models(cache / "tiny_models")
    print(f"warning: no encoders in {settings.model_dir}; using tiny RANDOM ones from {out} (numbers are "
          "not the shipped service's)", file=sys.stderr)
    return out, f"{out} (tiny random development encoders: NOT the shipped models)"


def cmd_eval(args: argparse.Namespace, settings: Settings) -> int:
    from app.sim.evaluate import Scenario, evaluate
    from app.sim.report import header_for, write_report
    from app.sim.scenarios import quick_scenario

    t0 = time.perf_counter()
    cache: Path = args.cache
    cache.mkdir(parents=True, exist_ok=True)
    model_dir, models = resolve_models(settings, cache)
    if args.flight:
        if args.map is None:
            print("error: --flight needs --map", file=sys.stderr)
            return 2
        scenarios = [Scenario("custom", args.map, (settings.default_altitude_min_m, settings.default_altitude_max_m),
                              list(args.flight))]
    elif args.full:
        from app.sim.full import full_scenarios

        wanted = args.scenarios.split(",") if args.scenarios else None
        scenarios = full_scenarios(args.data, cache, wanted)
    else:
        scenarios = [quick_scenario(cache)]
    if args.methods:
        methods = tuple(m.strip() for m in args.methods.split(","))
        scenarios = [Scenario(**{**s.__dict__, "methods": methods}) for s in scenarios]
    out = args.out or (REPO_DIR / "docs" / "eval" if args.full else Path(tempfile.mkdtemp(prefix="vnps-eval-")))
    from app.sim.service import snapshot_code

    work = Path(tempfile.mkdtemp(prefix="vnps-eval-db-"))
    code_dir, code = snapshot_code(work / "code")
    try:
        records = evaluate(scenarios, work / "db", model_dir, code_dir=code_dir)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    header = header_for(_command_line(args), models, not args.full)
    header["code"] = f"service code {code} (one snapshot for every server of this run)"
    header["runtime_s"] = time.perf_counter() - t0
    write_report(out, records, scenarios, header, plots=not args.no_plots)
    print(f"report: {out}/report.md ({header['runtime_s']:.0f} s)")
    return 0


def _command_line(args: argparse.Namespace) -> str:
    """The eval command as typed (rebuilt from the parsed arguments, so it is right under pytest too)."""
    parts = ["vnps eval", "--full" if args.full else ("" if args.flight else "--quick")]
    if args.full:
        parts.append(f"--data {args.data}")
    for name in ("scenarios", "methods", "map"):
        if getattr(args, name):
            parts.append(f"--{name} '{getattr(args, name)}'")
    parts += [f"--flight {f}" for f in args.flight or []]
    if args.out:
        parts.append(f"--out {args.out}")
    return " ".join(p for p in parts if p)
