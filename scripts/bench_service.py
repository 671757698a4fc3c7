"""Service benchmark: ingestion cells/s, one-shot and streaming latency per stage, NCC baseline.

Prints figures (and ratios against the NCC baseline run in the same process); it is not a test.
Usage: python scripts/bench_service.py [--frames 40] [--threads 1] [--search-cells 10000,100000,1000000]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

import cv2
import numpy as np

from app.config import REPO_DIR, Settings
from app.localize.frame import Telemetry, decode_image
from app.services import open_services
from app.sim.flight import Camera, load_rgb, render_flight
from app.sim.route import RouteSpec, make_route
from app.store.database import Database
from app.store.ivf import IVF_MIN_CELLS, assign, list_count, probe_count, train_centroids
from app.store.models import VECTOR_DIM, Cell
from app.store.regions import SqliteRegionStore

NAIP = REPO_DIR / "data" / "naip"
MAP = NAIP / "m_4709963_se_14_1_20120731.tif"
FRAMES = NAIP / "m_4709963_se_14_1_20200831.tif"
ALTITUDES = (380.0, 480.0)


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def ingest(settings: Settings) -> tuple[str, float, int]:
    with open_services(settings, ort_threads=2) as services:
        t0 = time.perf_counter()
        region, job = services.ingest_here(MAP, "bench", {"altitude_m_min": ALTITUDES[0], "altitude_m_max": ALTITUDES[1]})
        elapsed = time.perf_counter() - t0
    if job.state != "succeeded":
        raise SystemExit(f"ingestion failed: {job.error}")
    return region.id, elapsed, region.cells


def flight(n: int, seed: int = 3):  # noqa: ANN201
    image, transform = load_rgb(FRAMES)
    w, h = image.shape[1] * transform.a, image.shape[0] * -transform.e
    spec = RouteSpec((transform.c + 400, transform.c + w - 400), (transform.f - h + 400, transform.f - 400),
                     length_m=n * 15.0, speed_mps=30.0, fps=2.0, altitude_m=ALTITUDES, seed=seed)
    return list(render_flight(image, transform, make_route(spec)[:n], Camera(), seed=seed)), transform


def ncc_baseline(frames: list, map_rgb: np.ndarray, transform, gsd: float) -> tuple[list[float], list[float]]:  # noqa: ANN001
    """Gray NCC template matching given heading and altitude, windowed around the last fix."""
    from app.geo.camera import footprint_m
    from app.localize.frame import north_up

    gray_map = cv2.cvtColor(map_rgb, cv2.COLOR_RGB2GRAY)
    inv = ~transform
    errors, times = [], []
    last = None
    for f in frames:
        t0 = time.perf_counter()
        rgb = decode_image(f.jpeg)
        scale = footprint_m(f.altitude_m, 60.0) / rgb.shape[1] / gsd
        tpl = cv2.cvtColor(north_up(rgb, f.heading_deg, scale), cv2.COLOR_RGB2GRAY)
        side = tpl.shape[0]
        if last is None:
            x0 = y0 = 0
            field = gray_map
        else:
            r = 40
            x0, y0 = max(0, int(last[0] - side / 2 - r)), max(0, int(last[1] - side / 2 - r))
            field = gray_map[y0 : int(last[1] + side / 2 + r), x0 : int(last[0] + side / 2 + r)]
        if field.shape[0] < side or field.shape[1] < side:
            field, x0, y0 = gray_map, 0, 0
        res = cv2.matchTemplate(field, tpl, cv2.TM_CCOEFF_NORMED)
        _, _, _, (px, py) = cv2.minMaxLoc(res)
        last = (x0 + px + side / 2, y0 + py + side / 2)
        times.append((time.perf_counter() - t0) * 1e3)
        tx, ty = inv * (f.pose.x, f.pose.y)
        errors.append(math.hypot(last[0] - tx, last[1] - ty) * gsd)
    return errors, times


def search_scaling(sizes: list[int]) -> None:
    """k-NN cost in sqlite-vec as the region grows: exhaustive vs the inverted-file index ingestion builds.

    Vectors are synthetic (a mixture of 2,000 clusters, like map cells that resemble their neighbours);
    recall@10 of the IVF search is measured against the exhaustive search on the same queries.
    """
    rng = np.random.default_rng(0)
    centres = rng.normal(size=(2000, VECTOR_DIM)).astype(np.float32)
    for size in sizes:
        if list_count(size) == 0:
            print(f"  {size:>9,d} cells: below {IVF_MIN_CELLS:,d} cells regions are searched exhaustively (no index)")
            continue
        with tempfile.TemporaryDirectory() as tmp:
            noise = 0.6 * rng.normal(size=(size, VECTOR_DIM))
            vec = (centres[rng.integers(0, len(centres), size)] + noise).astype(np.float32)
            queries = vec[rng.choice(size, 20, replace=False)] + 0.2 * rng.normal(size=(20, VECTOR_DIM)).astype(np.float32)
            results = {}
            for mode in ("exhaustive", "ivf"):
                store = SqliteRegionStore(Database(Path(tmp) / f"{mode}.db", REPO_DIR / "migrations"))
                region = store.create_region("scale", {})
                lists = None
                if mode == "ivf":
                    centroids = train_centroids(vec, list_count(size))
                    lists = assign(vec, centroids)
                    store.save_ivf(region.id, 1, centroids)
                for start in range(0, size, 20000):
                    ids = range(start, min(size, start + 20000))
                    cells = [Cell(0, i // 1000, i % 1000, 0.0, 0.0, 0.0, 0.0) for i in ids]
                    store.write_cells(region.id, 1, cells, vec[start : start + 20000],
                                      None if lists is None else lists[start : start + 20000])
                store.publish_generation(region.id, 1, "")
                times, hits = [], []
                for q in queries:
                    t0 = time.perf_counter()
                    hits.append({n.cell.id for n in store.search(region.id, 1, q, 10)})
                    times.append((time.perf_counter() - t0) * 1e3)
                results[mode] = (pct(times, 50), hits)
                store.db.close()
            pairs = zip(results["ivf"][1], results["exhaustive"][1], strict=True)
            recall = np.mean([len(a & b) / 10 for a, b in pairs])
            print(f"  {size:>9,d} cells: exhaustive k-NN p50 {results['exhaustive'][0]:8.1f} ms   IVF"
                  f" ({list_count(size)} lists, {probe_count(list_count(size))} probed) p50 {results['ivf'][0]:7.1f} ms,"
                  f" recall@10 {recall:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--threads", type=int, default=1, help="onnxruntime threads for localization")
    parser.add_argument("--search-cells", default="100000,1000000", help="sizes for the k-NN scaling run")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp, ExitStack() as stack:
        settings = Settings(data_dir=Path(tmp), auth=False)
        region_id, elapsed, cells = ingest(settings)
        print(f"ingestion: {cells} cells in {elapsed:.1f} s = {cells / elapsed:.1f} cells/s (2 threads, whole job)")
        services = stack.enter_context(open_services(settings, ort_threads=args.threads))
        engine = services.engine
        frames, transform = flight(args.frames)
        engine.localize(region_id, decode_image(frames[0].jpeg), Telemetry())  # warm-up
        for label, with_tel in (("with telemetry", True), ("without telemetry", False)):
            times, errs = [], []
            for f in frames[:20]:
                tel = Telemetry(f.altitude_m, f.heading_deg, 60.0) if with_tel else Telemetry()
                t0 = time.perf_counter()
                fix = engine.localize(region_id, decode_image(f.jpeg), tel)
                times.append((time.perf_counter() - t0) * 1e3)
                errs.append(math.hypot(fix.x - f.pose.x, fix.y - f.pose.y) if fix.x is not None else math.inf)
            within = np.mean(np.array(errs) <= 25.0)
            print(f"one-shot {label}: p50 {pct(times, 50):.1f} ms  p95 {pct(times, 95):.1f} ms  "
                  f"within 25 m {within:.0%} of {len(times)}")
        session_id, session = engine.open_session(region_id)
        stages: dict[str, list[float]] = {}
        totals, errs = [], []
        for f in frames:
            t0 = time.perf_counter()
            rgb = decode_image(f.jpeg)
            decode_ms = (time.perf_counter() - t0) * 1e3
            res = session.process(rgb, Telemetry(altitude_m=f.altitude_m, heading_deg=f.heading_deg, hfov_deg=60.0),
                                  f.pose.t)
            totals.append((time.perf_counter() - t0) * 1e3)
            stages.setdefault("decode", []).append(decode_ms)
            for k, v in res.fix.timing_ms.items():
                stages.setdefault(k, []).append(v)
            if res.state == "tracking" and res.fix.x is not None:
                errs.append(math.hypot(res.fix.x - f.pose.x, res.fix.y - f.pose.y))
        tracked = totals[5:]
        rmse = math.sqrt(np.mean(np.square(errs))) if errs else math.nan
        print(f"stream with telemetry ({args.threads} thread): p50 {pct(tracked, 50):.1f} ms"
              f"  p95 {pct(tracked, 95):.1f} ms per frame; RMSE {rmse:.1f} m over {len(errs)}/{len(frames)} tracked frames")
        print("  stages p50 (ms): " + ", ".join(f"{k} {pct(v, 50):.2f}" for k, v in stages.items()))
        engine.close_session(session_id)
        ctx = engine.cache.get(region_id)
        map_rgb = ctx.rgb(0, 0, ctx.grid.width, ctx.grid.height)
        n_err, n_times = ncc_baseline(frames, map_rgb, ctx.grid.transform, ctx.grid.gsd_m)
        n_rmse = math.sqrt(np.mean(np.square(n_err)))
        print(f"NCC baseline (gray, given heading and altitude): p50 {pct(n_times, 50):.1f} ms  RMSE {n_rmse:.1f} m;"
              f" ours/NCC latency ratio {pct(tracked, 50) / max(pct(n_times, 50), 1e-9):.2f},"
              f" RMSE ratio {rmse / n_rmse:.2f}")
    print("k-NN scaling (sqlite-vec, 128-d):")
    search_scaling([int(s) for s in args.search_cells.split(",")])


if __name__ == "__main__":
    main()
