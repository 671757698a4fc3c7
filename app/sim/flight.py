"""Simulated drone frames along a route, rendered from a georeferenced raster.

The camera model, in the order it is applied to each frame:
a pinhole camera (app/geo/attitude.py: focal length from the HFOV, principal point at the image centre)
at (pose x, pose y, altitude), its image top facing the pose heading (the direction of travel), tilted by
the roll and pitch of the camera's attitude model (app/sim/attitude.py); each output pixel is traced to
the ground plane and the ground to the raster (``render_camera``); then moving occluders (cars and
drifting cloud shadows, fixed in the world and projected with the same homography), radial lens
distortion (k1), motion blur along the flight direction (speed x exposure), the colleague's
``perturb_photometric`` (exposure / white balance / contrast / noise / JPEG) scaled by ``photometric``,
and the final JPEG.

The pose is the camera's nadir (the ground point vertically below it): with roll and pitch the frame's
centre shows another point, the image centre (``FrameGeometry.image_center``), about altitude x tan(tilt)
away. A level camera (``attitude.LEVEL``) reproduces a nadir view centred on the pose. A `Camera` without
an attitude model keeps the former view (frame centre on the pose, tilt as a centred perspective
warp): see `Camera`.

Telemetry: barometric altitude with a per-flight bias and per-frame noise; compass heading with a
per-flight bias and per-frame noise; roll and pitch from the gimbal's IMU with per-frame noise. Each can
be withheld (``None``) with the ``send_*`` switches.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import cv2
import numpy as np
import numpy.typing as npt
import rasterio
from affine import Affine

from app.geo.attitude import Attitude, camera_matrix, camera_rotation, ground_point, ground_to_image
from app.geo.camera import footprint_m
from app.sim.attitude import AttitudeModel, attitude_telemetry
from app.sim.render import camera_to_source, perturb_photometric, render_camera, render_view, view_matrix, world_to_source
from app.sim.route import Pose


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: resolution, horizontal field of view, frame rate, optics and how it is held.

    `attitude` is the roll / pitch model of the physically correct camera (app/sim/attitude.py; the
    pose is the nadir). None keeps the simulator's former view for direct callers (the engine's, API's
    and bridge's tests and scripts): per-frame roll / pitch noise of `tilt_sigma_deg` rendered as a
    perspective warp about the frame centre (``render_view``), the frame centre on the pose (the pose is
    the image centre). Flights simulated through `SimConfig` (`vnps simulate`, `vnps eval`) use
    `attitude.GIMBAL` unless told otherwise.
    """

    width_px: int = 256
    hfov_deg: float = 60.0
    jpeg_quality: int = 90
    height_px: int | None = None  # None: square frames
    fps: float = 1.0
    k1: float = -0.05  # radial distortion (barrel < 0)
    exposure_s: float = 1 / 250  # motion blur length = speed x exposure
    attitude: AttitudeModel | None = None  # roll / pitch over a flight (None: the former centred view)
    tilt_sigma_deg: float = 1.5  # roll / pitch noise of the former centred view (attitude None)

    @property
    def size(self) -> tuple[int, int]:
        return self.width_px, self.height_px or self.width_px


@dataclass(frozen=True)
class TelemetryNoise:
    """Sensor noise of the telemetry the ground station sends (and whether it sends it)."""

    altitude_bias: float = 0.03  # relative, one draw per flight (baro / terrain height error)
    altitude_sigma: float = 0.02  # relative, per frame
    heading_bias_deg: float = 2.0  # compass bias, one draw per flight
    heading_sigma_deg: float = 1.5  # per frame
    attitude_sigma_deg: float = 0.5  # roll and pitch, per frame and axis (a gimbal IMU)
    send_altitude: bool = True
    send_heading: bool = True
    send_attitude: bool = True


@dataclass(frozen=True)
class Occluders:
    """Moving things that are not on the map: cars (world metres) and drifting cloud shadows."""

    cars: int = 12
    car_size_m: tuple[float, float] = (4.5, 2.0)
    car_speed_mps: float = 10.0
    clouds: int = 2
    cloud_radius_m: float = 40.0
    wind_mps: tuple[float, float] = (3.0, 1.0)


