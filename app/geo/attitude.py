"""The tilted camera: attitude conventions, the pinhole model, ground projection and rectification.

Conventions (shared by the API, the engine and the simulator):

- The camera is a pinhole with square pixels, its principal point at the image centre ((w - 1) / 2,
  (h - 1) / 2 in OpenCV pixel coordinates) and its focal length from the horizontal field of view:
  f = (w / 2) / tan(hfov / 2) pixels. Lens distortion is not modelled.
- Attitude is that of a camera mounted looking straight down on a body whose nose is the image's top
  edge: the body's `heading_deg` (bearing of the image top, clockwise from north), `pitch_deg` (nose
  up positive: the optical axis tilts towards the image top) and `roll_deg` (right side down positive:
  the optical axis tilts towards the image's left edge), applied in the aerospace order yaw, then
  pitch, then roll (intrinsic Z-Y'-X''). Zero roll and pitch is a nadir view.
- A gimbal reporting its own angles in the usual way (pitch -90 degrees looking down) maps as
  pitch_deg = gimbal pitch + 90, roll_deg = gimbal roll, heading_deg = gimbal yaw (true north). A
  camera fixed to the airframe looking down has the vehicle's own roll and pitch.
- World coordinates are the map's (x east, y north, z up, metres), the ground a plane at z = 0.
- The nadir is the ground point vertically below the camera centre; the image centre is the ground
  point under the principal point. With pitch p and roll r at height h the image centre lies about
  h tan(p) ahead of the nadir and h tan(r) to the image's left.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MAX_ANGLE_DEG = 45.0  # |roll|, |pitch| above this are refused
MAX_EDGE_DEG = 75.0  # tilt + half the HFOV must stay below this: the footprint stays bounded

_FRD_TO_CAMERA = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # camera axes in the body (columns)
_NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True)
class Attitude:
    """Camera roll and pitch away from nadir, degrees (see the module docstring)."""

    roll_deg: float = 0.0
    pitch_deg: float = 0.0

    @property
    def tilt_deg(self) -> float:
        """Angle between the optical axis and the vertical."""
        return tilt_deg(self.roll_deg, self.pitch_deg)

    @property
    def is_nadir(self) -> bool:
        return self.roll_deg == 0.0 and self.pitch_deg == 0.0


def tilt_deg(roll_deg: float, pitch_deg: float) -> float:
    """Angle between the optical axis and the vertical for this roll and pitch."""
    c = math.cos(math.radians(roll_deg)) * math.cos(math.radians(pitch_deg))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def attitude_problem(roll_deg: float | None, pitch_deg: float | None, hfov_deg: float) -> str | None:
    """Why this attitude cannot be used (None when it can): non-finite, beyond 45 degrees, or so tilted
    that the view's edge nears the horizon (tilt + hfov / 2 >= 75 degrees)."""
    for name, value in (("roll_deg", roll_deg), ("pitch_deg", pitch_deg)):
        if value is None:
            continue
        if not math.isfinite(value):
            return f"{name} must be a finite number"
        if abs(value) > MAX_ANGLE_DEG:
            return f"{name} must be between -{MAX_ANGLE_DEG:g} and {MAX_ANGLE_DEG:g} degrees, got {value:g}"
    tilt = tilt_deg(roll_deg or 0.0, pitch_deg or 0.0)
    if tilt + hfov_deg / 2.0 >= MAX_EDGE_DEG:
        return (f"a tilt of {tilt:.1f} degrees with hfov_deg {hfov_deg:g} sees within {90 - tilt - hfov_deg / 2:.1f} "
                f"degrees of the horizon; tilt + hfov / 2 must stay below {MAX_EDGE_DEG:g}")
    return None


def focal_px(width_px: int, hfov_deg: float) -> float:
    """Focal length in pixels of a frame `width_px` wide with this horizontal field of view."""
    return (width_px / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)


