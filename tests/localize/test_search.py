"""Retrieval and one-shot localization over the ingested 2012 NAIP map, frames from 2020."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.geo.grid import to_wgs84
from app.localize.context import RegionContext
from app.localize.engine import Engine, Prior
from app.localize.frame import Telemetry
from app.localize.oneshot import prior_box
from app.runtime.encoder import Encoders
from app.runtime.pca import project

from .imagery import HFOV_DEG, Raster, noise_image

WITHIN_M = 25.0


def _cell_crop(ctx: RegionContext, row: int, col: int) -> np.ndarray:
    """The working-raster pixels of one grid cell (what ingestion encoded for it)."""
    x0, y0 = ctx.grid.cell_origin_px(row, col)
    n = ctx.grid.cell_px
    return ctx.rgb(x0, y0, x0 + n, y0 + n)


def test_region_layout_matches_the_map(ctx: RegionContext) -> None:
    g = ctx.grid
    assert (g.width, g.height, g.gsd_m) == (934, 723, 5.0)
    assert (g.cell_px, g.stride_px) == (88, 22)  # 440 m cells, 110 m stride for 380-480 m altitudes
    assert ctx.cells is not None and len(ctx.cells.xy) == g.rows * g.cols == 1131
    assert ctx.altitude_range_m == (380.0, 480.0)


def test_a_cells_own_crop_retrieves_that_cell_first(ctx: RegionContext, encoders: Encoders) -> None:
    rng = np.random.default_rng(0)
    picks = [(int(rng.integers(ctx.grid.rows)), int(rng.integers(ctx.grid.cols))) for _ in range(12)]
    vectors = encoders.baseline.encode([_cell_crop(ctx, r, c) for r, c in picks])
    for (row, col), query in zip(picks, project(ctx.pca, vectors), strict=True):
        hits = ctx.search(query, 5)
        assert len(hits) == 5
        assert (hits[0].cell.row, hits[0].cell.col) == (row, col)
        assert hits[0].distance < 1e-3
        assert [h.distance for h in hits] == sorted(h.distance for h in hits)


def test_a_prior_box_restricts_the_results(ctx: RegionContext, encoders: Encoders) -> None:
    grid = ctx.grid
    cx, cy = grid.px_to_crs(*grid.cell_center_px(10, 12))
    rows, cols = prior_box(ctx, float(cx), float(cy), 250.0)  # 250 m: a bit more than two strides
    assert rows[0] <= 10 <= rows[1] and cols[0] <= 12 <= cols[1]
    assert rows[1] - rows[0] <= 6 and cols[1] - cols[0] <= 6
    # a query of a far cell, searched inside the box, only returns cells of the box
    query = project(ctx.pca, encoders.baseline.encode([_cell_crop(ctx, 0, 0)]))[0]
    hits = ctx.search(query, 10, rows=rows, cols=cols)
    assert len(hits) == 10
    assert all(rows[0] <= h.cell.row <= rows[1] and cols[0] <= h.cell.col <= cols[1] for h in hits)
    assert (hits[0].cell.row, hits[0].cell.col) != (0, 0)


def test_one_shot_fixes_of_2020_frames_land_on_the_2012_map(engine: Engine, region_id: str,
                                                            map_2020: Raster) -> None:
    rng = np.random.default_rng(0)
    results = []
    for _ in range(10):
        pose = map_2020.random_pose(rng)
        fix = engine.localize(region_id, map_2020.frame(pose, rng),
                              Telemetry(pose.altitude_m, pose.heading_deg, HFOV_DEG))
        err = math.hypot(fix.x - pose.x, fix.y - pose.y) if fix.x is not None else math.inf
        results.append((err, fix))
    errors = np.array([e for e, _ in results])
    share = float(np.mean(errors < WITHIN_M))
    good = errors[errors < WITHIN_M]
    wrong_conf = [f.confidence for e, f in results if e >= WITHIN_M]
    print(f"one-shot 2020 -> 2012: {share:.0%} within {WITHIN_M:g} m, median {np.median(good):.1f} m "
          f"of those; wrong fixes' confidence {np.round(wrong_conf, 2).tolist()}")
    assert share >= 0.8
    assert np.median(good) < 10.0
    assert all(c < 0.5 for c in wrong_conf)  # a wrong place never comes back confident
    for err, fix in results:
        if err < WITHIN_M:
            assert fix.status in ("ok", "ambiguous") and fix.altitude_m is not None
            assert fix.uncertainty_m is not None and fix.uncertainty_m < 4 * WITHIN_M


def test_a_prior_keeps_the_fix_near_it(engine: Engine, ctx: RegionContext, region_id: str,
                                       map_2020: Raster) -> None:
    rng = np.random.default_rng(4)
    pose = map_2020.random_pose(rng)
    lon, lat = to_wgs84(ctx.crs, [pose.x + 60.0], [pose.y - 40.0])  # a prior 72 m off the truth
    fix = engine.localize(region_id, map_2020.frame(pose, rng), Telemetry(pose.altitude_m, pose.heading_deg),
                          Prior(float(lat[0]), float(lon[0]), 300.0))
    assert fix.x is not None and fix.y is not None
    print(f"with a 300 m prior: error {math.hypot(fix.x - pose.x, fix.y - pose.y):.1f} m")
    assert math.hypot(fix.x - pose.x, fix.y - pose.y) < WITHIN_M
    for cand in fix.candidates:  # every retrieved cell lies in the prior's box
        assert math.hypot(cand.x - pose.x - 60.0, cand.y - pose.y + 40.0) < 300.0 + 2 * ctx.grid.cell_px * 5.0


@pytest.mark.parametrize("telemetry", [Telemetry(430.0, 10.0, HFOV_DEG), Telemetry()], ids=["telemetry", "none"])
def test_noise_finds_no_match(engine: Engine, region_id: str, telemetry: Telemetry) -> None:
    fix = engine.localize(region_id, noise_image(np.random.default_rng(5)), telemetry)
    print(f"noise: {fix.status}, confidence {fix.confidence:.3f}, score {fix.score:.3f}")
    assert fix.status == "no_match" or fix.confidence < 0.1
    assert fix.score < 0.16
