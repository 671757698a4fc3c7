"""What per-region adaptation buys on cross-year NAIP: the 2012 map as the region, frames from 2020.

Ingests the 2012 map with the shipped encoders, measures, runs one adaptation job through the worker
(as `vnps adapt` does; `--force` so the after-figures exist even without a gain), measures again:
- retrieval recall@1/@5 of 2020 frames against the region's 2012 cells (onnxruntime encoders, the
  service's hit rule), on the held-out eastern strip the job never trained on and on the whole map;
- one-shot fixes through the engine (telemetry given, retrieval-only windows verified by dense
  registration: no whole-map fallback, no keypoints), share within 25 m, on the same 2020 places.
The 2020 frames are never seen by the adaptation: it trains on the region's own 2012 map and, with
`--dates`, on other NAIP dates of the scene given to the job as the region's other maps.
Usage: python scripts/adapt_gain.py [--steps 300] [--batch 16] [--places 60] [--threads 2]
       [--dates 20140720 20160816 20180716] [--keep 1.0]
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np
from oneshot_models import ALTITUDES, RETRIEVAL_ONLY, oneshot_errors  # the sibling script: the same places and frames

from app.config import REPO_DIR, Settings
from app.geo.raster import read_onto_grid
from app.localize.context import region_raster
from app.localize.engine import Engine
from app.nn.adapt import RegionImagery, region_validation_set
from app.nn.export import load_weights, onnx_encoder
from app.nn.train import split_x
from app.nn.validate import evaluate
from app.services import open_services
from app.store.models import Region

NAIP = REPO_DIR / "data" / "naip"
MAP, FRAMES = NAIP / "m_4709963_se_14_1_20120731.tif", NAIP / "m_4709963_se_14_1_20200831.tif"


def frames_on_grid(region: Region) -> tuple[RegionImagery, np.ndarray]:
    """The region's working raster and the 2020 map resampled onto the same pixel grid."""
    grid, rgb, valid = region_raster(region)
    other, _ = read_onto_grid(FRAMES, grid.crs, grid.transform, grid.width, grid.height)
    return RegionImagery(rgb, valid, grid.cell_px, grid.stride_px, grid.gsd_m), other


def retrieval(model_dir: Path, img: RegionImagery, other: np.ndarray, val_fraction: float) -> dict[str, dict]:
    """recall@1/@5 and median error of 2020 frames vs 2012 cells, held-out strip and whole map."""
    cfg = load_weights(model_dir).cfg
    frames_enc, cells_enc = onnx_encoder(model_dir / "realtime.onnx", cfg), onnx_encoder(model_dir / "baseline.onnx", cfg)
    _, strip = split_x(img.rgb.shape[1], val_fraction)
    out = {}
    for name, x_range, cells in (("held_out", strip, 800), ("whole_map", (0.0, float(img.rgb.shape[1])), 1200)):
        vs = region_validation_set(img, x_range, cfg.input_size, 300, cells, seed=7, frames_from=[other])
        m = evaluate(vs, frames_enc, cells_enc)
        out[name] = {k: m[k] for k in ("recall_at_1", "recall_at_5", "median_error_m", "cells", "frames")}
    return out


def oneshot(engine: Engine, region_id: str, places: int) -> tuple[float, float]:
    """(share within 25 m, median error m) of one-shot fixes of 2020 frames (seed 11 places)."""
    e = np.array(oneshot_errors(engine, region_id, places, telemetry=True)[0])
    return float(np.mean(e <= 25.0)), float(np.median(e))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--places", type=int, default=60)
    parser.add_argument("--threads", type=int, default=2, help="torch threads of the adaptation job")
    parser.add_argument("--dates", nargs="*", default=[], help="other NAIP dates (YYYYMMDD) for the job")
    parser.add_argument("--keep", type=float, default=0.0, help="the job's pull towards the shipped encoders")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp, ExitStack() as stack:
        settings = Settings(data_dir=Path(tmp), auth=False, train_threads=args.threads)
        services = stack.enter_context(open_services(settings, ort_threads=2, engine_config=RETRIEVAL_ONLY))
        region, _ = services.ingest_here(MAP, "naip-2012", {"altitude_m_min": ALTITUDES[0], "altitude_m_max": ALTITUDES[1]})
        engine = services.engine
        img, other = frames_on_grid(region)
        before = retrieval(settings.model_dir, img, other, 0.2)
        rows = {"before": {**before, "oneshot": oneshot(engine, region.id, args.places)}}
        t0 = time.perf_counter()
        if "20200831" in args.dates:
            raise SystemExit("2020 is the test date: it cannot be given to the adaptation")
        sources = [str(next(NAIP.glob(f"*_{d}.tif"))) for d in args.dates]
        _, job = services.adapt_region(region.id, {"steps": args.steps, "batch": args.batch, "seed": args.seed,
                                                   "val_fraction": 0.2, "force": True, "keep": args.keep,
                                                   "sources": sources})
        region, job = services.run_here(job)
        elapsed = time.perf_counter() - t0
        assert job.state == "succeeded" and job.result is not None, job.error
        adapted = Path(str(region.model_dir))
        rows["after"] = {**retrieval(adapted, img, other, 0.2), "oneshot": oneshot(engine, region.id, args.places)}
    res = job.result
    print(f"adaptation job: {args.steps} steps x batch {args.batch}, dates {args.dates or 'none'}, keep {args.keep}, "
          f"{elapsed:.0f} s, best step {res['best_step']}; its own held-out figure recall@1 "
          f"{res['before']['recall_at_1']:.3f} -> {res['after']['recall_at_1']:.3f}")
    print(f"{'cross-year (2012 map, 2020 frames)':44s} {'before':>8s} {'after':>8s} {'after/before':>12s}")
    for area in ("held_out", "whole_map"):
        for k in ("recall_at_1", "recall_at_5", "median_error_m"):
            b, a = rows["before"][area][k], rows["after"][area][k]
            print(f"{area + ' ' + k:44s} {b:8.3f} {a:8.3f} {a / b if b else math.nan:12.2f}")
    (b25, bmed), (a25, amed) = rows["before"]["oneshot"], rows["after"]["oneshot"]
    label = f"one-shot within 25 m ({args.places} places)"
    print(f"{label:44s} {b25:8.0%} {a25:8.0%} {a25 / b25 if b25 else math.nan:12.2f}")
    print(f"{'one-shot median error m':44s} {bmed:8.1f} {amed:8.1f} {amed / bmed if bmed else math.nan:12.2f}")
    print(json.dumps({"job_result": {k: v for k, v in res.items() if k != "history"}, **rows}))


if __name__ == "__main__":
    main()
