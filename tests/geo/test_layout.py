"""The layout rule: working GSD, cell size and stride for given map resolutions and altitudes."""

from __future__ import annotations

import math

import pytest

from app.errors import InvalidInput
from app.geo.camera import footprint_m, frame_gsd_m
from app.geo.layout import choose_layout

FOOT_60 = 2 * 60 * math.tan(math.radians(30))  # 69.28 m: the frame footprint at 60 m with a 60 degree FOV
FOOT_380 = 2 * 380 * math.tan(math.radians(30))  # 438.79 m


def test_camera_footprint_and_gsd() -> None:
    assert footprint_m(60, 60) == pytest.approx(69.282, abs=1e-3)
    assert footprint_m(100, 90) == pytest.approx(200.0)
    assert frame_gsd_m(380, 60, 256) == pytest.approx(1.714, abs=1e-3)


def test_5m_map_default_altitudes() -> None:
    layout = choose_layout(5.0)
    # the map is coarser than needed: keep 5 m; the 69 m footprint is under 64 px, so 64 px cells
    assert layout.gsd_m == 5.0
    assert layout.cell_size_m == pytest.approx(320.0)
    assert layout.stride_m == pytest.approx(80.0)


def test_5m_map_high_altitudes() -> None:
    layout = choose_layout(5.0, altitude_m_min=380, altitude_m_max=480)
    assert layout.gsd_m == 5.0
    assert layout.cell_size_m == pytest.approx(FOOT_380) == pytest.approx(438.786, abs=1e-3)
    assert layout.stride_m == pytest.approx(FOOT_380 / 4)


def test_10cm_map_default_altitudes() -> None:
    layout = choose_layout(0.1)
    # 0.1 m/px is finer than the smallest frame needs (69.28 m over 256 px = 0.2706 m/px)
    assert layout.gsd_m == pytest.approx(FOOT_60 / 256) == pytest.approx(0.27063, abs=1e-5)
    assert layout.cell_size_m == pytest.approx(FOOT_60)
    assert layout.cell_size_m / layout.gsd_m == pytest.approx(256)
    assert layout.stride_m == pytest.approx(FOOT_60 / 4)


def test_10cm_map_high_altitudes() -> None:
    layout = choose_layout(0.1, altitude_m_min=380, altitude_m_max=480)
    assert layout.gsd_m == pytest.approx(FOOT_380 / 256) == pytest.approx(1.71401, abs=1e-5)
    assert layout.cell_size_m == pytest.approx(FOOT_380)
    assert layout.stride_m == pytest.approx(109.697, abs=1e-3)


def test_explicit_values_win() -> None:
    layout = choose_layout(5.0, gsd_m=2.0, cell_size_m=320, stride_m=160)
    assert (layout.gsd_m, layout.cell_size_m, layout.stride_m) == (2.0, 320, 160)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(altitude_m_min=100, altitude_m_max=50), "altitude"),
        (dict(altitude_m_min=0), "altitude"),
        (dict(stride_m=500, cell_size_m=320), "larger than cell_size_m"),
        (dict(cell_size_m=30), "fewer than 8 pixels"),
        (dict(gsd_m=-1), "gsd_m must be positive"),
    ],
)
def test_bad_layouts_are_refused(kwargs: dict[str, float], message: str) -> None:
    with pytest.raises(InvalidInput, match=message):
        choose_layout(5.0, **kwargs)