@dataclass(frozen=True)
class SimFrame:
    """One rendered frame: the true pose (its x, y the nadir), the JPEG and the telemetry sent with it."""

    pose: Pose
    jpeg: bytes
    altitude_m: float | None  # telemetry (noisy; None when withheld)
    heading_deg: float | None  # telemetry (noisy; None when withheld)
    roll_deg: float | None = None  # telemetry (noisy; None when withheld)
    pitch_deg: float | None = None  # telemetry (noisy; None when withheld)
    attitude: Attitude | None = None  # the true roll and pitch (None: the former centred view, no attitude)
    image_center: tuple[float, float] | None = None  # true ground point under the principal point (x, y)


@dataclass(frozen=True)
class FrameGeometry:
    """Where a frame's camera is and how it looks: a pinhole at `centre` (x, y, height) with `rotation`
    (camera -> world). The frame is rendered on a square canvas of `side` px and cropped to the camera's
    size; `k` is the frame's intrinsic matrix, `canvas_k` the canvas's (same focal, shifted)."""

    k: np.ndarray
    canvas_k: np.ndarray
    rotation: np.ndarray
    centre: np.ndarray
    side: int
    crop: tuple[int, int]  # (column, row) of the frame's corner on the canvas

    def ground_to_frame(self) -> np.ndarray:
        """Ground (x, y, 1) -> frame pixel homography (``ground_to_image``)."""
        return ground_to_image(self.k, self.rotation, self.centre)

    def ground_to_canvas(self) -> np.ndarray:
        return ground_to_image(self.canvas_k, self.rotation, self.centre)

    @property
    def image_center(self) -> tuple[float, float]:
        """The ground point under the principal point (world x, y)."""
        return ground_point(self.k, self.rotation, self.centre, (float(self.k[0, 2]), float(self.k[1, 2])))


def frame_geometry(pose: Pose, camera: Camera, attitude: Attitude) -> FrameGeometry:
    """The camera of a frame at `pose` (nadir x, y; altitude; heading = the image top's bearing)."""
    width, height = camera.size
    side = max(width, height)
    k = camera_matrix(width, height, camera.hfov_deg)
    crop = ((side - width) // 2, (side - height) // 2)
    canvas_k = k.copy()
    canvas_k[0, 2] += crop[0]
    canvas_k[1, 2] += crop[1]
    rotation = camera_rotation(pose.heading_deg, attitude.pitch_deg, attitude.roll_deg)
    return FrameGeometry(k, canvas_k, rotation, np.array([pose.x, pose.y, pose.altitude_m], float), side, crop)


@dataclass
class _World:
    """State of the occluders over the flight (world CRS metres)."""

    cars: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))  # x, y, vx, vy, tone
    clouds: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # x, y, radius


def load_rgb(path: Path) -> tuple[np.ndarray, Affine]:
    """A north-up raster's first three bands and its transform (metric CRS expected)."""
    with rasterio.open(path) as ds:
        bands = [1, 2, 3] if ds.count >= 3 else [1, 1, 1]
        return np.ascontiguousarray(ds.read(bands).transpose(1, 2, 0)), ds.transform


def _world(poses: list[Pose], occ: Occluders, rng: np.random.Generator) -> _World:
    xs, ys = np.array([p.x for p in poses]), np.array([p.y for p in poses])
    lo, hi = np.array([xs.min() - 100, ys.min() - 100]), np.array([xs.max() + 100, ys.max() + 100])
    n = occ.cars
    pos = rng.uniform(lo, hi, size=(n, 2))
    ang = rng.uniform(0, 2 * math.pi, n)
    vel = occ.car_speed_mps * np.stack([np.sin(ang), np.cos(ang)], 1) * rng.uniform(0.3, 1.0, (n, 1))
    tone = rng.choice([20.0, 230.0, 140.0], n)[:, None]
    clouds = np.concatenate([rng.uniform(lo, hi, size=(occ.clouds, 2)),
                             occ.cloud_radius_m * rng.uniform(0.5, 1.5, (occ.clouds, 1))], 1)
    return _World(np.concatenate([pos, vel, tone], 1), clouds)


