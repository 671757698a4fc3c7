"""The flight simulator's tilted pinhole camera: rendered pixels agree with `ground_to_image`."""

from __future__ import annotations

import math

import numpy as np
import pytest
from affine import Affine

from app.geo.attitude import Attitude, camera_matrix, camera_rotation, ground_point, ground_to_image, image_centre_offset_m
from app.geo.camera import footprint_m
from app.sim.attitude import LEVEL
from app.sim.flight import Camera, frame_geometry, render_frame
from app.sim.render import camera_to_source, view_matrix
from app.sim.route import Pose

GSD = 0.2  # m/px of the synthetic raster
SIDE = 3000  # px: 600 m square
TRANSFORM = Affine(GSD, 0.0, 400000.0, 0.0, -GSD, 6600000.0)
CAMERA = Camera(width_px=256, height_px=192, hfov_deg=60.0, k1=0.0, attitude=LEVEL)


def world_to_px(x: float, y: float) -> tuple[float, float]:
    """World metres -> raster pixel, OpenCV convention (pixel i's centre at i)."""
    px, py = ~TRANSFORM @ (x, y)
    return px - 0.5, py - 0.5


def raster_with_markers(points: list[tuple[float, float]], sigma_m: float = 1.2) -> np.ndarray:
    """A mid-grey raster with one Gaussian blob per point, each in a channel of its own (R, G, B)."""
    img = np.full((SIDE, SIDE, 3), 40.0, np.float32)
    yy, xx = np.mgrid[0:SIDE, 0:SIDE].astype(np.float32)
    for ch, (x, y) in enumerate(points):
        px, py = world_to_px(x, y)
        img[..., ch] += 200.0 * np.exp(-((xx - px) ** 2 + (yy - py) ** 2) / (2 * (sigma_m / GSD) ** 2))
    return np.clip(img, 0, 255).astype(np.uint8)


def blob_centre(frame: np.ndarray, ch: int) -> tuple[float, float]:
    """Intensity-weighted centroid of one channel's blob (the background removed)."""
    w = np.clip(frame[..., ch].astype(np.float64) - 60.0, 0.0, None)
    assert w.sum() > 0, "the marker is not in the frame"
    yy, xx = np.mgrid[0:frame.shape[0], 0:frame.shape[1]]
    return float((w * xx).sum() / w.sum()), float((w * yy).sum() / w.sum())


def project(h: np.ndarray, x: float, y: float) -> tuple[float, float]:
    q = h @ np.array([x, y, 1.0])
    return float(q[0] / q[2]), float(q[1] / q[2])


CENTRE = (400300.0, 6599700.0)  # the raster's middle


@pytest.mark.parametrize(("heading", "roll", "pitch", "altitude"),
                         [(37.0, 12.0, -8.0, 100.0), (250.0, -15.0, 10.0, 80.0), (120.0, 0.0, 18.0, 90.0)])
def test_a_tilted_frame_shows_the_ground_where_ground_to_image_puts_it(heading: float, roll: float, pitch: float,
                                                                        altitude: float) -> None:
    pose = Pose(0.0, CENTRE[0], CENTRE[1], altitude, heading)
    attitude = Attitude(roll, pitch)
    k = camera_matrix(256, 192, 60.0)
    rot = camera_rotation(heading, pitch, roll)
    cam_at = np.array([pose.x, pose.y, altitude])
    h = ground_to_image(k, rot, cam_at)
    # the image centre's ground point, from the attitude module on its own
    de, dn = image_centre_offset_m(altitude, heading, attitude)
    centre_ground = (pose.x + de, pose.y + dn)
    other = ground_point(k, rot, cam_at, (40.0, 150.0))  # an arbitrary pixel's ground point
    image = raster_with_markers([(pose.x, pose.y), centre_ground, other])
    frame = render_frame(image, TRANSFORM, pose, CAMERA, np.random.default_rng(0), photometric=0.0,
                         attitude=attitude)
    assert frame.shape == (192, 256, 3)
    nadir_px = project(h, pose.x, pose.y)
    assert 0 <= nadir_px[0] < 256 and 0 <= nadir_px[1] < 192, "pick poses whose nadir is in view"
    # the nadir lands where the homography puts it, the image centre's ground point on the principal point
    assert blob_centre(frame, 0) == pytest.approx(nadir_px, abs=0.25)
    assert blob_centre(frame, 1) == pytest.approx((127.5, 95.5), abs=0.25)
    assert blob_centre(frame, 2) == pytest.approx((40.0, 150.0), abs=0.25)
    # and the nadir is not the image centre: it is about altitude x tan(tilt) away
    assert math.hypot(de, dn) == pytest.approx(altitude * math.tan(math.radians(attitude.tilt_deg)), rel=1e-9)
    geometry = frame_geometry(pose, CAMERA, attitude)
    assert geometry.image_center == pytest.approx(centre_ground, abs=1e-6)


def test_a_level_camera_is_a_nadir_view_centred_on_the_truth() -> None:
    pose = Pose(0.0, CENTRE[0] + 13.3, CENTRE[1] - 7.1, 110.0, 65.0)
    image = raster_with_markers([(pose.x, pose.y), (pose.x + 20.0, pose.y)])
    frame = render_frame(image, TRANSFORM, pose, CAMERA, np.random.default_rng(0), photometric=0.0)
    assert blob_centre(frame, 0) == pytest.approx((127.5, 95.5), abs=0.5)
    # 20 m east at the nadir GSD, the image top facing 65 deg: east is 25 deg right of the image top
    gsd = footprint_m(110.0, 60.0) / 256
    th = math.radians(65.0)
    expected = (127.5 + 20.0 / gsd * math.cos(th), 95.5 - 20.0 / gsd * math.sin(th))
    assert blob_centre(frame, 1) == pytest.approx(expected, abs=0.7)
    geometry = frame_geometry(pose, CAMERA, Attitude())
    assert geometry.image_center == pytest.approx((pose.x, pose.y), abs=1e-9)
    # the same view as the training generator's nadir homography (the square canvas it is cropped from)
    to_src = camera_to_source(geometry.canvas_k, geometry.rotation, geometry.centre, TRANSFORM)
    ratio = footprint_m(110.0, 60.0) / 256 / GSD
    v = view_matrix(world_to_px(pose.x, pose.y), 65.0, ratio, 256)
    assert to_src / to_src[2, 2] == pytest.approx(v / v[2, 2], abs=1e-6)
