"""Grid convergence of a working CRS: the bearing of grid north from true north (true = grid + convergence)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rasterio.crs import CRS

from app.geo.grid import FastWgs84, from_wgs84, to_wgs84

UTM_14N = CRS.from_epsg(32614)  # central meridian 99 W; the zone spans 102 W to 96 W
E2_PRIME = 0.00673949674228  # WGS84 second eccentricity squared


def closed_form_deg(lon: float, lat: float, central_meridian: float) -> float:
    """Transverse Mercator convergence, series to the third order in the longitude difference."""
    dl, phi = math.radians(lon - central_meridian), math.radians(lat)
    eta2 = E2_PRIME * math.cos(phi) ** 2
    return math.degrees(dl * math.sin(phi) * (1 + dl**2 * math.cos(phi) ** 2 / 3 * (1 + 3 * eta2 + 2 * eta2**2)))


def wgs84_at(lon: float, lat: float, half_m: float = 2000.0) -> tuple[FastWgs84, float, float]:
    """The fitted transform of a 4 km square of UTM 14N centred on (lon, lat), and that centre's x, y."""
    x, y = from_wgs84(UTM_14N, [lon], [lat])
    cx, cy = float(x[0]), float(y[0])
    return FastWgs84(UTM_14N, (cx - half_m, cx + half_m), (cy - half_m, cy + half_m)), cx, cy


@pytest.mark.parametrize(("lon", "lat"), [(-96.0, 47.0), (-102.0, 47.0), (-96.0, 30.0), (-99.0, 47.0),
                                          (-99.1, 47.0)])
def test_convergence_matches_the_transverse_mercator_series(lon: float, lat: float) -> None:
    wgs84, x, y = wgs84_at(lon, lat)
    assert wgs84.convergence_deg(x, y) == pytest.approx(closed_form_deg(lon, lat, -99.0), abs=2e-4)


def test_at_the_zone_edge_grid_north_is_two_degrees_east_of_true_north() -> None:
    wgs84, x, y = wgs84_at(-96.0, 47.0)
    gamma = wgs84.convergence_deg(x, y)
    assert 2.18 < gamma < 2.21
    # independently of the formula: a step due true north, projected, has grid bearing -gamma
    xs, ys = from_wgs84(UTM_14N, [-96.0, -96.0], [47.0, 47.001])
    grid_bearing = math.degrees(math.atan2(xs[1] - xs[0], ys[1] - ys[0]))
    assert grid_bearing + gamma == pytest.approx(0.0, abs=1e-3)
    # and a step due grid north lands east of the meridian: true bearing +gamma
    lon, lat = to_wgs84(UTM_14N, [x, x], [y, y + 100.0])
    east = math.radians(lon[1] - lon[0]) * math.cos(math.radians(lat[0]))
    assert math.degrees(math.atan2(east, math.radians(lat[1] - lat[0]))) == pytest.approx(gamma, abs=0.01)


def test_no_convergence_on_the_central_meridian_or_in_a_lat_lon_grid() -> None:
    wgs84, x, y = wgs84_at(-99.0, 47.0)
    assert wgs84.convergence_deg(x, y) == pytest.approx(0.0, abs=1e-6)
    plate = FastWgs84(CRS.from_epsg(4326), (10.0, 10.1), (50.0, 50.1))  # "grid north" is the meridian itself
    assert plate.convergence_deg(10.05, 50.05, step_m=0.001) == pytest.approx(0.0, abs=1e-6)
    assert np.sign(wgs84_at(-97.0, 47.0)[0].convergence_deg(*wgs84_at(-97.0, 47.0)[1:])) == 1.0


def test_the_fitted_transform_agrees_with_proj_to_a_millimetre_over_its_square() -> None:
    wgs84, x, y = wgs84_at(-97.3, 46.8)
    assert not wgs84.exact
    rng = np.random.default_rng(4)
    for dx, dy in rng.uniform(-2000.0, 2000.0, (25, 2)):
        lon, lat = wgs84(x + dx, y + dy)
        want_lon, want_lat = to_wgs84(UTM_14N, [x + dx], [y + dy])
        # 1e-8 deg is about a millimetre on the ground
        assert (lon, lat) == pytest.approx((float(want_lon[0]), float(want_lat[0])), abs=1e-8)
