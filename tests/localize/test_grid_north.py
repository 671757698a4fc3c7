"""Headings cross between true north and grid north: a map at the edge of a UTM zone, where they differ by
2.2 degrees. The station's heading is from true north, the frame is normalised to the map's grid, and the
fix reports true north again."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from affine import Affine
from support import NAIP_2012, ingest, make_settings, naip_rgb, write_geotiff

from app.config import Settings
from app.geo.grid import from_wgs84
from app.localize import engine as engine_module
from app.localize.engine import Engine
from app.localize.frame import Hypothesis, Telemetry, hypotheses
from app.runtime.encoder import Encoders
from app.sim.route import Pose
from app.store import Stores, open_stores

from .imagery import HFOV_DEG, Raster

EDGE_LON, EDGE_LAT = -96.0, 47.0  # the east edge of UTM zone 14 (central meridian 99 W)
CROP = (150, 120, 600, 480)  # col, row, width, height of the NAIP tile: 3 x 2.4 km at 5 m/px
GRID_HEADINGS = (35.0, 120.0, 205.0, 290.0)
GAMMA = 2.1951  # grid convergence there: the transverse Mercator series (tests/geo/test_convergence.py)


@pytest.fixture(scope="module")
def edge_map(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Raster]:
    """Real NAIP imagery georeferenced in UTM 14N so that its centre lies on the zone's east edge."""
    rgb = naip_rgb(CROP, NAIP_2012)
    x, y = from_wgs84("EPSG:32614", [EDGE_LON], [EDGE_LAT])
    transform = Affine(5.0, 0, float(x[0]) - 5.0 * CROP[2] / 2, 0, -5.0, float(y[0]) + 5.0 * CROP[3] / 2)
    path = write_geotiff(tmp_path_factory.mktemp("edge") / "edge.tif", rgb, "EPSG:32614", transform)
    return path, Raster(np.ascontiguousarray(rgb.transpose(1, 2, 0)), transform)


@pytest.fixture(scope="module")
def edge_engine(tmp_path_factory: pytest.TempPathFactory, model_dir: Path, encoders: Encoders,
                edge_map: tuple[Path, Raster]) -> Iterator[tuple[Engine, str]]:
    settings: Settings = make_settings(tmp_path_factory.mktemp("edge-data"), model_dir)
    stores: Stores = open_stores(settings)
    region, job = ingest(stores, settings, encoders, edge_map[0], "zone-edge", altitude_m_min=380.0,
                         altitude_m_max=480.0)
    assert job.state == "succeeded", job.error
    yield Engine(settings, stores.regions, encoders), region.id
    stores.close()


def poses(raster: Raster) -> list[Pose]:
    """A few places inside the map, each flown at another grid heading."""
    t = raster.transform
    cx, cy = t.c + 5.0 * CROP[2] / 2, t.f - 5.0 * CROP[3] / 2
    offsets = [(-400.0, 300.0), (350.0, 250.0), (-300.0, -350.0), (400.0, -300.0)]
    return [Pose(0.0, cx + dx, cy + dy, 430.0, h) for (dx, dy), h in zip(offsets, GRID_HEADINGS, strict=True)]


def turn(a: float, b: float) -> float:
    """Signed smallest angle from b to a, degrees."""
    return (a - b + 180.0) % 360.0 - 180.0


