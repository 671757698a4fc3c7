"""How far visual odometry drifts over N frames: frame-to-frame steps summed against steps measured from a keyframe.

Every frame of a recorded flight (vnps-flight/1, e.g. those `vnps eval --full` caches) is normalised as a
stream normalises it with the station's telemetry (rectified with its roll and pitch, north-up at the region's
working GSD with its heading and altitude). From every frame, N frames are followed as a track coasts on them:
(a) summing frame-to-frame phase-correlation steps (`relative_shift`), (b) with `KeyedOdometry` started at that
frame (a coasting stream's steps since its last matched frame). Printed per window length: the median and p90
of the distance between the odometry's motion and the truth's image-centre motion, over windows whose every
frame step was trusted, and their ratio. A measurement script, not a test.

Usage: python scripts/odometry_drift.py [NAME=MAP.tif,FLIGHT_DIR,ALT_MIN,ALT_MAX ...] [--windows 5 10 20]
Without flights: the NAIP R1 and R3 flights of the eval cache (~/.cache/vnps-eval) and its 10 Hz R1 (seed 7).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from profile_stages import Spec, parse_spec, sent_telemetry  # noqa: E402

from app.config import Settings  # noqa: E402
from app.eval.scenarios import NAIP_MAP  # noqa: E402
from app.localize.config import DEFAULT  # noqa: E402
from app.localize.enrich import grid_telemetry  # noqa: E402
from app.localize.frame import decode_image, hypotheses  # noqa: E402
from app.localize.odometry import KeyedOdometry, relative_shift  # noqa: E402
from app.localize.view import station_view  # noqa: E402
from app.services import open_services  # noqa: E402
from app.sim.recording import read_flight  # noqa: E402


def default_specs(data: Path, cache: Path) -> list[Spec]:
    """The eval cache's NAIP flights R1, R3 and R1 at 10 frames/s, where present."""
    naip = data / "naip_multitemporal_nd" / NAIP_MAP
    flights = (("naip R1", "flight_R1"), ("naip R3", "flight_R3"), ("naip R1 10 Hz", "flight_R1_10hz_s7"))
    specs = [Spec(name, naip, cache / "naip" / folder, (346.0, 693.0)) for name, folder in flights]
    return [s for s in specs if s.map_tif.exists() and (s.flight / "flight.json").exists()]


def normalised_frames(spec: Spec) -> tuple[list[np.ndarray], np.ndarray, float]:
    """The flight's frames as a stream with telemetry normalises them, the truth's image centres (map metres) and
    the working GSD."""
    with tempfile.TemporaryDirectory() as tmp, open_services(Settings(data_dir=Path(tmp), auth=False),
                                                             ort_threads=1) as services:
        region, _ = services.ingest_here(spec.map_tif, spec.name,
                                         {"altitude_m_min": spec.altitudes[0], "altitude_m_max": spec.altitudes[1]})
        ctx = services.engine.cache.get(region.id)
        flight = read_flight(spec.flight)
        images, centres = [], []
        cfg = DEFAULT
        for f in flight.frames:
            telemetry = sent_telemetry(f, True)
            hfov = telemetry.hfov_deg or services.settings.default_hfov_deg
            view = station_view(decode_image(flight.jpeg(f)), hfov, telemetry, cfg.attitude)
            told = grid_telemetry(telemetry, ctx.convergence_deg(f.truth["x"], f.truth["y"]))
            hyp = hypotheses(view.rgb, told, ctx.grid.gsd_m, hfov, ctx.altitude_range_m, cfg=cfg.frame)[0]
            images.append(hyp.image)
            centres.append(f.image_center)
        return images, np.array(centres, dtype=float), ctx.grid.gsd_m


def drifts(images: list[np.ndarray], centres: np.ndarray, gsd_m: float, window: int) -> tuple[list[float], list[float]]:
    """Per start frame, the end error (metres) of `window` frames of summed frame steps and of keyed steps."""
    threshold = DEFAULT.odometry.min_response
    steps = [relative_shift(a, b) for a, b in zip(images, images[1:], strict=False)]
    chained: list[float] = []
    keyed: list[float] = []
    for i in range(len(images) - window):
        span = steps[i : i + window]
        if any(s is None or s[2] <= threshold for s in span):
            continue
        truth = centres[i + window] - centres[i]
        summed = np.sum([s[:2] for s in span if s is not None], axis=0)
        odometry = KeyedOdometry()
        odometry.anchor(images[i])
        total = np.zeros(2)
        for a, b in zip(images[i : i + window], images[i + 1 : i + window + 1], strict=True):
            step = odometry.shift(a, b, threshold)
            total += np.array(step[:2]) if step is not None else 0.0
        for motion, out in ((summed, chained), (total, keyed)):
            metres = np.array([motion[0], -motion[1]]) * gsd_m  # image axes (x east, y south) -> east, north
            out.append(float(np.hypot(*(metres - truth))))
    return chained, keyed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("specs", nargs="*", type=parse_spec)
    parser.add_argument("--windows", type=int, nargs="+", default=[5, 10, 20])
    parser.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "data")
    parser.add_argument("--cache", type=Path, default=Path.home() / ".cache" / "vnps-eval")
    args = parser.parse_args()
    specs = args.specs or default_specs(args.data, args.cache)
    if not specs:
        parser.error("no flights given and none in the eval cache (run `vnps eval --full` first)")
    print("| flight | frames | window | windows | frame to frame median / p90 m | keyed median / p90 m | ratio of medians |")
    print("|---|---|---|---|---|---|---|")
    for spec in specs:
        images, centres, gsd = normalised_frames(spec)
        for window in args.windows:
            chained, keyed = drifts(images, centres, gsd, window)
            if not chained:
                print(f"| {spec.name} | {len(images)} | {window} | 0 | - | - | - |")
                continue
            c50, c90 = np.percentile(chained, [50, 90])
            k50, k90 = np.percentile(keyed, [50, 90])
            print(f"| {spec.name} | {len(images)} | {window} | {len(chained)} | {c50:.1f} / {c90:.1f} | "
                  f"{k50:.1f} / {k90:.1f} | {k50 / max(c50, 1e-9):.2f} |", flush=True)


if __name__ == "__main__":
    main()
