"""Choose the confidence a one-shot fix needs to be claimed (`status: ok`), on public-domain, trainable
imagery (NAIP), never on the evaluation sets.

One-shots of frames rendered at random places of the bundled NAIP (map 2012; frames from the 2020 image
and from the 2012 image itself), with the HFOV only (no heading, no altitude), through the engine
in-process. For each confidence threshold: the fixes at or above it, and the share of those more than
50 m off (a wrong lock). Prints the table and the lowest threshold that keeps wrong locks under 5 %.
Usage: python scripts/calibrate_claim.py [--places 40] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

import numpy as np

from app.config import REPO_DIR, Settings
from app.localize.frame import Telemetry, decode_image
from app.services import open_services
from app.sim.attitude import GIMBAL
from app.sim.flight import Camera, load_rgb, render_frame
from app.sim.route import Pose

NAIP = REPO_DIR / "data" / "naip"
MAP = NAIP / "m_4709963_se_14_1_20120731.tif"
FRAMES = (NAIP / "m_4709963_se_14_1_20200831.tif", MAP)
ALTITUDES = (380.0, 480.0)
WRONG_M = 50.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--places", type=int, default=40, help="places per frames image")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    rows: list[tuple[float, float]] = []  # (confidence, error) of every fix
    with tempfile.TemporaryDirectory(prefix="vnps-claim-") as tmp:
        settings = Settings(data_dir=Path(tmp) / "var")
        with open_services(settings) as services:
            region, _ = services.ingest_here(MAP, "naip-2012", {"altitude_m_min": ALTITUDES[0],
                                                                "altitude_m_max": ALTITUDES[1]})
            camera = Camera(width_px=256, hfov_deg=60.0, attitude=GIMBAL)
            for frames_tif in FRAMES:
                image, transform = load_rgb(frames_tif)
                w, h = image.shape[1] * transform.a, image.shape[0] * -transform.e
                for _ in range(args.places):
                    pose = Pose(0.0, float(rng.uniform(transform.c + 500, transform.c + w - 500)),
                                float(rng.uniform(transform.f - h + 500, transform.f - 500)),
                                float(rng.uniform(*ALTITUDES)), float(rng.uniform(0, 360)))
                    rgb = render_frame(image, transform, pose, camera, rng)
                    fix = services.engine.localize(region.id, decode_image(_jpeg(rgb)), Telemetry(hfov_deg=60.0))
                    if fix.status == "no_match" or fix.x is None or fix.y is None:
                        continue
                    rows.append((fix.confidence, math.hypot(fix.x - pose.x, fix.y - pose.y)))
    conf = np.array([r[0] for r in rows])
    err = np.array([r[1] for r in rows])
    print(f"{len(rows)} fixes of {2 * args.places} one-shots (HFOV only), NAIP 2012 map, frames 2020 and 2012")
    chosen = None
    for c in np.arange(0.0, 1.0, 0.05):
        sel = conf >= c
        wrong = float(np.mean(err[sel] > WRONG_M)) if sel.any() else 0.0
        print(f"confidence >= {c:.2f}: {int(sel.sum()):3d} fixes, {100 * wrong:5.1f} % more than {WRONG_M:g} m off")
        if chosen is None and sel.any() and wrong < 0.05:
            chosen = c
    print(f"lowest threshold with under 5 % wrong locks: {chosen}")


def _jpeg(rgb: np.ndarray) -> bytes:
    import cv2

    return cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()


if __name__ == "__main__":
    main()
