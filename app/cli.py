"""The `vnps` command line."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from app.config import Settings
from app.errors import VNPSError

if TYPE_CHECKING:  # the commands import the heavy parts only when they run
    from app.services import Services
    from app.store.models import Job

T = TypeVar("T")

Command = Callable[[argparse.Namespace, Settings], int]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vnps", description="Visual navigation and positioning for drones without GPS.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Configuration comes from VNPS_* environment variables (see the README).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name: str, helptext: str, example: str, func: Command) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=helptext, description=f"{helptext}\n\nexample:\n  {example}",
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        p.set_defaults(func=func)
        return p

    p = add("serve", "Run the API server (and one ingestion worker unless --no-worker).",
            "vnps serve --host 127.0.0.1 --port 8000", cmd_serve)
    p.add_argument("--host")
    p.add_argument("--port", type=int)
    p.add_argument("--no-worker", action="store_true", help="do not run a worker in the server process")

    p = add("worker", "Run an ingestion worker against the database.", "vnps worker", cmd_worker)
    p.add_argument("--once", action="store_true", help="run queued jobs, then exit")

    p = add("ingest", "Add a region from a GeoTIFF and ingest it here, with a progress bar.",
            "vnps ingest data/naip/m_4709963_se_14_1_20120731.tif --name naip-2012", cmd_ingest)
    p.add_argument("file", type=Path)
    p.add_argument("--name", required=True)
    for flag in ("gsd-m", "cell-size-m", "stride-m", "altitude-m-min", "altitude-m-max"):
        p.add_argument(f"--{flag}", type=float)
    p.add_argument("--ground-elevation-m", type=float, help="ground above mean sea level (fixes get altitude_msl_m)")
    p.add_argument("--map-accuracy-m", type=float,
                   help="the map's georeferencing error, 95 %% radius in metres (part of every fix's uncertainty)")

    p = add("adapt", "Fine-tune the encoders on a region's own map and switch the region to them if they do better.",
            "vnps adapt 1a2b3c4d5e6f --steps 300 --date older_map.tif", cmd_adapt)
    p.add_argument("region_id")
    p.add_argument("--steps", type=int, default=300, help="optimisation steps (default 300)")
    p.add_argument("--batch", type=int, default=16, help="anchors per step (default 16)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--lr", type=float, default=3e-4, help="peak learning rate (default 3e-4)")
    p.add_argument("--val-fraction", type=float, default=0.2, help="eastern share held out (default 0.2)")
    p.add_argument("--date", dest="dates", action="append", type=Path, default=[], metavar="MAP.tif",
                   help="another map (date) of the region to learn from; repeatable")
    p.add_argument("--keep", type=float, default=0.0, help="pull towards the current encoders (default 0)")
    p.add_argument("--force", action="store_true", help="switch even when validation does not improve")
    p.add_argument("--queue", action="store_true", help="only queue the job for a running `vnps worker`")

    p = add("localizability", "Measure a region's localizability map with other maps (dates) of it.",
            "vnps localizability 1a2b3c4d5e6f --date map_2016.tif --date map_2018.tif", cmd_localizability)
    p.add_argument("region_id")
    p.add_argument("--date", dest="dates", action="append", type=Path, default=[], metavar="MAP.tif", required=True,
                   help="another map (date) of the region; repeatable")
    p.add_argument("--frames", type=int, default=1, help="frames per cell and date (default 1)")
    p.add_argument("--step", type=int, default=1, help="measure every STEP-th row and column of cells, 1-3 (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--queue", action="store_true", help="only queue the job for a running `vnps worker`")

    p = add("localize", "One-shot fix of an image in a region, or in every ready one (prints JSON).",
            "vnps localize frame.jpg --region 1a2b3c4d5e6f --altitude-m 120 --heading-deg 35", cmd_localize)
    p.add_argument("image", type=Path)
    p.add_argument("--region", help="the region (default: search every ready region, at most "
                                    "VNPS_MAX_SEARCH_REGIONS; the fix's region_id says which)")
    for flag in ("altitude-m", "heading-deg", "hfov-deg"):
        p.add_argument(f"--{flag}", type=float)
    p.add_argument("--roll-deg", type=float, help="camera roll away from nadir (README, \"Camera attitude\")")
    p.add_argument("--pitch-deg", type=float, help="camera pitch away from nadir (README, \"Camera attitude\")")

    p = add("regions", "List regions, or remove one.", "vnps regions list | vnps regions rm 1a2b3c4d5e6f",
            cmd_regions)
    p.add_argument("action", choices=["list", "rm"], nargs="?", default="list")
    p.add_argument("region_id", nargs="?")

    p = add("keys", "Create, list or revoke API keys.", "vnps keys create --role station --name gs-1", cmd_keys)
    p.add_argument("action", choices=["create", "list", "revoke"])
    p.add_argument("key_id", nargs="?", help="for revoke")
    p.add_argument("--role", choices=["operator", "station"])
    p.add_argument("--name", default="")

    p = add("config", "Show every engine setting with its default (or a named preset's value).",
            "vnps config --preset 'ours -filter' --format markdown", cmd_config)
    p.add_argument("--preset", default="ours", help="a named configuration (default: ours, the shipped one)")
    p.add_argument("--format", choices=["text", "markdown", "json"], default="text")

    from app.demo import add_demo_arguments, cmd_demo

    add_demo_arguments(add("demo", "Start the server with the sample region and fly a simulated flight over it.",
                           "vnps demo --frames 60", cmd_demo))

    from app.bridge.command import EXAMPLE, HELP, cmd_bridge, configure

    configure(add("bridge", HELP, EXAMPLE, cmd_bridge))
    _register_optional(sub)
    return parser


def _register_optional(sub: argparse._SubParsersAction) -> None:
    """Commands from optional parts (training needs torch; simulation and evaluation)."""
    try:
        from app.nn.commands import register as register_nn
    except ImportError:  # torch not installed: train/export unavailable
        pass
    else:
        register_nn(sub)
    try:
        from app.eval.commands import register as register_eval
        from app.sim.commands import register as register_sim
    except ImportError:
        return
    register_sim(sub)
    register_eval(sub)

def cmd_serve(args: argparse.Namespace, settings: Settings) -> int:
    from app.runtime.allocator import start_on_jemalloc

    start_on_jemalloc(settings.allocator, args.argv)  # returns on the allocator to serve with
    import uvicorn

    from app.api.app import create_app, server_options
    from app.api.logs import log_config

    updates = {k: v for k, v in (("host", args.host), ("port", args.port)) if v is not None}
    if args.no_worker:
        updates["run_worker"] = False
    settings = Settings(**{**settings.model_dump(), **updates})
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level="info",
                log_config=log_config(settings), **server_options(settings))
    return 0


def cmd_worker(args: argparse.Namespace, settings: Settings) -> int:
    from app.services import open_services

    with open_services(settings, run_worker=True) as services:
        worker = services.worker
        assert worker is not None
        if args.once:
            while (job := worker.run_once()) is not None:
                print(f"job {job.id}: {job.state}" + (f" ({job.error})" if job.error else ""))
            return 0
        try:
            worker.run_forever()
        except KeyboardInterrupt:
            worker.stop_event.set()
    return 0


def cmd_ingest(args: argparse.Namespace, settings: Settings) -> int:
    from app.services import open_services

    params = {k: getattr(args, k) for k in ("gsd_m", "cell_size_m", "stride_m", "altitude_m_min", "altitude_m_max",
                                            "ground_elevation_m", "map_accuracy_m")}
    params = {k: v for k, v in params.items() if v is not None}
    with open_services(settings) as services:
        bar, show = _job_bar(f"ingest {args.name}")
        region, job = services.ingest_here(args.file.resolve(), args.name, params, on_progress=show)
        bar.close()
    print(json.dumps({"region": region.id, "state": region.state, "cells": region.cells, "error": job.error}))
    return 0 if job.state == "succeeded" else 1


def _job_bar(desc: str) -> tuple[Any, Callable[[object, float, str], None]]:
    """A percent progress bar and the worker's `on_progress` callback that moves it."""
    from tqdm import tqdm

    bar = tqdm(total=100, desc=desc, unit="%", bar_format="{l_bar}{bar}| {n:.0f}% {postfix}")

    def show(job: object, fraction: float, message: str) -> None:
        bar.n = round(fraction * 100, 1)
        bar.set_postfix_str(message)

    return bar, show


