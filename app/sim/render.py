"""Render simulated drone frames from a north-up raster (numpy/OpenCV only, no torch).

Two ways to place a view on the raster:

- ``view_matrix`` / ``render_view``: the training data generator's view (app/nn/data.py). Its
  conventions are below and stay as they are, so what the networks train on does not change.
- ``camera_to_source`` / ``render_camera``: the flight simulator's physically correct pinhole camera
  (app/sim/flight.py): a camera at a world point with a rotation and the intrinsics of
  app/geo/attitude.py; each output pixel is traced to the ground plane (the inverse of
  ``ground_to_image``) and the ground to the raster through its transform. A tilted camera sees the
  ground ahead of or beside its nadir; nothing keeps the frame centre on the camera's position.

Conventions of ``view_matrix`` / ``render_view`` (shared with training):
- images are H x W x C arrays, pixel (x, y) = (column, row), north up, x to the east, y to the south;
- ``center_px`` is the (x, y) source pixel under the optical centre of the frame;
- ``heading_deg`` is the bearing, clockwise from north, that the TOP of the output image faces
  (0: north-up frame, 90: the top of the frame looks east);
- ``gsd_ratio`` = output metres per pixel / source metres per pixel (2.0: each output pixel covers
  2 x 2 source pixels, so the frame footprint is ``out_size * gsd_ratio`` source pixels wide);
- ``tilt_deg`` = (pitch, roll) of the camera away from nadir, rendered as a homography with a focal
  length of ``out_size`` pixels (about a 53 degree field of view); the frame centre stays on
  ``center_px`` (the perspective changes, the labelled position does not). This is an augmentation,
  not a camera: the flight simulator uses ``render_camera``.
"""

from __future__ import annotations

import math
from typing import cast

import cv2
import numpy as np
from affine import Affine

from app.geo.attitude import ground_to_image


def view_matrix(
    center_px: tuple[float, float],
    heading_deg: float,
    gsd_ratio: float,
    out_size: int,
    tilt_deg: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """3x3 homography mapping output pixel (u, v, 1) to source pixel (x, y, 1)."""
    half = (out_size - 1) / 2.0
    f = float(out_size)
    k = np.array([[f, 0, half], [0, f, half], [0, 0, 1.0]])
    pitch, roll = (math.radians(t) for t in tilt_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(pitch), -math.sin(pitch)], [0, math.sin(pitch), math.cos(pitch)]])
    ry = np.array([[math.cos(roll), 0, math.sin(roll)], [0, 1, 0], [-math.sin(roll), 0, math.cos(roll)]])
    tilt = k @ (ry @ rx) @ np.linalg.inv(k)  # tilted image -> nadir image coordinates
    p = tilt @ np.array([half, half, 1.0])
    shift = np.array([[1.0, 0, half - p[0] / p[2]], [0, 1.0, half - p[1] / p[2]], [0, 0, 1.0]])
    tilt = shift @ tilt  # keep the frame centre on center_px
    th = math.radians(heading_deg)
    c, s = math.cos(th), math.sin(th)
    cx, cy = center_px
    # nadir output offset (du, dv) -> source: right vector (cos, sin), up vector (sin, -cos)
    affine = np.array(
        [
            [gsd_ratio * c, -gsd_ratio * s, cx - gsd_ratio * (c * half - s * half)],
            [gsd_ratio * s, gsd_ratio * c, cy - gsd_ratio * (s * half + c * half)],
            [0.0, 0.0, 1.0],
        ]
    )
    return affine @ tilt


