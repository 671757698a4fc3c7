"""Confidence calibration: of fixes with confidence >= c, the share whose error is within uncertainty_m.

Streams simulated flights over the bundled NAIP (map 2012, frames 2020) through the engine, and,
when given `--turku MOSAIC.tif`, over a same-source high-resolution map. Prints a table per dataset;
it is a measurement script, not a test.
Usage: python scripts/calibration.py [--flights 3] [--frames 40] [--turku /path/to/turku_mosaic.tif]
"""

from __future__ import annotations

import argparse
import math
import tempfile
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from app.config import REPO_DIR, Settings
from app.localize.frame import Telemetry, decode_image
from app.services import open_services
from app.sim.flight import Camera, load_rgb, render_flight
from app.sim.route import RouteSpec, make_route

NAIP = REPO_DIR / "data" / "naip"


def collect(map_tif: Path, frames_tif: Path, altitudes: tuple[float, float], speed: float, margin: float,
            flights: int, frames: int) -> list[tuple[float, float, float]]:
    """(confidence, uncertainty_m, error_m) of every fix of every flight."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp, ExitStack() as stack:
        settings = Settings(data_dir=Path(tmp), auth=False)
        services = stack.enter_context(open_services(settings, ort_threads=1))
        params = {"altitude_m_min": altitudes[0], "altitude_m_max": altitudes[1]}
        region, _ = services.ingest_here(map_tif, "calibration", params)
        engine = services.engine
        image, transform = load_rgb(frames_tif)
        w, h = image.shape[1] * transform.a, image.shape[0] * -transform.e
        for seed in range(flights):
            spec = RouteSpec((transform.c + margin, transform.c + w - margin),
                             (transform.f - h + margin, transform.f - margin), length_m=frames * speed / 2,
                             speed_mps=speed, fps=2.0, altitude_m=altitudes, seed=seed)
            session_id, session = engine.open_session(region.id)
            for f in render_flight(image, transform, make_route(spec)[:frames], Camera(), seed=seed):
                res = session.process(decode_image(f.jpeg), Telemetry(f.altitude_m, f.heading_deg, 60.0), f.pose.t)
                fix = res.fix
                if fix.x is not None and fix.uncertainty_m is not None:
                    rows.append((fix.confidence, fix.uncertainty_m, math.hypot(fix.x - f.pose.x, fix.y - f.pose.y)))
            engine.close_session(session_id)
    return rows


def report(name: str, rows: list[tuple[float, float, float]]) -> None:
    data = np.array(rows)
    print(f"{name}: {len(data)} fixes")
    print("  confidence >=   fixes   within uncertainty   median error   median uncertainty")
    for c in (0.0, 0.5, 0.7, 0.9):
        sel = data[data[:, 0] >= c]
        if len(sel):
            print(f"  {c:12.1f}  {len(sel):6d}   {np.mean(sel[:, 2] <= sel[:, 1]):18.1%}   {np.median(sel[:, 2]):10.2f} m"
                  f"   {np.median(sel[:, 1]):16.2f} m")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--flights", type=int, default=3)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--turku", type=Path, help="a same-source high-resolution GeoTIFF (evaluation data)")
    args = parser.parse_args()
    report("NAIP cross-year (map 2012, frames 2020)",
           collect(NAIP / "m_4709963_se_14_1_20120731.tif", NAIP / "m_4709963_se_14_1_20200831.tif",
                   (380.0, 480.0), 30.0, 400.0, args.flights, args.frames))
    if args.turku:
        report(f"same source {args.turku.name}", collect(args.turku, args.turku, (60.0, 120.0), 10.0, 60.0,
                                                         args.flights, args.frames))


if __name__ == "__main__":
    main()