def _request(model: type[T], **fields: Any) -> T:
    """A request model built from CLI flags; its first validation error as a VNPSError (exit 2)."""
    from pydantic import ValidationError

    try:
        return model(**fields)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise VNPSError(f"{first['loc'][0]}: {first['msg']}") from exc


def _run_job(services: Services, job: Job, label: str, queue: bool, hide: tuple[str, ...] = ()) -> int:
    """Print a queued job (`queue`), or run it here with a progress bar and print how it ended."""
    if queue:
        print(json.dumps({"job": job.id, "state": job.state}))
        return 0
    bar, show = _job_bar(label)
    region, job = services.run_here(job, on_progress=show)
    bar.close()
    result = {k: v for k, v in (job.result or {}).items() if k not in hide}
    print(json.dumps({"region": region.id, "job": job.id, "state": job.state, "error": job.error, **result}))
    return 0 if job.state == "succeeded" else 1


def cmd_adapt(args: argparse.Namespace, settings: Settings) -> int:
    from app.api.schemas import AdaptRequest
    from app.services import open_services
    from workers.adapt import TORCH_MISSING
    from workers.runner import available_kinds

    request = _request(AdaptRequest, steps=args.steps, batch=args.batch, seed=args.seed, lr=args.lr,
                       val_fraction=args.val_fraction, force=args.force, keep=args.keep,
                       sources=[str(p.resolve()) for p in args.dates])
    if not args.queue and "adapt" not in available_kinds():
        raise VNPSError(f"{TORCH_MISSING} (or give --queue for a worker that has it)")
    with open_services(settings) as services:
        _, job = services.adapt_region(args.region_id, request.model_dump())
        return _run_job(services, job, f"adapt {args.region_id}", args.queue, hide=("history",))