def _draw_occluders(view: np.ndarray, world: _World, t: float, occ: Occluders, to_out: np.ndarray,
                    inv: Affine) -> np.ndarray:
    """Cars and cloud shadows at time t, projected with source-pixel -> output-pixel homography."""
    out = view.astype(np.float32)
    h, w = out.shape[:2]

    def project(x: float, y: float) -> tuple[float, float]:
        px, py = inv @ (x, y)
        q = to_out @ np.array([px, py, 1.0])
        return q[0] / q[2], q[1] / q[2]

    shade: np.ndarray = np.zeros((h, w), np.float32)
    for cx, cy, r in world.clouds:
        x, y = cx + occ.wind_mps[0] * t, cy + occ.wind_mps[1] * t
        u, v = project(x, y)
        u2, _ = project(x + r, y)
        rad = abs(u2 - u)
        if -rad < u < w + rad and -rad < v < h + rad and rad >= 1:
            cv2.circle(shade, (int(u), int(v)), int(rad), 1.0, -1)
    if shade.any():
        shade = cv2.GaussianBlur(shade, (0, 0), sigmaX=max(2.0, w / 20))
        out *= (1.0 - 0.45 * shade)[..., None]
    for x0, y0, vx, vy, tone in world.cars:
        x, y = x0 + vx * t, y0 + vy * t
        u, v = project(x, y)
        if not (0 <= u < w and 0 <= v < h):
            continue
        speed = math.hypot(vx, vy) or 1.0
        ua, va = project(x + occ.car_size_m[0] * vx / speed, y + occ.car_size_m[0] * vy / speed)
        length = math.hypot(ua - u, va - v)
        if length < 1.0:
            continue
        angle = math.degrees(math.atan2(va - v, ua - u))
        box = cv2.boxPoints(((u, v), (length, length * occ.car_size_m[1] / occ.car_size_m[0]), angle))
        cv2.fillConvexPoly(out, box.astype(np.int32), (float(tone), float(tone), float(tone)), cv2.LINE_AA)
    return np.clip(out, 0, 255).astype(np.uint8)


