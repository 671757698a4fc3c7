"""Small helpers for the localize tests: real NAIP imagery, renders, and image comparison."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from affine import Affine

from app.geo.attitude import Attitude
from app.localize.frame import Telemetry, decode_image
from app.localize.session import StreamFix, StreamSession
from app.sim.flight import Camera, SimFrame, render_flight, render_frame
from app.sim.route import Pose, RouteSpec, make_route

FRAME_ALTITUDES = (380.0, 480.0)  # what a 5 m/px map wants (as app/demo.py flies it)
HFOV_DEG = 60.0


@dataclass(frozen=True)
class Raster:
    """A north-up RGB raster and its transform (pixel corners at integers, working CRS metres)."""

    rgb: np.ndarray
    transform: Affine

    def world_to_px(self, x: float, y: float) -> tuple[float, float]:
        """Working-CRS metres -> pixel (x, y), corner convention."""
        px, py = ~self.transform @ (x, y)
        return float(px), float(py)

    def random_pose(self, rng: np.random.Generator, margin_m: float = 400.0) -> Pose:
        """A pose inside the raster, `margin_m` from its edges, altitude 380-480 m, any heading."""
        t = self.transform
        w, h = self.rgb.shape[1] * t.a, self.rgb.shape[0] * -t.e
        return Pose(0.0, float(rng.uniform(t.c + margin_m, t.c + w - margin_m)),
                    float(rng.uniform(t.f - h + margin_m, t.f - margin_m)),
                    float(rng.uniform(*FRAME_ALTITUDES)), float(rng.uniform(0.0, 360.0)))

    def tilted_frame(self, pose: Pose, rng: np.random.Generator, tilt_rng: np.random.Generator
                     ) -> tuple[np.ndarray, Attitude]:
        """A frame of the physical camera at `pose` (its nadir) with about 1.5 degrees of roll and pitch drawn
        from `tilt_rng`, and the attitude a gimbal IMU reports for it (the truth plus 0.5 degrees of noise)."""
        truth = Attitude(float(tilt_rng.normal(0.0, 1.5)), float(tilt_rng.normal(0.0, 1.5)))
        rgb = render_frame(self.rgb, self.transform, pose, Camera(width_px=256, hfov_deg=HFOV_DEG), rng,
                           attitude=truth)
        noise = tilt_rng.normal(0.0, 0.5, 2)
        return rgb, Attitude(truth.roll_deg + float(noise[0]), truth.pitch_deg + float(noise[1]))

    def flight(self, frames: int, length_m: float, seed: int = 3, fps: float = 2.0) -> list[SimFrame]:
        """The first `frames` frames of a `length_m` route flown at 30 m/s, `fps` frames a second, 400 m inside
        the raster (altitude 380-480 m), rendered from it by the 256 px, 60 degree camera, with telemetry."""
        t = self.transform
        w, h = self.rgb.shape[1] * t.a, self.rgb.shape[0] * -t.e
        spec = RouteSpec((t.c + 400, t.c + w - 400), (t.f - h + 400, t.f - 400), length_m=length_m,
                         speed_mps=30.0, fps=fps, altitude_m=FRAME_ALTITUDES, seed=seed)
        return list(render_flight(self.rgb, t, make_route(spec)[:frames], Camera(width_px=256, hfov_deg=HFOV_DEG),
                                  seed=seed))

    def frame(self, pose: Pose, rng: np.random.Generator) -> np.ndarray:
        """A simulated 256 px, 60 degree camera frame (tilt, lens, photometric noise) at `pose`."""
        return render_frame(self.rgb, self.transform, pose, Camera(width_px=256, hfov_deg=HFOV_DEG), rng)


def ncc(a: np.ndarray, b: np.ndarray) -> float:
    """Zero-mean normalised cross-correlation of two equally shaped arrays."""
    x = a.astype(np.float64).ravel() - a.mean()
    y = b.astype(np.float64).ravel() - b.mean()
    return float(x @ y / math.sqrt(max((x @ x) * (y @ y), 1e-12)))


def gray(rgb: np.ndarray) -> np.ndarray:
    """float32 luminance."""
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)


def ecc_offset(reference: np.ndarray, moving: np.ndarray) -> np.ndarray:
    """Sub-pixel translation (dx, dy) such that moving(p + d) ~ reference(p), by ECC alignment."""
    warp = np.eye(2, 3, dtype=np.float32)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 200, 1e-7)
    _, warp = cv2.findTransformECC(reference, moving, warp, cv2.MOTION_TRANSLATION, criteria, None, 5)
    return warp[:, 2].astype(np.float64)


def noise_image(rng: np.random.Generator, side: int = 256) -> np.ndarray:
    """Uniform RGB noise: a frame that matches nothing."""
    return rng.integers(0, 256, (side, side, 3), dtype=np.uint8)


def stream_through(session: StreamSession, frames: list[SimFrame]) -> list[StreamFix]:
    """Each frame through `session` with its altitude and heading telemetry (HFOV 60), in order."""
    return [session.process(decode_image(f.jpeg), Telemetry(f.altitude_m, f.heading_deg, HFOV_DEG), f.pose.t)
            for f in frames]
