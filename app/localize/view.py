"""A frame as the engine matches it: rectified to a nadir view when its tilt is known, and what follows
from that for the fix (where the nadir is, the attitude's share of the uncertainty).

The rectified frame keeps the frame's size, focal length and heading and shows the same ground, as a
nadir camera at the same place would (app/geo/attitude.py, `Rectification`). Registration places the
rectified frame's centre (the image centre's ground point); the nadir is the rectified pixel
`nadir_px`, a fixed offset from it, which becomes metres with the placement's heading and scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from app.geo.attitude import (
    Attitude,
    Rectification,
    focal_px,
    image_centre_offset_m,
    offset_on_ground,
    rectification,
)
from app.localize.config import AttitudeConfig
from app.localize.context import RegionContext
from app.localize.enrich import SIGMA_95
from app.localize.fix import Fix
from app.localize.frame import Telemetry
from app.localize.pose import CameraPose, camera_pose
from app.localize.precise import PrecisePose
from app.localize.tilt import TiltEstimate

AttitudeSource = Literal["telemetry", "estimated", "fused", "assumed"]


@dataclass(frozen=True)
class FrameView:
    """The frame the engine matches, and the attitude it was rectified with."""

    rgb: np.ndarray
    mask: np.ndarray | None  # valid pixels of a rectified frame (None: all)
    rect: Rectification | None  # None: the frame as taken (no tilt, or none known)
    attitude: Attitude  # what the tilt is taken to be
    source: AttitudeSource
    sigma_deg: float  # 1-sigma error of that attitude, per axis
    hfov_deg: float

    def nadir_offset_m(self, heading_deg: float, metres_per_px: float) -> np.ndarray:
        """(east, north) metres from the image centre's ground point to the nadir, for a placement with
        this (grid) heading and scale."""
        if self.rect is None:
            return np.zeros(2)
        return offset_on_ground(self.rect.nadir_offset_px(), heading_deg, metres_per_px)

    def height_m(self, metres_per_px: float) -> float:
        """The camera's height above ground implied by a scale (metres per frame px at the nadir)."""
        return metres_per_px * focal_px(self.rgb.shape[1], self.hfov_deg)

    def attitude_sigma_m(self, metres_per_px: float) -> float:
        """1-sigma of the nadir's position from the attitude's error alone (per axis), metres."""
        return _nadir_sigma_m(self.height_m(metres_per_px), self.sigma_deg, self.attitude)


def _nadir_sigma_m(height_m: float, sigma_deg: float, attitude: Attitude) -> float:
    """How far (1-sigma, metres) an attitude error of `sigma_deg` moves the nadir of a camera `height_m` up
    with this tilt: d(h tan(tilt)) = h dtilt / cos^2(tilt)."""
    tilt = math.radians(min(attitude.tilt_deg, 60.0))
    return height_m * math.tan(math.radians(sigma_deg)) / math.cos(tilt) ** 2


def station_view(rgb: np.ndarray, hfov_deg: float, telemetry: Telemetry, cfg: AttitudeConfig) -> FrameView:
    """The frame as the station's telemetry describes it: rectified with its roll and pitch when it sent them
    (their sigma `tilt_sigma_deg`, else `cfg.telemetry_sigma_deg`), else as taken, its tilt unknown (sigma
    `tilt_sigma_deg`, else `cfg.assumed_sigma_deg`)."""
    if telemetry.attitude is not None:
        sigma = telemetry.tilt_sigma_deg or cfg.telemetry_sigma_deg
        return frame_view(rgb, hfov_deg, telemetry.attitude, "telemetry", sigma, cfg)
    return frame_view(rgb, hfov_deg, None, "assumed", telemetry.tilt_sigma_deg or cfg.assumed_sigma_deg, cfg)


