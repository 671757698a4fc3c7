"""The camera's full pose from a metric fit: where it is (its nadir), how high, how tilted.

The fit's inliers pair frame pixels with map points on the (planar) ground. With the camera's
intrinsics from its HFOV, that is a planar perspective-n-point problem: OpenCV's IPPE solves it in
closed form (both of its mirror solutions are scored), a Levenberg-Marquardt polish refines it, and the
covariance of (roll, pitch, heading, east, north, height) comes from the reprojection Jacobian and
residuals. Frames rectified with an assumed attitude are mapped back to their own pixels first, so
the pose is the camera's whatever the rectification was.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from affine import Affine

from app.geo.attitude import Attitude, Rectification, angles_of, camera_matrix, camera_rotation
from app.localize.config import AttitudeConfig
from app.localize.metric import MetricFit


@dataclass(frozen=True)
class CameraPose:
    """A camera's pose in the working CRS (metres) with its uncertainty."""

    x: float  # nadir
    y: float
    height_m: float  # above the ground plane
    heading_deg: float  # grid north
    attitude: Attitude
    cov: np.ndarray  # 6 x 6: roll, pitch, heading (deg^2), east, north, height (m^2), 1-sigma (inflated)
    rms_px: float  # reprojection RMS, frame px
    inliers: int

    @property
    def tilt_sigma_deg(self) -> float:
        """1-sigma of the tilt (the larger of the roll and pitch axes)."""
        return math.sqrt(max(float(np.linalg.eigvalsh(self.cov[:2, :2]).max()), 0.0))

    @property
    def nadir_cov_m2(self) -> np.ndarray:
        """2 x 2 east/north covariance of the nadir, m^2 (1-sigma)."""
        return self.cov[3:5, 3:5]


def _project(params: np.ndarray, ground: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Pixels of ground points (n x 2, z = 0) for params (roll, pitch, heading, east, north, height)."""
    roll, pitch, heading, east, north, height = params
    rot = camera_rotation(heading, pitch, roll).T  # world -> camera
    p = (np.column_stack([ground, np.zeros(len(ground))]) - (east, north, height)) @ rot.T
    uv = p @ k.T
    return uv[:, :2] / uv[:, 2:3]


def _jacobian(params: np.ndarray, ground: np.ndarray, k: np.ndarray) -> np.ndarray:
    """(2n x 6) derivative of the pixels by the params, by central differences."""
    steps = np.array([1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3])
    cols = []
    for i, h in enumerate(steps):
        d = np.zeros(6)
        d[i] = h
        cols.append(((_project(params + d, ground, k) - _project(params - d, ground, k)) / (2 * h)).ravel())
    return np.column_stack(cols)


def _planar_inliers(src: np.ndarray, ground: np.ndarray, metres_per_px: float, cfg: AttitudeConfig
                    ) -> np.ndarray | None:
    """Mask of the matches one frame-to-ground homography explains within `cfg.estimate_max_rms_px` x 2
    frame px (robust fit, MAGSAC++), or None."""
    if len(src) < max(8, cfg.estimate_min_inliers):
        return None
    origin = ground.mean(axis=0)
    local = (ground - origin) / max(metres_per_px, 1e-9)  # ground in about frame px: one threshold for both
    hom, mask = cv2.findHomography(src, local, cv2.RANSAC, 2.0 * cfg.estimate_max_rms_px, maxIters=2000,
                                   confidence=0.999)
    if hom is None or mask is None:
        return None
    return np.asarray(mask.ravel().astype(bool))


def camera_pose(fit: MetricFit, to_crs: Affine, rect: Rectification | None, width: int, height: int,
                hfov_deg: float, cfg: AttitudeConfig) -> CameraPose | None:
    """The camera pose explaining the fit's inliers (`to_crs`: registration px -> working CRS), or None
    when the inliers do not determine it (too few, too clustered, or a pose that reprojects badly)."""
    src = fit.all_src.astype(np.float64)
    if rect is not None:  # rectified px -> the frame's own px
        ph = np.column_stack([src, np.ones(len(src))]) @ np.linalg.inv(rect.matrix).T
        src = ph[:, :2] / ph[:, 2:3]
    dst = fit.all_dst.astype(np.float64)
    ground = dst @ np.array([[to_crs.a, to_crs.d], [to_crs.b, to_crs.e]]) + (to_crs.c, to_crs.f)
    # the matches a plane seen in perspective explains (a similarity's inliers miss a tilted frame's edges)
    keep = _planar_inliers(src, ground, fit.scale * abs(to_crs.a), cfg)
    if keep is None or keep.sum() < cfg.estimate_min_inliers:
        return None
    src, ground = src[keep], ground[keep]
    hull = cv2.convexHull(src.astype(np.float32))
    if float(cv2.contourArea(hull)) / float(width * height) < cfg.estimate_min_spread:
        return None
    origin = ground.mean(axis=0)
    local = ground - origin
    k = camera_matrix(width, height, hfov_deg)
    obj = np.column_stack([local, np.zeros(len(local))]).astype(np.float64)
    try:
        count, rvecs, tvecs, errors = cv2.solvePnPGeneric(obj, src, k, None, flags=cv2.SOLVEPNP_IPPE)
    except cv2.error:
        return None
    best: tuple[float, np.ndarray] | None = None
    for i in range(count):
        rvec, tvec = cv2.solvePnPRefineLM(obj, src, k, None, rvecs[i].copy(), tvecs[i].copy())
        r, _ = cv2.Rodrigues(rvec)
        centre = -r.T @ tvec.ravel()
        if centre[2] <= 0:
            continue  # below the ground
        heading, pitch, roll = angles_of(r.T)
        params = np.array([roll, pitch, heading, centre[0], centre[1], centre[2]])
        rms = float(np.sqrt(np.mean(np.sum((_project(params, local, k) - src) ** 2, axis=1))))
        if best is None or rms < best[0]:
            best = (rms, params)
    if best is None:
        return None
    rms, params = best
    if rms > cfg.estimate_max_rms_px or math.hypot(params[0], params[1]) > cfg.max_tilt_deg * math.sqrt(2):
        return None
    jac = _jacobian(params, local, k)
    n = len(src)
    sigma2 = rms**2 * n / max(1, 2 * n - 6)  # per coordinate: 2n residuals, 6 parameters
    try:
        cov = sigma2 * np.linalg.inv(jac.T @ jac) * cfg.pose_covariance_inflation**2
    except np.linalg.LinAlgError:
        return None
    pose = CameraPose(float(params[3] + origin[0]), float(params[4] + origin[1]), float(params[5]),
                      float(params[2] % 360.0), Attitude(float(params[0]), float(params[1])), cov, rms, n)
    if not np.all(np.isfinite(cov)) or pose.tilt_sigma_deg > cfg.estimate_max_sigma_deg:
        return None
    return pose