def _distort(view: np.ndarray, k1: float) -> np.ndarray:
    """Radial lens distortion: output pixel at radius r samples the undistorted image at r (1 + k1 r^2)."""
    if k1 == 0.0:
        return view
    h, w = view.shape[:2]
    cx, cy, f = (w - 1) / 2, (h - 1) / 2, max(w, h) / 2
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    xn, yn = (xx - cx) / f, (yy - cy) / f
    k = 1.0 + k1 * (xn * xn + yn * yn)
    return cv2.remap(view, (xn * k * f + cx).astype(np.float32), (yn * k * f + cy).astype(np.float32),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def _motion_blur(view: np.ndarray, length_px: float, angle_deg: float) -> np.ndarray:
    if length_px < 1.5:
        return view
    n = int(math.ceil(length_px)) | 1
    kernel = np.zeros((n, n), np.float32)
    kernel[n // 2, :] = 1.0
    rot = cv2.getRotationMatrix2D(((n - 1) / 2, (n - 1) / 2), angle_deg, 1.0)
    kernel = cast(npt.NDArray[np.float32], cv2.warpAffine(kernel, rot, (n, n)))  # warpAffine keeps the dtype
    return cv2.filter2D(view, -1, kernel / max(float(kernel.sum()), 1e-6))


def _window(image: np.ndarray, geometry: FrameGeometry, transform: Affine) -> tuple[int, int, int, int] | None:
    """The source pixels (x0, y0, x1, y1) the canvas sees, with a margin; None: use the whole raster."""
    to_src = world_to_source(transform)
    n = geometry.side - 1
    try:
        corners = [ground_point(geometry.canvas_k, geometry.rotation, geometry.centre, (u, v))
                   for u, v in ((0, 0), (n, 0), (0, n), (n, n))]
    except ValueError:  # a corner above the horizon
        return None
    px = np.array([(to_src @ np.array([x, y, 1.0]))[:2] for x, y in corners])
    lo, hi = px.min(0), px.max(0)
    margin = 0.1 * float((hi - lo).max()) + 16
    x0, y0 = max(0, int(lo[0] - margin)), max(0, int(lo[1] - margin))
    x1, y1 = min(image.shape[1], int(hi[0] + margin) + 1), min(image.shape[0], int(hi[1] + margin) + 1)
    if x1 - x0 <= 16 or y1 - y0 <= 16:
        return None
    return x0, y0, x1, y1


def _centred_view(image: np.ndarray, transform: Affine, pose: Pose, camera: Camera, rng: np.random.Generator,
                  world: _World | None, occluders: Occluders | None) -> np.ndarray:
    """The former view (`Camera.attitude` None): the frame centre on the pose, tilt as a perspective warp."""
    width, _ = camera.size
    side = max(camera.size)
    inv = ~transform
    px, py = inv @ (pose.x, pose.y)
    ratio = footprint_m(pose.altitude_m, camera.hfov_deg) / width / abs(transform.a)
    # render from a window around the pose: the pre-blur in render_view then touches only that window
    half = int(side * ratio * 0.75 + 8)
    x0, y0 = max(0, int(px) - half), max(0, int(py) - half)
    x1, y1 = min(image.shape[1], int(px) + half + 1), min(image.shape[0], int(py) + half + 1)
    window = image[y0:y1, x0:x1] if x1 - x0 > 16 and y1 - y0 > 16 else image
    ox, oy = (x0, y0) if window is not image else (0, 0)
    tilt = tuple(float(v) for v in rng.normal(0, camera.tilt_sigma_deg, 2))
    centre = (px - ox + rng.uniform(-0.5, 0.5), py - oy + rng.uniform(-0.5, 0.5))
    view = render_view(window, centre, pose.heading_deg, ratio, side, tilt_deg=tilt)  # type: ignore[arg-type]
    if world is not None and occluders is not None:
        m = view_matrix(centre, pose.heading_deg, ratio, side, tilt)  # type: ignore[arg-type]
        to_out = np.linalg.inv(m) @ np.array([[1.0, 0, -ox], [0, 1.0, -oy], [0, 0, 1.0]])
        view = _draw_occluders(view, world, pose.t, occluders, to_out, inv)
    return view


def _camera_view(image: np.ndarray, transform: Affine, pose: Pose, camera: Camera, attitude: Attitude,
                 world: _World | None, occluders: Occluders | None) -> np.ndarray:
    """The pinhole camera's square canvas: output pixel -> ground plane -> raster."""
    geometry = frame_geometry(pose, camera, attitude)
    # render from a window around the footprint: the pre-blur then touches only that window
    box = _window(image, geometry, transform)
    window = image if box is None else image[box[1]:box[3], box[0]:box[2]]
    ox, oy = (0, 0) if box is None else box[:2]
    to_source = camera_to_source(geometry.canvas_k, geometry.rotation, geometry.centre, transform)
    shift = np.array([[1.0, 0.0, -ox], [0.0, 1.0, -oy], [0.0, 0.0, 1.0]])
    view = render_camera(window, shift @ to_source, (geometry.side, geometry.side))
    if world is not None and occluders is not None:
        # the occluders' pixel coordinates are the raster transform's (~transform @ world)
        to_out = geometry.ground_to_canvas() @ np.array([[transform.a, transform.b, transform.c],
                                                          [transform.d, transform.e, transform.f],
                                                          [0.0, 0.0, 1.0]])
        view = _draw_occluders(view, world, pose.t, occluders, to_out, ~transform)
    return view


def render_frame(image: np.ndarray, transform: Affine, pose: Pose, camera: Camera, rng: np.random.Generator,
                 speed_mps: float = 0.0, world: _World | None = None, occluders: Occluders | None = None,
                 photometric: float = 0.4, attitude: Attitude | None = None) -> np.ndarray:
    """One RGB frame (height x width) for `pose` (see the module docstring for the steps).

    With `attitude` (roll and pitch) or a `camera.attitude` model (one draw of it, `AttitudeModel.sample`)
    the pinhole camera renders it, `pose` x, y its nadir; with neither, the former centred view (see
    `Camera`).
    """
    width, height = camera.size
    side = max(width, height)
    if attitude is None and camera.attitude is not None:
        attitude = camera.attitude.sample(rng)
    if attitude is None:
        view = _centred_view(image, transform, pose, camera, rng, world, occluders)
        crop = ((side - width) // 2, (side - height) // 2)
    else:
        view = _camera_view(image, transform, pose, camera, attitude, world, occluders)
        crop = frame_geometry(pose, camera, attitude).crop
    view = _distort(view, camera.k1)
    frame_gsd = footprint_m(pose.altitude_m, camera.hfov_deg) / width
    # the frame top faces the travel direction, so motion is vertical in the frame
    view = _motion_blur(view, speed_mps * camera.exposure_s / frame_gsd, 90.0)
    view = perturb_photometric(view, rng, photometric)
    cx, cy = crop
    return view[cy: cy + height, cx: cx + width]


def render_flight(
    image: np.ndarray, transform: Affine, poses: list[Pose], camera: Camera, seed: int = 0,
    heading_noise_deg: float = 2.0, altitude_noise: float = 0.03, photometric: float = 0.4,
    noise: TelemetryNoise | None = None, occluders: Occluders | None = None,
) -> Iterator[SimFrame]:
    """JPEG frames with noisy telemetry for each pose (heading: the travel direction).

    `heading_noise_deg` / `altitude_noise` are the per-frame noise when `noise` is not given (the
    original signature); `noise` adds per-flight biases and the switches that withhold telemetry. The
    attitude (`camera.attitude`) and its telemetry noise come from a generator of their own (seeded by
    `seed`), so flights that differ only in their attitude model share every other draw.
    """
    rng = np.random.default_rng(seed)
    noise = noise or TelemetryNoise(altitude_bias=0.0, altitude_sigma=altitude_noise, heading_bias_deg=0.0,
                                    heading_sigma_deg=heading_noise_deg)
    att_rng = np.random.default_rng([seed, 1])
    attitudes: list[Attitude] | None = None
    if camera.attitude is not None:
        attitudes = camera.attitude.track(poses, att_rng)
        told_attitude = attitude_telemetry(attitudes, noise.attitude_sigma_deg, att_rng)
    world = _world(poses, occluders, rng) if occluders is not None and poses else None
    alt_bias = 1.0 + rng.normal(0, noise.altitude_bias) if noise.altitude_bias else 1.0
    head_bias = rng.normal(0, noise.heading_bias_deg) if noise.heading_bias_deg else 0.0
    for i, pose in enumerate(poses):
        nxt = poses[min(i + 1, len(poses) - 1)]
        prv = poses[max(i - 1, 0)]
        dt = max(nxt.t - prv.t, 1e-6)
        speed = math.hypot(nxt.x - prv.x, nxt.y - prv.y) / dt if len(poses) > 1 else 0.0
        attitude = None if attitudes is None else attitudes[i]
        view = render_frame(image, transform, pose, camera, rng, speed, world, occluders, photometric,
                            attitude=attitude)
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(view, cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, camera.jpeg_quality])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        alt = pose.altitude_m * alt_bias * (1 + rng.normal(0, noise.altitude_sigma))
        head = (pose.heading_deg + head_bias + rng.normal(0, noise.heading_sigma_deg)) % 360
        roll: float | None = None
        pitch: float | None = None
        if attitude is None:  # the former centred view: the pose is the image centre
            centre = (pose.x, pose.y)
        else:
            centre = frame_geometry(pose, camera, attitude).image_center
            if noise.send_attitude:
                roll, pitch = told_attitude[i]
        yield SimFrame(pose, buf.tobytes(), alt if noise.send_altitude else None,
                       head if noise.send_heading else None, roll, pitch, attitude, centre)
