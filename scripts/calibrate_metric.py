"""Calibrate the metric registration's covariance on same-date NAIP frames (public-domain, trainable data).

Frames are rendered from the 2012 map itself (6 flights x 20 frames, 380-480 m) and registered around
coarse placements 8 m, 3 degrees and 5 % of scale off; for each fit, the true error over the fit's
least-squares sigma. Prints the inflation that makes the 95 % radius (sqrt(5.991) x inflation x sigma)
hold 95 % of the fits; `MetricConfig.covariance_inflation` is set from it.
Usage: python scripts/calibrate_metric.py
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from app.geo.camera import frame_gsd_m
from app.localize.config import DEFAULT
from app.localize.features import extract_map_features, frame_features
from app.localize.frame import decode_image
from app.localize.metric import fit, similarity_matrix
from app.sim.flight import Camera, load_rgb, render_flight
from app.sim.route import RouteSpec, make_route

MAP = Path(__file__).resolve().parents[1] / "data" / "naip" / "m_4709963_se_14_1_20120731.tif"
COARSE_SIGMA_M = 8.0


def main() -> None:
    features = extract_map_features(MAP)
    image, transform = load_rgb(MAP)
    w, h = image.shape[1] * transform.a, image.shape[0] * -transform.e
    margin, rng = 500.0, np.random.default_rng(0)
    ratios, errors, tried = [], [], 0
    for seed in range(6):
        spec = RouteSpec((transform.c + margin, transform.c + w - margin), (transform.f - h + margin, transform.f - margin),
                         length_m=600.0, speed_mps=30.0, fps=2.0, altitude_m=(380.0, 480.0), seed=seed)
        for f in render_flight(image, transform, make_route(spec)[:20], Camera(), seed=seed):
            tried += 1
            rgb = decode_image(f.jpeg)
            scale = frame_gsd_m(f.altitude_m, 60.0, rgb.shape[1]) / features.gsd_m * (1 + rng.normal(0, 0.05))
            off = rng.normal(0, COARSE_SIGMA_M, 2)
            tx, ty = ~features.transform @ (f.pose.x + off[0], f.pose.y + off[1])
            centre = ((rgb.shape[1] - 1) / 2, (rgb.shape[0] - 1) / 2)
            coarse = similarity_matrix(centre, f.heading_deg + rng.normal(0, 3), scale, (tx, ty))
            result = fit(frame_features(rgb), features, coarse, COARSE_SIGMA_M / features.gsd_m, DEFAULT.metric)
            if result is None:
                continue
            x, y = features.transform @ (result.cx, result.cy)
            error = math.hypot(x - f.pose.x, y - f.pose.y)
            sigma = math.sqrt(float(np.linalg.eigvalsh(result.cov_px).max())) * features.gsd_m
            errors.append(error)
            ratios.append(error / sigma)
    z, e = np.array(ratios), np.array(errors)
    print(f"fits {len(z)}/{tried}; error median {np.median(e):.2f} m, p95 {np.percentile(e, 95):.2f} m; "
          f"error / least-squares sigma: median {np.median(z):.2f}, p95 {np.percentile(z, 95):.2f}")
    print(f"inflation for the 95 % radius to hold 95 % of fits: {np.percentile(z, 95) / math.sqrt(5.991):.2f} "
          f"(configured: {DEFAULT.metric.covariance_inflation})")


if __name__ == "__main__":
    main()
