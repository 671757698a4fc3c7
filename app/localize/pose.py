"""The camera's full pose from a metric fit: where it is (its nadir), how high, how tilted, and its lens.

The fit's matches pair frame pixels with map points on the (planar) ground. With the camera's
intrinsics from its HFOV, that is a planar perspective-n-point problem: a robust homography picks the
matches a plane in perspective explains, OpenCV's IPPE solves it in closed form (both of its mirror
solutions are scored), and a Gauss-Newton refinement adds the lens's radial distortion as a seventh
unknown, held by a prior (the stream's estimate so far, or a broad one). Lens distortion bends the
frame's edges the way a tilt does, so without it a few percent of barrel distortion reads as degrees of
tilt. The covariance of (roll, pitch, heading, east, north, height, k1) comes from the Jacobian and the
residuals. Frames rectified with an assumed attitude are mapped back to their own pixels first, so the
pose is the camera's whatever the rectification was.

Lens model (one radial term, in the frame's own pixels): a pixel p seen at radius r from the image
centre (in units of half the longer side) is where the undistorted pinhole image has the point
c + (p - c) (1 + k1 r^2); k1 < 0 is barrel distortion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from affine import Affine

from app.geo.attitude import Attitude, Rectification, angles_of, camera_matrix, camera_rotations
from app.localize.config import AttitudeConfig
from app.localize.metric import MetricFit

N_PARAMS = 7  # roll, pitch, heading (deg), east, north, height (m), k1


@dataclass(frozen=True)
class CameraPose:
    """A camera's pose in the working CRS (metres) with its uncertainty."""

    x: float  # nadir
    y: float
    height_m: float  # above the ground plane
    heading_deg: float  # grid north
    attitude: Attitude
    k1: float  # radial distortion (see the module docstring)
    cov: np.ndarray  # 7 x 7: roll, pitch, heading (deg^2), east, north, height (m^2), k1; 1-sigma (inflated)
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

    @property
    def k1_var(self) -> float:
        return float(self.cov[6, 6])


def undistort(points: np.ndarray, k1: float, width: int, height: int) -> np.ndarray:
    """Frame pixels -> where the pinhole (undistorted) image has them (the module docstring's model)."""
    return _undistorted(points, np.array([k1]), width, height)[0]


def _undistorted(points: np.ndarray, k1: np.ndarray, width: int, height: int) -> np.ndarray:
    """`undistort` for several k1 at once: m x n x 2."""
    centre = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
    d = points - centre
    r2 = np.sum(d * d, axis=1, keepdims=True) / (max(width, height) / 2.0) ** 2
    return centre + d[None] * (1.0 + k1[:, None, None] * r2[None])


