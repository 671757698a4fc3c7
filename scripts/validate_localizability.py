"""Validate the localizability map against one-shots of simulated cross-year frames.

Ingests a map (default the bundled NAIP 2012 image, altitudes 380-480 m: reference altitude 430 m, HFOV 60)
with the shipped predictor, renders frames from another date (default 2020) over a random sample of its
cells (near each centre, random heading, at the reference altitude; heading and altitude telemetry),
localizes each one-shot through the engine in-process, and reports:
- Spearman rank correlation between the stored `predicted_error_m` and the measured per-cell error (median
  over the cell's frames), for the error of what the service claims (a frame without a claimed fix counts
  as 5 km: it gives nothing to fly on) and for the raw position error (claimed or not);
- ROC AUC of `p_unique` for "the one-shot locks correctly" (claimed and within 50 m), per frame.
`--map` / `--frames` take any pair of co-registered GeoTIFFs (e.g. two Turku mosaics). The one-shot trials are
cached in `--cache` (they do not depend on the predictor), the region is ingested afresh every run.
`--dates` names other maps of the region (never the frames' date): the dated-localizability job then measures
the region with them (`POST /v1/regions/{id}/localizability`) before the predictions are read; for same-source
frames (`--frames` is `--map`) the map itself may be given, as an operator whose flights match the map would.
Usage: python scripts/validate_localizability.py [--cells 150] [--frames-per-cell 3] [--seed 2]
       [--dates MAP_2014 MAP_2016 MAP_2018 [--dated-frames 1] [--dated-step 1] [--dated-seed 0]]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from app.config import REPO_DIR, Settings
from app.eval.localizability import describe, load_trials, roc_auc, run_trials, save_trials, spearman
from app.services import open_services
from workers.dated_localizability import queue_dated_localizability

NAIP = REPO_DIR / "data" / "naip"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--map", type=Path, default=NAIP / "m_4709963_se_14_1_20120731.tif")
    parser.add_argument("--frames", type=Path, default=NAIP / "m_4709963_se_14_1_20200831.tif")
    parser.add_argument("--altitudes", type=float, nargs=2, default=(380.0, 480.0))
    parser.add_argument("--cells", type=int, default=150)
    parser.add_argument("--frames-per-cell", type=int, default=3)
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--cache", type=Path, default=None, help="keep the one-shot trials here")
    parser.add_argument("--dates", type=Path, nargs="*", default=[], help="other maps of the region")
    parser.add_argument("--dated-frames", type=int, default=1, help="frames per cell and date")
    parser.add_argument("--dated-step", type=int, default=1, help="measure every STEP-th row and column")
    parser.add_argument("--dated-seed", type=int, default=0, help="seed of the measurement's frames")
    args = parser.parse_args()
    low, high = args.altitudes
    if args.frames.resolve() != args.map.resolve() and args.frames.resolve() in {d.resolve() for d in args.dates}:
        parser.error("the frames' date cannot be one of --dates (only a same-source check measures the map itself)")
    with tempfile.TemporaryDirectory(prefix="vnps-locval-") as tmp:
        settings = Settings(data_dir=Path(tmp) / "var")
        with open_services(settings) as services:
            region, _ = services.ingest_here(args.map, args.map.stem, {"altitude_m_min": low, "altitude_m_max": high})
            if args.dates:
                job = queue_dated_localizability(services.stores, region.id, {
                    "sources": [str(d) for d in args.dates], "frames": args.dated_frames, "step": args.dated_step,
                    "seed": args.dated_seed})
                _, job = services.run_here(job)
                print(f"dated localizability: {job.state} {job.result}", flush=True)
            reference = services.stores.regions.localizability(region.id, limit=0).reference
            cache = (args.cache or Path(tmp)) / (f"trials-{args.map.stem}-{args.frames.stem}-c{args.cells}"
                                                 f"-f{args.frames_per_cell}-s{args.seed}.json")
            cache.parent.mkdir(parents=True, exist_ok=True)
            if cache.exists():
                trials = load_trials(cache)
            else:
                trials = run_trials(services, region, args.frames, args.cells, args.frames_per_cell,
                                    reference.altitude_m, reference.hfov_deg, args.seed)
                save_trials(cache, trials)
            described = describe(services, region, trials)
    predicted = np.array([d.predicted_error_m for d in described])
    claimed_error = np.array([d.trial.claimed_error_m for d in described])
    raw_error = np.array([d.trial.error_m for d in described])
    p = np.array([d.p_unique for d in described for _ in d.trial.correct])
    correct = np.array([c for d in described for c in d.trial.correct])
    print(f"map {args.map.name}, frames {args.frames.name}: {len(described)} cells x {args.frames_per_cell} frames "
          f"at {reference.altitude_m:g} m, HFOV {reference.hfov_deg:g}, model {reference.model}; "
          f"{int(correct.sum())}/{len(correct)} locked "
          f"correctly; predicted_error_m median {np.median(predicted):.0f} m, p_unique mean {p.mean():.2f}")
    print(f"Spearman(predicted_error_m, claimed error per cell) = {spearman(predicted, claimed_error):.3f}")
    print(f"Spearman(predicted_error_m, position error per cell, claimed or not) = {spearman(predicted, raw_error):.3f}")
    print(f"ROC AUC(p_unique, locks correctly) = {roc_auc(p, correct):.3f}")


if __name__ == "__main__":
    main()