def render_view(
    image: np.ndarray,
    center_px: tuple[float, float],
    heading_deg: float,
    gsd_ratio: float,
    out_size: int,
    tilt_deg: tuple[float, float] = (0.0, 0.0),
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Render an ``out_size`` square view of ``image`` (see the module docstring for conventions).

    Source pixels outside the raster are filled by reflection. When downsampling (gsd_ratio > 1)
    the source is pre-blurred to avoid aliasing. ``rng``, when given, adds a sub-pixel jitter of
    the centre (what a real camera would not place exactly on a pixel centre).
    """
    if rng is not None:
        center_px = (center_px[0] + rng.uniform(-0.5, 0.5), center_px[1] + rng.uniform(-0.5, 0.5))
    src = image
    if gsd_ratio > 1.5:
        sigma = 0.5 * math.sqrt(gsd_ratio**2 - 1.0)
        src = cv2.GaussianBlur(image, (0, 0), sigmaX=sigma, borderType=cv2.BORDER_REFLECT)
    m = view_matrix(center_px, heading_deg, gsd_ratio, out_size, tilt_deg)
    return cv2.warpPerspective(
        src,
        m,
        (out_size, out_size),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REFLECT,
    )


def world_to_source(transform: Affine) -> np.ndarray:
    """3 x 3 homography from world (x, y, 1) to source pixels in OpenCV's convention (pixel i's centre at
    i; a raster transform's pixel coordinates put it at i + 0.5)."""
    inv = ~transform
    return np.array([[inv.a, inv.b, inv.c - 0.5], [inv.d, inv.e, inv.f - 0.5], [0.0, 0.0, 1.0]])


def camera_to_source(k: np.ndarray, rotation: np.ndarray, centre: np.ndarray, transform: Affine) -> np.ndarray:
    """3 x 3 homography from output pixels (OpenCV convention) to source pixels of the raster with
    `transform`, for a pinhole camera with intrinsics `k` at world point `centre` (x, y, height above
    the ground plane) rotated by `rotation` (camera -> world, app/geo/attitude.py)."""
    return world_to_source(transform) @ np.linalg.inv(ground_to_image(k, rotation, centre))


def source_scale(to_source: np.ndarray, pixel: tuple[float, float]) -> float:
    """Source pixels per output pixel (square root of the local area ratio) at output `pixel`."""
    u, v = pixel

    def at(du: float, dv: float) -> np.ndarray:
        q = to_source @ np.array([u + du, v + dv, 1.0])
        return q[:2] / q[2]

    o = at(0.0, 0.0)
    jac = np.column_stack([at(1.0, 0.0) - o, at(0.0, 1.0) - o])
    return math.sqrt(abs(float(np.linalg.det(jac))))


def render_camera(image: np.ndarray, to_source: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The (width, height) = `size` view of `image` through `to_source` (output px -> source px, e.g.
    ``camera_to_source``). Source pixels outside the raster are filled by reflection; when the view is
    coarser than the source at its centre (more than 1.5 source px per output px) the source is
    pre-blurred for that scale to avoid aliasing."""
    w, h = size
    src = image
    ratio = source_scale(to_source, ((w - 1) / 2.0, (h - 1) / 2.0))
    if ratio > 1.5:
        sigma = 0.5 * math.sqrt(ratio**2 - 1.0)
        src = cv2.GaussianBlur(image, (0, 0), sigmaX=sigma, borderType=cv2.BORDER_REFLECT)
    return cv2.warpPerspective(src, to_source, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_REFLECT)


def perturb_photometric(img: np.ndarray, rng: np.random.Generator, strength: float = 1.0) -> np.ndarray:
    """Camera-like degradations of a uint8 RGB image; ``strength`` in [0, 1] scales all of them.

    Applied in order: exposure/gamma and per-channel colour gain, contrast, small occluders
    (cloud-like bright or shadow-like dark blobs), defocus/motion blur, sensor noise, JPEG artefacts.
    """
    s = float(np.clip(strength, 0.0, 1.0))
    out = img.astype(np.float32) / 255.0
    gamma = math.exp(rng.normal(0.0, 0.25 * s))
    gain = np.exp(rng.normal(0.0, 0.12 * s, size=3)).astype(np.float32) * math.exp(rng.normal(0, 0.2 * s))
    out = np.clip(out, 0, 1) ** gamma * gain
    mean = out.mean(axis=(0, 1), keepdims=True)
    out = (out - mean) * math.exp(rng.normal(0.0, 0.2 * s)) + mean
    h, w = out.shape[:2]
    for _ in range(rng.poisson(1.0 * s)):
        mask = np.zeros((h, w), np.float32)
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        axes = (int(rng.integers(2, max(3, w // 6))), int(rng.integers(2, max(3, h // 6))))
        cv2.ellipse(mask, centre, axes, float(rng.uniform(0, 180)), 0, 360, 1.0, -1)
        mask = cv2.GaussianBlur(mask, (0, 0), sigmaX=max(1.0, axes[0] / 3))[..., None]
        tone = 1.0 if rng.random() < 0.5 else 0.1
        out = out * (1 - 0.8 * mask) + 0.8 * mask * tone
    if rng.random() < 0.7 * s:
        if rng.random() < 0.5:
            out = cv2.GaussianBlur(out, (0, 0), sigmaX=rng.uniform(0.3, 1.5 * s + 0.3))
        else:
            length = int(rng.integers(3, 3 + int(6 * s) + 1))
            kernel: np.ndarray = np.zeros((length, length), np.float32)
            kernel[length // 2, :] = 1.0 / length
            rot = cv2.getRotationMatrix2D(((length - 1) / 2, (length - 1) / 2), rng.uniform(0, 180), 1.0)
            kernel = cv2.warpAffine(kernel, rot, (length, length))
            out = cv2.filter2D(out, -1, kernel / max(kernel.sum(), 1e-6))
    out = out + rng.normal(0.0, rng.uniform(0.0, 0.03 * s), size=out.shape).astype(np.float32)
    res = np.clip(out * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if rng.random() < 0.8 * s:
        quality = int(rng.integers(max(10, int(95 - 70 * s)), 96))
        ok, buf = cv2.imencode(".jpg", res, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if ok:
            # not None: the buffer is the JPEG imencode just produced
            res = cast(np.ndarray, cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)).reshape(res.shape)
    return res