def test_one_shot_headings_come_back_from_true_north(edge_engine: tuple[Engine, str], edge_map: tuple[Path, Raster],
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    engine, region_id = edge_engine
    normalised: list[float | None] = []  # the heading each frame was normalised with (grid north up)

    def spy(rgb: np.ndarray, telemetry: Telemetry, *args: Any, **kwargs: Any) -> list[Hypothesis]:
        normalised.append(telemetry.heading_deg)
        return hypotheses(rgb, telemetry, *args, **kwargs)

    monkeypatch.setattr(engine_module, "hypotheses", spy)
    gamma = GAMMA
    assert engine.cache.get(region_id).convergence_deg() == pytest.approx(GAMMA, abs=1e-3)
    rng, tilt_rng = np.random.default_rng(5), np.random.default_rng(6)
    raster = edge_map[1]
    measured, told = [], []
    for pose in poses(raster):
        rgb, imu = raster.tilted_frame(pose, rng, tilt_rng)  # in the map's grid: its top faces grid bearing pose.heading_deg
        tilt = {"roll_deg": imu.roll_deg, "pitch_deg": imu.pitch_deg}
        free = engine.localize(region_id, rgb, Telemetry(altitude_m=430.0, hfov_deg=HFOV_DEG, **tilt))
        given = engine.localize(region_id, rgb, Telemetry(altitude_m=430.0, hfov_deg=HFOV_DEG, **tilt,
                                                          heading_deg=(pose.heading_deg + gamma) % 360.0))
        for fix in (free, given):
            assert fix.status == "ok" and fix.x is not None and fix.y is not None
            assert math.hypot(fix.x - pose.x, fix.y - pose.y) < 15.0
        measured.append(turn(free.heading_deg or 0.0, pose.heading_deg))
        told.append(turn(given.heading_deg or 0.0, pose.heading_deg))
    # the engine measured the grid heading itself; the fix reports it from true north: grid + 2.2 degrees
    assert float(np.mean(measured)) == pytest.approx(gamma, abs=0.6), measured
    assert max(abs(m - gamma) for m in measured) < 1.5, measured
    # a true heading given by the station is turned to grid north for the normalisation, and comes back as sent
    assert normalised[1::2] == pytest.approx([p.heading_deg for p in poses(raster)], abs=1e-3)
    assert normalised[0::2] == [None] * len(GRID_HEADINGS)
    assert float(np.mean(told)) == pytest.approx(gamma, abs=0.3), told


def test_a_stream_reports_true_north_heading_and_velocity(edge_engine: tuple[Engine, str],
                                                          edge_map: tuple[Path, Raster]) -> None:
    engine, region_id = edge_engine
    raster = edge_map[1]
    gamma = GAMMA
    grid_heading, speed, fps = 60.0, 30.0, 2.0
    t = raster.transform
    x0, y0 = t.c + 5.0 * CROP[2] / 2 - 600.0, t.f - 5.0 * CROP[3] / 2 - 300.0
    step = speed / fps
    rng = np.random.default_rng(9)
    sid, session = engine.open_session(region_id, camera_yaw_offset_deg=15.0)
    normalised: list[float | None] = []
    plain = session._hypotheses

    def spy(ctx: Any, rgb: np.ndarray, telemetry: Telemetry, t: float) -> list[Hypothesis]:
        normalised.append(telemetry.heading_deg)
        return plain(ctx, rgb, telemetry, t)

    session._hypotheses = spy  # type: ignore[method-assign]
    results = []
    for i in range(18):
        pose = Pose(i / fps, x0 + i * step * math.sin(math.radians(grid_heading)),
                    y0 + i * step * math.cos(math.radians(grid_heading)), 430.0, grid_heading)
        telemetry = Telemetry(altitude_m=430.0, hfov_deg=HFOV_DEG, heading_deg=grid_heading + gamma,
                              time_usec=1_800_000_000_000_000 + i * 500_000)
        results.append(session.process(raster.frame(pose, rng), telemetry, pose.t))
    engine.close_session(sid)
    assert normalised == pytest.approx([grid_heading] * len(results), abs=0.02)  # true -> grid at the frame
    tracked = [r for r in results if r.state == "tracking"]
    assert len(tracked) >= 10
    assert session.heading_est is not None and session.heading_deg is not None
    assert turn(session.heading_deg, session.heading_est) == pytest.approx(gamma, abs=0.01)
    assert turn(session.heading_deg, grid_heading + gamma) == pytest.approx(0.0, abs=1.0)
    moving = [r.fix for r in tracked if r.fix.velocity_mps is not None]
    assert len(moving) >= 5
    last = moving[-1].velocity_mps
    assert last is not None
    course = math.degrees(math.atan2(last["east"], last["north"]))
    assert turn(course, grid_heading + gamma) == pytest.approx(0.0, abs=4.0)  # true course, not grid
    assert math.hypot(last["east"], last["north"]) == pytest.approx(speed, abs=4.0)
    for r in tracked:
        assert r.fix.heading_deg is not None and r.fix.yaw_deg is not None
        assert r.fix.yaw_deg == pytest.approx((r.fix.heading_deg - 15.0) % 360.0, abs=1e-3)
