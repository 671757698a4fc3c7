"""CLI command of the evaluation package: `vnps eval`."""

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
    """Add `eval` to the `vnps` parser."""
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
    p.add_argument("--scenarios", help="comma-separated subset of the full scenarios: builders (naip, turku, aero, odm, "
                   "bitemporal, tilt) or single scenario names (naip-cross-year-notel)")
    p.add_argument("--flight", type=Path, action="append", help="evaluate this flight dir (with --map)")
    p.add_argument("--map", type=Path, help="map GeoTIFF of --flight")
    p.add_argument("--methods", help="comma-separated methods (ours, 'ours -sparse', ncc, sift, vo, ae, cnn)")
    p.add_argument("--no-plots", action="store_true")
    p.set_defaults(func=cmd_eval)


def repo_relative(path: Path) -> str:
    """`path` relative to the repository when it lies inside it (reports carry no machine's paths)."""
    resolved = path.resolve()
    return str(resolved.relative_to(REPO_DIR)) if resolved.is_relative_to(REPO_DIR) else str(path)


def resolve_models(settings: Settings, cache: Path) -> tuple[Path, str]:
    """The shipped encoders when present, else a tiny random pair built in the cache (development only)."""
    import json

    from app.eval.tiny_models import build_tiny_models, shipped_models_present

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
        return snap, (f"{repo_relative(settings.model_dir)} (version {version}, created "
                      f"{manifest.get('created_at', '?')}, {trained.get('steps', '?')} training steps, "
                      f"snapshot {snap.name})")
    out = build_tiny_models(cache / "tiny_models")
    print(f"warning: no encoders in {settings.model_dir}; using tiny RANDOM ones from {out} (numbers are "
          "not the shipped service's)", file=sys.stderr)
    return out, f"{out} (tiny random development encoders: NOT the shipped models)"


def cmd_eval(args: argparse.Namespace, settings: Settings) -> int:
    from app.eval.evaluate import Scenario, evaluate
    from app.eval.report import header_for, write_report
    from app.eval.scenarios import quick_scenario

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
        from app.eval.full import full_scenarios

        wanted = args.scenarios.split(",") if args.scenarios else None
        scenarios = full_scenarios(args.data, cache, wanted)
    else:
        scenarios = [quick_scenario(cache)]
    if args.methods:
        methods = tuple(m.strip() for m in args.methods.split(","))
        scenarios = [Scenario(**{**s.__dict__, "methods": methods}) for s in scenarios]
    out = args.out or (REPO_DIR / "docs" / "eval" if args.full else Path(tempfile.mkdtemp(prefix="vnps-eval-")))
    from app.eval.service import snapshot_code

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