def _projections(params: np.ndarray, ground: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Pinhole pixels (m x n x 2) of ground points (n x 2, z = 0) for m parameter sets (m x 7: roll, pitch,
    heading, east, north, height, ...)."""
    mats = k @ np.swapaxes(camera_rotations(params[:, 2], params[:, 1], params[:, 0]), 1, 2)  # world -> pixels
    offset = mats @ params[:, 3:6, None]  # M (g - c), g on the ground
    uv = ground @ np.swapaxes(mats[:, :, :2], 1, 2) - np.swapaxes(offset, 1, 2)
    return uv[..., :2] / uv[..., 2:3]


def _residuals_of(params: np.ndarray, src: np.ndarray, ground: np.ndarray, k: np.ndarray, size: tuple[int, int]
                  ) -> np.ndarray:
    """(m x 2n) residuals, pixels, of m parameter sets: the undistorted observations minus the projections."""
    diff = _undistorted(src, params[:, 6], *size) - _projections(params, ground, k)
    return diff.reshape(len(params), -1)


def _residuals(params: np.ndarray, src: np.ndarray, ground: np.ndarray, k: np.ndarray, size: tuple[int, int]
               ) -> np.ndarray:
    """(2n) residuals, pixels: the undistorted observations minus the projections."""
    return _residuals_of(params[None], src, ground, k, size)[0]


def _jacobian(params: np.ndarray, src: np.ndarray, ground: np.ndarray, k: np.ndarray, size: tuple[int, int]
              ) -> np.ndarray:
    """(2n x 7) derivative of the residuals by the params, by central differences (all 14 evaluated at once)."""
    h = np.array([1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-5])
    res = _residuals_of(np.concatenate([params + np.diag(h), params - np.diag(h)]), src, ground, k, size)
    return ((res[:N_PARAMS] - res[N_PARAMS:]) / (2 * h[:, None])).T


def _planar_inliers(src: np.ndarray, ground: np.ndarray, metres_per_px: float, cfg: AttitudeConfig
                    ) -> np.ndarray | None:
    """Mask of the matches one frame-to-ground homography explains within `cfg.estimate_max_rms_px` x 2
    frame px (RANSAC), or None."""
    if len(src) < max(8, cfg.estimate_min_inliers):
        return None
    origin = ground.mean(axis=0)
    local = (ground - origin) / max(metres_per_px, 1e-9)  # ground in about frame px: one threshold for both
    hom, mask = cv2.findHomography(src, local, cv2.RANSAC, 2.0 * cfg.estimate_max_rms_px, maxIters=2000,
                                   confidence=0.999)
    if hom is None or mask is None:
        return None
    return np.asarray(mask.ravel().astype(bool))


def _initial(src: np.ndarray, local: np.ndarray, k: np.ndarray, k1: float, size: tuple[int, int]
             ) -> np.ndarray | None:
    """Closed-form starting pose (IPPE on the undistorted points, the better of its two solutions)."""
    pts = undistort(src, k1, *size)
    obj = np.column_stack([local, np.zeros(len(local))]).astype(np.float64)
    try:
        count, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, pts, k, None, flags=cv2.SOLVEPNP_IPPE)
    except cv2.error:
        return None
    best: tuple[float, np.ndarray] | None = None
    for i in range(count):
        rvec, tvec = cv2.solvePnPRefineLM(obj, pts, k, None, rvecs[i].copy(), tvecs[i].copy())
        r, _ = cv2.Rodrigues(rvec)
        centre = -r.T @ tvec.ravel()
        if centre[2] <= 0:
            continue  # below the ground
        heading, pitch, roll = angles_of(r.T)
        params = np.array([roll, pitch, heading, centre[0], centre[1], centre[2], k1])
        cost = float(np.sum(_residuals(params, src, local, k, size) ** 2))
        if best is None or cost < best[0]:
            best = (cost, params)
    return None if best is None else best[1]


def camera_pose(fit: MetricFit, to_crs: Affine, rect: Rectification | None, width: int, height: int,
                hfov_deg: float, cfg: AttitudeConfig, lens: tuple[float, float] | None = None) -> CameraPose | None:
    """The camera pose explaining the fit's matches (`to_crs`: registration px -> working CRS), or None
    when they do not determine it (too few, too clustered, or a pose that reprojects badly). `lens`:
    the prior (mean, variance) of k1 (default `cfg.lens_prior_sigma` around 0)."""
    dst = fit.all_dst.astype(np.float64)
    ground = dst @ np.array([[to_crs.a, to_crs.d], [to_crs.b, to_crs.e]]) + (to_crs.c, to_crs.f)
    return pose_from_matches(fit.all_src, ground, fit.scale * abs(to_crs.a), rect, width, height, hfov_deg, cfg,
                             lens)


def pose_from_matches(points: np.ndarray, ground: np.ndarray, metres_per_px: float, rect: Rectification | None,
                      width: int, height: int, hfov_deg: float, cfg: AttitudeConfig,
                      lens: tuple[float, float] | None = None) -> CameraPose | None:
    """The camera pose from frame pixels (of the matched, possibly rectified frame) paired with ground points
    (working CRS, metres); `metres_per_px` about the frame's scale on the ground (for the robust threshold).
    None when the pairs do not determine it (see `camera_pose`)."""
    src = points.astype(np.float64)
    if rect is not None:  # rectified px -> the frame's own px
        ph = np.column_stack([src, np.ones(len(src))]) @ np.linalg.inv(rect.matrix).T
        src = ph[:, :2] / ph[:, 2:3]
    k1_mean, k1_var = lens if lens is not None else (0.0, cfg.lens_prior_sigma**2)
    size = (width, height)
    # the matches a plane seen in perspective explains (a similarity's inliers miss a tilted frame's edges)
    keep = _planar_inliers(undistort(src, k1_mean, *size), ground, metres_per_px, cfg)
    if keep is None or keep.sum() < cfg.estimate_min_inliers:
        return None
    src, ground = src[keep], ground[keep]
    hull = cv2.convexHull(src.astype(np.float32))
    if float(cv2.contourArea(hull)) / float(width * height) < cfg.estimate_min_spread:
        return None
    origin = ground.mean(axis=0)
    local = ground - origin
    k = camera_matrix(width, height, hfov_deg)
    params = _initial(src, local, k, k1_mean, size)
    if params is None:
        return None
    n = len(src)
    prior_w = np.zeros((N_PARAMS, N_PARAMS))
    for _ in range(cfg.refine_iterations):  # Gauss-Newton, the prior on k1 weighted against the pixel noise
        res = _residuals(params, src, local, k, size)
        sigma2 = max(float(res @ res) / max(1, 2 * n - N_PARAMS), 1e-4)
        prior_w[6, 6] = sigma2 / max(k1_var, 1e-12)
        jac = _jacobian(params, src, local, k, size)
        grad = jac.T @ res + prior_w @ (params - [0, 0, 0, 0, 0, 0, k1_mean])
        try:
            step = np.linalg.solve(jac.T @ jac + prior_w, -grad)
        except np.linalg.LinAlgError:
            return None
        params = params + step
        if np.max(np.abs(step[:6])) < 1e-5:
            break
    res = _residuals(params, src, local, k, size)
    rms = float(np.sqrt(2.0 * np.mean(res**2)))  # per point (both coordinates)
    if (rms > cfg.estimate_max_rms_px or params[5] <= 0 or abs(params[6]) > cfg.lens_max_abs
            or math.hypot(params[0], params[1]) > cfg.max_tilt_deg * math.sqrt(2)):
        return None
    jac = _jacobian(params, src, local, k, size)
    sigma2 = float(res @ res) / max(1, 2 * n - N_PARAMS)  # per coordinate
    prior_w[6, 6] = sigma2 / max(k1_var, 1e-12)
    try:
        cov = sigma2 * np.linalg.inv(jac.T @ jac + prior_w)
    except np.linalg.LinAlgError:
        return None
    inflation = np.full(N_PARAMS, cfg.pose_covariance_inflation)
    inflation[6] = 1.0  # the lens's variance is what the next frame's prior takes: not inflated twice
    cov = cov * np.outer(inflation, inflation)
    pose = CameraPose(float(params[3] + origin[0]), float(params[4] + origin[1]), float(params[5]),
                      float(params[2] % 360.0), Attitude(float(params[0]), float(params[1])), float(params[6]),
                      cov, rms, n)
    if not np.all(np.isfinite(cov)) or pose.tilt_sigma_deg > cfg.estimate_max_sigma_deg:
        return None
    return pose
