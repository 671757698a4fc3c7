"""Conventions of the frame renderer: heading, scale, tilt, photometric perturbation."""

from __future__ import annotations

import numpy as np

from app.sim.render import perturb_photometric, render_view, view_matrix


def _marker_image() -> np.ndarray:
    img = np.zeros((201, 201, 3), np.uint8)
    img[60:80, 90:111] = 255  # a white block 30 px north of the centre (100, 100)
    return img


def _brightest(view: np.ndarray) -> tuple[float, float]:
    ys, xs = np.nonzero(view[..., 0] > 128)
    return float(xs.mean()), float(ys.mean())


def test_north_up_keeps_the_marker_above_the_centre() -> None:
    view = render_view(_marker_image(), (100.0, 100.0), 0.0, 1.0, 101)
    x, y = _brightest(view)
    assert abs(x - 50) < 1.0 and abs(y - 20) < 1.0


def test_heading_east_puts_north_on_the_left() -> None:
    # the top of the frame faces east, so north (the marker) appears on the left
    view = render_view(_marker_image(), (100.0, 100.0), 90.0, 1.0, 101)
    x, y = _brightest(view)
    assert abs(x - 20) < 1.0 and abs(y - 50) < 1.0


def test_gsd_ratio_shrinks_the_scene() -> None:
    view = render_view(_marker_image(), (100.0, 100.0), 0.0, 2.0, 101)
    x, y = _brightest(view)
    assert abs(x - 50) < 1.0 and abs(y - 35) < 1.0  # 30 source px north = 15 output px


def test_view_matrix_footprint_and_tilt() -> None:
    m = view_matrix((500.0, 400.0), 0.0, 3.0, 65)
    corners = m @ np.array([[0, 0, 1], [64, 64, 1]], float).T
    assert np.allclose(corners[:2].T, [[404.0, 304.0], [596.0, 496.0]])
    tilted = view_matrix((500.0, 400.0), 0.0, 3.0, 65, tilt_deg=(5.0, 0.0))
    centre = tilted @ np.array([32.0, 32.0, 1.0])
    assert np.allclose(centre[:2] / centre[2], (500.0, 400.0))
    top = tilted @ np.array([32.0, 0.0, 1.0])
    bottom = tilted @ np.array([32.0, 64.0, 1.0])
    # a pitched camera sees the two halves of the frame at different scales
    assert abs(abs(top[1] / top[2] - 400.0) - abs(bottom[1] / bottom[2] - 400.0)) > 1.0


def test_perturb_is_seeded_and_bounded() -> None:
    rng_img = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    a = perturb_photometric(rng_img, np.random.default_rng(5), 1.0)
    b = perturb_photometric(rng_img, np.random.default_rng(5), 1.0)
    assert a.dtype == np.uint8 and a.shape == (64, 64, 3)
    assert np.array_equal(a, b)
    mild = np.abs(perturb_photometric(rng_img, np.random.default_rng(2), 0.0).astype(int) - rng_img).mean()
    strong = np.abs(a.astype(int) - rng_img).mean()
    assert mild < 1.0 < strong