def camera_matrix(width_px: int, height_px: int, hfov_deg: float) -> np.ndarray:
    """The 3 x 3 intrinsic matrix K (principal point at the image centre)."""
    f = focal_px(width_px, hfov_deg)
    return np.array([[f, 0.0, (width_px - 1) / 2.0], [0.0, f, (height_px - 1) / 2.0], [0.0, 0.0, 1.0]])


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def camera_rotation(heading_deg: float, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """3 x 3 rotation taking camera axes (x right, y down the image, z along the optical axis) to world
    axes (east, north, up)."""
    body = _rz(math.radians(heading_deg)) @ _ry(math.radians(pitch_deg)) @ _rx(math.radians(roll_deg))
    return _NED_TO_ENU @ body @ _FRD_TO_CAMERA


def camera_rotations(heading_deg: np.ndarray, pitch_deg: np.ndarray, roll_deg: np.ndarray) -> np.ndarray:
    """`camera_rotation` of m attitudes at once (arrays of m angles): m x 3 x 3."""
    h, p, r = (np.radians(np.asarray(a, np.float64)) for a in (heading_deg, pitch_deg, roll_deg))
    m = len(h)
    zeros, ones = np.zeros(m), np.ones(m)
    rz = np.stack([np.cos(h), -np.sin(h), zeros, np.sin(h), np.cos(h), zeros, zeros, zeros, ones], 1)
    ry = np.stack([np.cos(p), zeros, np.sin(p), zeros, ones, zeros, -np.sin(p), zeros, np.cos(p)], 1)
    rx = np.stack([ones, zeros, zeros, zeros, np.cos(r), -np.sin(r), zeros, np.sin(r), np.cos(r)], 1)
    body = rz.reshape(m, 3, 3) @ ry.reshape(m, 3, 3) @ rx.reshape(m, 3, 3)
    return _NED_TO_ENU @ body @ _FRD_TO_CAMERA


def angles_of(rotation: np.ndarray) -> tuple[float, float, float]:
    """(heading_deg, pitch_deg, roll_deg) of a camera-to-world rotation (the inverse of `camera_rotation`)."""
    body = _NED_TO_ENU.T @ rotation @ _FRD_TO_CAMERA.T
    pitch = -math.asin(max(-1.0, min(1.0, float(body[2, 0]))))
    roll = math.atan2(float(body[2, 1]), float(body[2, 2]))
    heading = math.atan2(float(body[1, 0]), float(body[0, 0]))
    return math.degrees(heading) % 360.0, math.degrees(pitch), math.degrees(roll)


def ground_to_image(k: np.ndarray, rotation: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """3 x 3 homography from ground (x, y, 1) to image pixels for a camera at world point `centre`."""
    r = rotation.T  # world -> camera
    t = -r @ np.asarray(centre, np.float64)
    return k @ np.column_stack([r[:, 0], r[:, 1], t])


def ground_point(k: np.ndarray, rotation: np.ndarray, centre: np.ndarray, pixel: tuple[float, float]
                 ) -> tuple[float, float]:
    """Where the ray through `pixel` meets the ground (z = 0); raises ValueError above the horizon."""
    ray = rotation @ np.linalg.solve(k, np.array([pixel[0], pixel[1], 1.0]))
    if ray[2] >= -1e-9:
        raise ValueError("the ray does not reach the ground")
    s = -float(centre[2]) / float(ray[2])
    return float(centre[0] + s * ray[0]), float(centre[1] + s * ray[1])


def image_centre_offset_m(height_m: float, heading_deg: float, attitude: Attitude) -> tuple[float, float]:
    """(east, north) metres from the nadir to the image centre's ground point."""
    rot = camera_rotation(heading_deg, attitude.pitch_deg, attitude.roll_deg)
    axis = rot[:, 2]
    if axis[2] >= -1e-9:
        raise ValueError("the optical axis does not reach the ground")
    s = height_m / -float(axis[2])
    return float(s * axis[0]), float(s * axis[1])


@dataclass(frozen=True)
class Rectification:
    """A tilted frame turned into the view of a nadir camera at the same place and heading.

    `matrix` maps frame pixels to rectified pixels. The rectified image has the frame's size, focal
    length and heading; it is centred on the frame's own centre, so the ground it shows is the frame's,
    at the uniform scale of a nadir view (height / focal metres per pixel). `nadir_px` is the rectified
    pixel vertically below the camera.
    """

    matrix: np.ndarray
    nadir_px: tuple[float, float]
    width: int
    height: int
    attitude: Attitude

    @property
    def centre_px(self) -> tuple[float, float]:
        return (self.width - 1) / 2.0, (self.height - 1) / 2.0

    def nadir_offset_px(self) -> tuple[float, float]:
        """(right, down) rectified pixels from the image centre to the nadir."""
        cx, cy = self.centre_px
        return self.nadir_px[0] - cx, self.nadir_px[1] - cy


def rectification(width_px: int, height_px: int, hfov_deg: float, attitude: Attitude) -> Rectification:
    """The rectifying homography of a frame taken with `attitude` (see `Rectification`)."""
    k = camera_matrix(width_px, height_px, hfov_deg)
    # camera -> virtual nadir camera (same heading): independent of the heading itself
    relative = camera_rotation(0.0).T @ camera_rotation(0.0, attitude.pitch_deg, attitude.roll_deg)
    h = k @ relative @ np.linalg.inv(k)
    cx, cy = (width_px - 1) / 2.0, (height_px - 1) / 2.0
    q = h @ np.array([cx, cy, 1.0])
    shift = np.array([[1.0, 0.0, cx - q[0] / q[2]], [0.0, 1.0, cy - q[1] / q[2]], [0.0, 0.0, 1.0]])
    nadir = shift @ np.array([k[0, 2], k[1, 2], 1.0])  # the vertical ray: the virtual camera's principal point
    return Rectification(shift @ h, (float(nadir[0]), float(nadir[1])), width_px, height_px, attitude)


def offset_on_ground(offset_px: tuple[float, float], heading_deg: float, metres_per_px: float) -> np.ndarray:
    """(east, north) metres of a (right, down) offset in a nadir frame whose top faces `heading_deg`."""
    th = math.radians(heading_deg)
    right = np.array([math.cos(th), -math.sin(th)])
    down = np.array([-math.sin(th), -math.cos(th)])
    return metres_per_px * (offset_px[0] * right + offset_px[1] * down)
