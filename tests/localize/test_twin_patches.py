"""A map with two identical patches: a flight over one of them cannot tell which it is. The stream must not
lock (no `tracking`, nothing vouched for) while the frame sees only the patch, and must lock on the right copy
once the frame sees what lies around it."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from affine import Affine
from support import NAIP_2012, ingest, make_settings, naip_rgb, write_geotiff

from app.localize.engine import Engine
from app.localize.frame import Telemetry
from app.runtime.encoder import Encoders
from app.sim.flight import Camera, render_frame
from app.sim.route import Pose
from app.store import open_stores

from .imagery import HFOV_DEG, Raster

GSD = 5.0
CROP = (0, 100, 934, 500)  # col, row, width, height of the NAIP tile
PATCH = 260  # px: the copied square (1.3 km)
A, B = (40, 120), (600, 120)  # top-left corners (col, row) of the original and of its copy
ALTITUDE = 430.0  # footprint about 500 m (100 px) across
SPEED = 30.0  # m per frame, flying east out of patch A
FRAMES = 50


@pytest.fixture(scope="module")
def twin_map(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Raster]:
    """Real NAIP imagery with the patch at A pasted over B."""
    rgb = naip_rgb(CROP, NAIP_2012).copy()  # bands, rows, cols
    (ac, ar), (bc, br) = A, B
    rgb[:, br:br + PATCH, bc:bc + PATCH] = rgb[:, ar:ar + PATCH, ac:ac + PATCH]
    transform = Affine(GSD, 0, 500_000.0, 0, -GSD, 5_200_000.0)
    path = write_geotiff(tmp_path_factory.mktemp("twin") / "twin.tif", rgb, "EPSG:32614", transform)
    return path, Raster(np.ascontiguousarray(rgb.transpose(1, 2, 0)), transform)


@pytest.fixture(scope="module")
def twin_engine(tmp_path_factory: pytest.TempPathFactory, model_dir: Path, encoders: Encoders,
                twin_map: tuple[Path, Raster]) -> Iterator[tuple[Engine, str]]:
    settings = make_settings(tmp_path_factory.mktemp("twin-data"), model_dir)
    stores = open_stores(settings)
    region, job = ingest(stores, settings, encoders, twin_map[0], "twins", altitude_m_min=380.0,
                         altitude_m_max=480.0)
    assert job.state == "succeeded", job.error
    yield Engine(settings, stores.regions, encoders), region.id
    stores.close()


def _inside_patch(x: float, t: Affine, half_m: float) -> bool:
    """Whether a frame centred at easting x (the flight keeps to the patch's middle row) sees only patch A."""
    left = t.c + A[0] * GSD
    return left + half_m <= x <= left + PATCH * GSD - half_m


def test_the_stream_waits_until_the_frame_leaves_the_twin_patches(twin_engine: tuple[Engine, str],
                                                                  twin_map: tuple[Path, Raster]) -> None:
    engine, region_id = twin_engine
    raster = twin_map[1]
    t = raster.transform
    half = ALTITUDE * math.tan(math.radians(HFOV_DEG / 2)) * math.sqrt(2)  # the footprint's half diagonal
    x0 = t.c + A[0] * GSD + half + 20.0
    y = t.f - (A[1] + PATCH / 2) * GSD
    camera = Camera(width_px=256, hfov_deg=HFOV_DEG)
    rng = np.random.default_rng(5)
    session_id, session = engine.open_session(region_id)
    inside, after = [], []
    try:
        for k in range(FRAMES):
            pose = Pose(float(k), x0 + SPEED * k, y, ALTITUDE, 90.0)
            rgb = render_frame(raster.rgb, t, pose, camera, rng)
            result = session.process(rgb, Telemetry(ALTITUDE, 90.0, HFOV_DEG), pose.t)
            fix = result.fix
            error = math.hypot(fix.x - pose.x, fix.y - pose.y) if fix.x is not None and fix.y is not None else math.inf
            (inside if _inside_patch(pose.x, t, half) else after).append((result.state, error))
    finally:
        engine.close_session(session_id)
    print(f"inside the patch: {inside}\nafter: {after}")
    assert len(inside) >= 8  # the flight does spend a while over the patch alone
    assert all(state != "tracking" for state, _ in inside)  # never vouched for while it cannot know
    tracking = [e for state, e in after if state == "tracking"]
    assert tracking, "it never locked after leaving the patch"
    first = next(i for i, (state, _) in enumerate(after) if state == "tracking")
    assert first <= 15
    assert max(tracking) < 30.0  # on copy A, not B 2.8 km east
