"""Simulated drone frames along a route, rendered from a georeferenced raster."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import rasterio
from affine import Affine

from app.geo.camera import footprint_m
from app.sim.render import perturb_photometric, render_view
from app.sim.route import Pose


@dataclass(frozen=True)
class Camera:
    width_px: int = 256
    hfov_deg: float = 60.0
    jpeg_quality: int = 90


@dataclass(frozen=True)
class SimFrame:
    pose: Pose
    jpeg: bytes
    altitude_m: float  # telemetry (noisy)
    heading_deg: float  # telemetry (noisy)


def load_rgb(path: Path) -> tuple[np.ndarray, Affine]:
    """A north-up raster's first three bands and its transform (metric CRS expected)."""
    with rasterio.open(path) as ds:
        bands = [1, 2, 3] if ds.count >= 3 else [1, 1, 1]
        return np.ascontiguousarray(ds.read(bands).transpose(1, 2, 0)), ds.transform


def render_flight(
    image: np.ndarray, transform: Affine, poses: list[Pose], camera: Camera, seed: int = 0,
    heading_noise_deg: float = 2.0, altitude_noise: float = 0.03, photometric: float = 0.4,
) -> Iterator[SimFrame]:
    """JPEG frames with noisy telemetry for each pose (heading: the travel direction)."""
    rng = np.random.default_rng(seed)
    inv = ~transform
    gsd = abs(transform.a)
    for pose in poses:
        px, py = inv * (pose.x, pose.y)
        ratio = footprint_m(pose.altitude_m, camera.hfov_deg) / camera.width_px / gsd
        view = render_view(image, (px, py), pose.heading_deg, ratio, camera.width_px,
                           tilt_deg=tuple(rng.normal(0, 1.0, 2)), rng=rng)  # type: ignore[arg-type]
        view = perturb_photometric(view, rng, photometric)
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(view, cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, camera.jpeg_quality])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        yield SimFrame(
            pose, buf.tobytes(), pose.altitude_m * (1 + rng.normal(0, altitude_noise)),
            (pose.heading_deg + rng.normal(0, heading_noise_deg)) % 360,
        )
