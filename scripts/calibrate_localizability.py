"""Fit the localizability predictor's constants (app/localize/localizability.py) on trainable NAIP dates.

For each pair of NAIP dates (default: map 2014 / frames 2018, seed 1, and map 2016 / frames 2019, seed 3)
ingests the map, renders frames from the other date over a sample of its cells at the region's reference
altitude, runs one-shots through the engine in-process, and fits on the pairs pooled: the logistic model of
"claimed and within 50 m" on the cells' cues (L2-regularised on standardised cues, printed in raw units),
the 95 % error of correct locks in working pixels (times sqrt(isotropy)) and the 95 % quantile of wrong
locks' distances; each pair's fit is also tried on the other (how well the cues carry across dates). Prints
the constants as the `MODEL = ...` line. The validation (scripts/validate_localizability.py) uses another
pair of dates (map 2012, frames 2020).
Usage: python scripts/calibrate_localizability.py [--pairs 20140720:20180716:1 ...] [--cells 150] [--work DIR]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from app.config import REPO_DIR, Settings
from app.eval.localizability import (
    CORRECT_M,
    NO_FIX_ERROR_M,
    CellTrial,
    describe,
    fit_logistic,
    load_trials,
    roc_auc,
    run_trials,
    save_trials,
    spearman,
)
from app.localize.localizability import CellCues, LocalizabilityModel
from app.services import open_services

NAIP = REPO_DIR / "data" / "naip"
ALTITUDES = (380.0, 480.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", nargs="+", default=["20140720:20180716:1", "20160816:20190904:3"],
                        help="MAPDATE:FRAMESDATE:SEED of each pair")
    parser.add_argument("--cells", type=int, default=150)
    parser.add_argument("--frames-per-cell", type=int, default=2)
    parser.add_argument("--work", type=Path, default=None,
                        help="keep the ingested region and the one-shot trials here (reused by a rerun)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="vnps-locmap-") as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        pairs = []
        for pair in args.pairs:
            map_date, frames_date, seed = pair.split(":")
            trials, gsd = collect(work / f"{map_date}-{frames_date}", map_date, frames_date, args.cells,
                                  args.frames_per_cell, int(seed))
            pairs.append((pair, trials))
    for (name, trials), (other, held) in zip(pairs, pairs[1:] + pairs[:1], strict=True):
        if name != other:
            model = fit(trials, gsd)
            p = np.array([model.p_unique(t.cues) for t in held for _ in t.trial.correct])
            y = np.array([c for t in held for c in t.trial.correct])
            print(f"fit on {name}, tried on {other}: AUC {roc_auc(p, y):.3f}")
    report([t for _, trials in pairs for t in trials], gsd)


def collect(
    work: Path, map_date: str, frames_date: str, cells: int, per_cell: int, seed: int,
) -> tuple[list[CellTrial], float]:
    """The trials (cached in `work`) with the cues and predictions of the map's cells, and the map's GSD."""
    map_tif = next(NAIP.glob(f"*_{map_date}.tif"))
    frames_tif = next(NAIP.glob(f"*_{frames_date}.tif"))
    settings = Settings(data_dir=work / "var")
    name = f"naip-{map_date}"
    with open_services(settings) as services:
        region = next((r for r in services.stores.regions.list_regions() if r.name == name and r.state == "ready"),
                      None)
        if region is None:
            region, _ = services.ingest_here(map_tif, name, {"altitude_m_min": ALTITUDES[0],
                                                             "altitude_m_max": ALTITUDES[1]})
        cache = work / f"trials-{map_date}-{frames_date}-c{cells}-f{per_cell}-s{seed}.json"
        if cache.exists():
            trials = load_trials(cache)
        else:
            trials = run_trials(services, region, frames_tif, cells, per_cell, sum(ALTITUDES) / 2,
                                settings.default_hfov_deg, seed)
            save_trials(cache, trials)
        return describe(services, region, trials), float(region.gsd_m or 1.0)


def fit(trials: list[CellTrial], gsd: float) -> LocalizabilityModel:
    """The constants fitted on the trials (each frame one sample with its cell's cues)."""
    x = np.array([features(t.cues) for t in trials for _ in t.trial.errors_m])
    y = np.array([c for t in trials for c in t.trial.correct])
    err = np.array([e for t in trials for e in t.trial.errors_m])
    iso = np.array([t.cues.isotropy for t in trials for _ in t.trial.errors_m])
    mu, sd = x.mean(0), x.std(0) + 1e-12
    ws = fit_logistic((x - mu) / sd, y, l2=1.0)  # standardised, so that one penalty suits every cue
    w = np.concatenate([[ws[0] - float(np.sum(ws[1:] * mu / sd))], ws[1:] / sd])  # back to raw units
    lock_px = float(np.quantile(err[y] * np.sqrt(np.maximum(iso[y], 0.05)) / gsd, 0.95)) if y.any() else 3.0
    wrong = err[(~y) & (err < NO_FIX_ERROR_M) & (err > CORRECT_M)]
    wrong_m = float(np.quantile(wrong, 0.95)) if wrong.size else 2000.0
    return LocalizabilityModel(bias=float(w[0]), w_far=float(w[1]), w_edges=float(w[2]), lock_error_px=lock_px,
                               wrong_lock_m=wrong_m)


def report(trials: list[CellTrial], gsd: float) -> None:
    """Fit on every trial and print the constants with the cues' separate AUCs."""
    model = fit(trials, gsd)
    x = np.array([features(t.cues) for t in trials for _ in t.trial.errors_m])
    y = np.array([c for t in trials for c in t.trial.correct])
    err = np.array([e for t in trials for e in t.trial.errors_m])
    p = np.array([model.p_unique(t.cues) for t in trials for _ in t.trial.errors_m])
    print(f"pooled: {len(trials)} cells, {int(y.sum())} correct locks of {len(y)} frames")
    for name, col in zip(FEATURES, x.T, strict=True):
        print(f"  {name:6s} AUC alone {roc_auc(col, y):.3f}, mean {col.mean():.4f}")
    print(f"in-sample AUC of the fit {roc_auc(p, y):.3f}; Spearman(-p, error) {spearman(-p, err):.3f}")
    print(f"MODEL = LocalizabilityModel(bias={model.bias:.4g}, w_far={model.w_far:.4g}, w_edges={model.w_edges:.4g}, "
          f"lock_error_px={model.lock_error_px:.3g}, wrong_lock_m={model.wrong_lock_m:.0f})")


FEATURES = ("far", "edges")


def features(cues: CellCues) -> list[float]:
    """The model's inputs, as `LocalizabilityModel.p_unique` weighs them."""
    return [cues.d_far, cues.edges]


if __name__ == "__main__":
    main()