def cmd_localizability(args: argparse.Namespace, settings: Settings) -> int:
    from app.api.localizability_schemas import MeasureRequest
    from app.services import open_services

    request = _request(MeasureRequest, sources=[str(p.resolve()) for p in args.dates], frames=args.frames,
                       step=args.step, seed=args.seed)
    with open_services(settings) as services:
        _, job = services.measure_localizability(args.region_id, request.model_dump())
        return _run_job(services, job, f"localizability {args.region_id}", args.queue)


def cmd_localize(args: argparse.Namespace, settings: Settings) -> int:
    from app.localize.frame import Telemetry, decode_image
    from app.services import open_services

    telemetry = Telemetry(altitude_m=args.altitude_m, heading_deg=args.heading_deg, hfov_deg=args.hfov_deg,
                          roll_deg=args.roll_deg, pitch_deg=args.pitch_deg,
                          ).validate(default_hfov_deg=settings.default_hfov_deg)  # exit 2 before any work
    with open_services(settings, ort_threads=1) as services:
        fix = services.engine.localize(args.region, decode_image(args.image.read_bytes()), telemetry)
    print(json.dumps(fix.to_dict(), indent=2))
    return 0 if fix.status == "ok" else 1


def cmd_regions(args: argparse.Namespace, settings: Settings) -> int:
    from app.services import open_services

    with open_services(settings) as services:
        if args.action == "rm":
            if not args.region_id:
                raise VNPSError("give the region id to remove")
            services.delete_region(args.region_id)
            print(f"removed {args.region_id}")
            return 0
        for r in services.stores.regions.list_regions():
            print(f"{r.id}  {r.state:9}  {r.cells:7d} cells  {r.gsd_m or 0:6.2f} m/px  {r.name}")
    return 0


def cmd_keys(args: argparse.Namespace, settings: Settings) -> int:
    from app.services import open_services

    with open_services(settings) as services:
        keys = services.stores.keys
        if args.action == "create":
            if args.role is None:
                raise VNPSError("--role operator|station is required")
            key, secret = keys.create_key(args.name or args.role, args.role)
            print(f"key {key.id} ({key.role}); the secret is shown once:\n{secret}")
        elif args.action == "list":
            for k in keys.list_keys():
                print(f"{k.id}  {k.role:8}  {k.created_at}  {'revoked' if k.revoked_at else 'active'}  {k.name}")
        else:
            keys.revoke_key(args.key_id or "")
            print(f"revoked {args.key_id}")
    return 0


def cmd_config(args: argparse.Namespace, settings: Settings) -> int:
    from app.localize.config import PRESETS, config_markdown, config_rows

    if args.preset not in PRESETS:
        raise VNPSError(f"unknown preset {args.preset!r}; choose from {', '.join(PRESETS)}")
    config = PRESETS[args.preset]
    if args.format == "markdown":
        print(config_markdown(config), end="")
    elif args.format == "json":
        print(json.dumps({path: {"type": kind, "value": value, "doc": doc}
                          for path, kind, value, doc in config_rows(config)}, indent=2))
    else:
        rows = config_rows(config)
        width = max(len(path) for path, *_ in rows)
        for path, _, value, doc in rows:
            print(f"{path:<{width}}  {value:<14}  {doc}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `vnps` console script."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)
    args = _parser().parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # a command that starts itself again passes them on
    try:
        return int(args.func(args, Settings()))
    except VNPSError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
