"""One-shot accuracy of encoder pairs on cross-year NAIP (map 2012, frames 2020), model against model.

By default dense registration only verifies the windows that retrieval proposes (no whole-map fallback,
no keypoints), so the figure measures what the encoders contribute.
Usage: python scripts/oneshot_models.py MODEL_DIR [MODEL_DIR ...] [--places 60] [--no-telemetry] [--fallback]
"""

from __future__ import annotations

import argparse
import math
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import rasterio

from app.config import REPO_DIR, Settings
from app.localize.config import DEFAULT
from app.localize.engine import Engine
from app.localize.frame import Telemetry
from app.services import open_services
from app.sim.render import perturb_photometric, render_view

NAIP = REPO_DIR / "data" / "naip"
ALTITUDES = (380.0, 480.0)
# dense registration verifies only what retrieval proposes: no whole-map fallback, no keypoints
RETRIEVAL_ONLY = replace(DEFAULT, oneshot=replace(DEFAULT.oneshot, global_fallback=False, keypoints=False))


def oneshot_errors(engine: Engine, region_id: str, places: int, telemetry: bool) -> tuple[list[float], list[float]]:
    """Errors (m, inf for no fix) and latencies (ms) of one-shot fixes of 2020 frames at `places`
    random places (seed 11) over the 2012 region."""
    with rasterio.open(NAIP / "m_4709963_se_14_1_20200831.tif") as ds:
        img, transform = ds.read([1, 2, 3]).transpose(1, 2, 0), ds.transform
    rng = np.random.default_rng(11)
    errors, times = [], []
    for _ in range(places):
        cx, cy = rng.uniform(60, img.shape[1] - 60), rng.uniform(60, img.shape[0] - 60)
        heading, alt = rng.uniform(0, 360), rng.uniform(*ALTITUDES)
        ratio = 2 * alt * math.tan(math.radians(30)) / 256 / abs(transform.a)
        frame = perturb_photometric(render_view(img, (cx - 0.5, cy - 0.5), heading, ratio, 256, rng=rng), rng, 0.4)
        tel = (Telemetry(alt * (1 + rng.normal(0, 0.03)), heading + rng.normal(0, 2), 60.0) if telemetry
               else Telemetry(hfov_deg=60.0))
        fix = engine.localize(region_id, frame, tel)
        tx, ty = transform * (cx, cy)
        ok = fix.x is not None and fix.status != "no_match"
        errors.append(math.hypot(fix.x - tx, fix.y - ty) if ok else math.inf)  # type: ignore[operator]
        times.append(fix.timing_ms["total"])
    return errors, times


def evaluate(model_dir: Path, places: int, telemetry: bool, fallback: bool) -> tuple[float, float, float]:
    """(share within 25 m, median error m, p50 ms) over `places` random places (seed 11)."""
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(data_dir=Path(tmp), model_dir=model_dir, auth=False)
        params = {"altitude_m_min": ALTITUDES[0], "altitude_m_max": ALTITUDES[1]}
        with open_services(settings, ort_threads=2) as services:  # ingestion at two threads
            region, _ = services.ingest_here(NAIP / "m_4709963_se_14_1_20120731.tif", "naip", params)
        config = DEFAULT if fallback else RETRIEVAL_ONLY
        with open_services(settings, ort_threads=1, engine_config=config) as services:  # localization at one
            errors, times = oneshot_errors(services.engine, region.id, places, telemetry)
    e = np.array(errors)
    return float(np.mean(e <= 25.0)), float(np.median(e)), float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("models", nargs="+", type=Path)
    parser.add_argument("--places", type=int, default=60)
    parser.add_argument("--no-telemetry", action="store_true")
    parser.add_argument("--fallback", action="store_true", help="keep the whole-map fallback and keypoints")
    args = parser.parse_args()
    for model in args.models:
        share, median, p50 = evaluate(model, args.places, not args.no_telemetry, args.fallback)
        print(f"{model}: {share:.0%} within 25 m, median error {median:.1f} m, p50 {p50:.0f} ms")


if __name__ == "__main__":
    main()