def frame_view(rgb: np.ndarray, hfov_deg: float, attitude: Attitude | None, source: AttitudeSource,
               sigma_deg: float, cfg: AttitudeConfig) -> FrameView:
    """The frame rectified with `attitude` (as taken when it is None, nadir, or rectification is off)."""
    if attitude is None or attitude.is_nadir or not cfg.rectify:
        return FrameView(rgb, None, None, attitude or Attitude(), source, sigma_deg, hfov_deg)
    h, w = rgb.shape[:2]
    rect = rectification(w, h, hfov_deg, attitude)
    out = cv2.warpPerspective(rgb, rect.matrix, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    valid = cv2.warpPerspective(np.full((h, w), 255, np.uint8), rect.matrix, (w, h), flags=cv2.INTER_NEAREST,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return FrameView(out, valid, rect, attitude, source, sigma_deg, hfov_deg)


def at_nadir(ctx: RegionContext, fix: Fix, view: FrameView, heading_deg: float, metres_per_px: float,
             estimate: TiltEstimate | None = None) -> Fix:
    """The fix, placed at the image centre's ground point, moved to the nadir (in place; returned).

    `heading_deg` (grid) and `metres_per_px` are the placement's. The nadir lies h tan(tilt) from the
    image centre, for the attitude the view was rectified with, or `estimate` when the frame's own
    perspective (or its fusion with the station's or the stream's recent ones) gave a better one. The
    attitude's error widens the uncertainty (h tan(sigma) per axis).
    """
    if fix.x is None or fix.y is None:
        return fix
    centre = np.array([fix.x, fix.y])
    if estimate is not None:
        height = estimate.height_m or view.height_m(metres_per_px)
        attitude, source = estimate.attitude, estimate.source
        nadir = centre - np.array(image_centre_offset_m(height, heading_deg, attitude))
    else:
        nadir = centre + view.nadir_offset_m(heading_deg, metres_per_px)
        attitude, source = view.attitude, view.source
    sigma_m = nadir_sigma_m(view, metres_per_px, estimate)
    clat, clon = fix.lat, fix.lon
    lon, lat = ctx.wgs84(float(nadir[0]), float(nadir[1]))
    fix.x, fix.y, fix.lat, fix.lon = float(nadir[0]), float(nadir[1]), lat, lon
    fix.image_center = {"lat": float(clat) if clat is not None else lat, "lon": float(clon) if clon is not None else lon,
                        "x": float(centre[0]), "y": float(centre[1])}
    fix.attitude = {"roll_deg": round(attitude.roll_deg, 3), "pitch_deg": round(attitude.pitch_deg, 3),
                    "yaw_deg": round(float(fix.heading_deg), 3) if fix.heading_deg is not None else None}
    fix.attitude_source = source
    if fix.uncertainty_m is not None:
        fix.uncertainty_m = float(math.hypot(fix.uncertainty_m, SIGMA_95 * sigma_m))
    return fix


def nadir_sigma_m(view: FrameView, metres_per_px: float, estimate: TiltEstimate | None) -> float:
    """1-sigma (per axis, metres) of the nadir's position from the attitude's error alone."""
    if estimate is None:
        return view.attitude_sigma_m(metres_per_px)
    return _nadir_sigma_m(estimate.height_m or view.height_m(metres_per_px), estimate.sigma_deg, estimate.attitude)


def pose_estimate(pose: CameraPose | None, view: FrameView) -> TiltEstimate | None:
    """A camera pose's attitude as an estimate, fused with the view's own (the station's when it sent one, else
    the assumed level attitude with its sigma); None for no pose, or one the station's attitude refutes. One that
    refutes an assumed level camera leaves the camera level with a sigma as wide as the disagreement."""
    if pose is None:
        return None
    fused = fused_with_view(view, pose)
    if fused is not None or view.source == "telemetry":
        return fused  # a station's attitude that the frame refutes holds alone (None)
    # the frame refutes the level camera only assumed: either may be wrong, so the nadir stays where a level camera
    # puts it and the uncertainty covers the tilt the frame measured
    gap = max(abs(pose.attitude.roll_deg - view.attitude.roll_deg), abs(pose.attitude.pitch_deg - view.attitude.pitch_deg))
    return TiltEstimate(view.attitude, max(view.sigma_deg, gap), pose.height_m, "assumed")


def fused_with_view(view: FrameView, pose: CameraPose, gate_sigmas: float = 3.0) -> TiltEstimate | None:
    """The view's roll and pitch (the station's, or level when only assumed) and the frame's own estimate,
    weighted by their variances per axis; None when they disagree beyond `gate_sigmas` of their combined spread
    (the view's alone then holds). A frame's perspective on a small or flat footprint measures its tilt poorly:
    the prior of a stabilised camera keeps such an estimate from moving the nadir by metres."""
    sent = np.array([view.attitude.roll_deg, view.attitude.pitch_deg])
    own = np.array([pose.attitude.roll_deg, pose.attitude.pitch_deg])
    v_sent = np.full(2, max(view.sigma_deg, 1e-3) ** 2)
    v_own = np.maximum(np.diag(pose.cov[:2, :2]), 1e-6)
    if np.any(np.abs(own - sent) > gate_sigmas * np.sqrt(v_sent + v_own)):
        return None
    mean = (sent / v_sent + own / v_own) / (1.0 / v_sent + 1.0 / v_own)
    sigma = math.sqrt(float((1.0 / (1.0 / v_sent + 1.0 / v_own)).max()))
    return TiltEstimate(Attitude(float(mean[0]), float(mean[1])), sigma, pose.height_m,
                        "fused" if view.source == "telemetry" else "estimated")


def estimated_pose(precise: PrecisePose | None, view: FrameView, cfg: AttitudeConfig,
                   lens: tuple[float, float] | None = None) -> CameraPose | None:
    """The camera pose from a metric fit's perspective, when the fit determines one and the configuration
    estimates it (for a frame with the station's attitude too, to fuse with it); None otherwise. `lens`: the
    prior (mean, variance) of the lens's k1."""
    if precise is None or not cfg.estimate or (view.source == "telemetry" and not cfg.fuse_telemetry):
        return None
    h, w = view.rgb.shape[:2]
    return camera_pose(precise.fit, precise.to_crs, view.rect, w, h, view.hfov_deg, cfg, lens)
