"""The engine over a region too large to hold: no cell arrays, no whole-map field, windows read on demand.

The bundled region is loaded with the limits set to zero, so that it takes the large-region path, and
compared with the same region loaded normally.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from app.config import Settings
from app.localize.config import ContextConfig, EngineConfig, WindowConfig
from app.localize.context import CELL_BYTES, RegionContext
from app.localize.correlate import orientation_field
from app.localize.engine import Engine
from app.localize.frame import Telemetry
from app.localize.window import SlidingWindow, WindowEntry
from app.runtime.encoder import Encoders
from app.store import Stores
from app.store.models import Region

from .imagery import HFOV_DEG, Raster

LARGE = replace(EngineConfig(), context=replace(ContextConfig(), cell_arrays_max_mb=0.0, global_field_max_px=0,
                                                raster_cache_mb=1.0),
                window=replace(WindowConfig(), nearest_k=2000))


@pytest.fixture(scope="module")
def large(naip_region: tuple[Settings, Region], naip_stores: Stores, encoders: Encoders) -> Engine:
    """An engine that treats the bundled region as one too large to hold."""
    return Engine(naip_region[0], naip_stores.regions, encoders, LARGE)


def test_a_large_region_holds_no_cells_and_no_field(large: Engine, region_id: str, ctx: RegionContext) -> None:
    big = large.cache.get(region_id)
    assert big.cells is None and big.global_field is None
    assert ctx.cells is not None and ctx.cells.nbytes == ctx.region.cells * CELL_BYTES
    assert big.raster.cache_bytes == 2**20


def test_its_windowed_field_is_the_field_of_the_same_pixels(large: Engine, region_id: str,
                                                             ctx: RegionContext) -> None:
    big = large.cache.get(region_id)
    whole = ctx.rgb(0, 0, ctx.grid.width, ctx.grid.height)
    for x0, y0, x1, y1 in ((0, 0, 300, 200), (500, 400, 2000, 2000), (-10, 100, 90, 400)):
        field, ox, oy = big.field(x0, y0, x1, y1)
        cx0, cy0 = max(0, x0), max(0, y0)
        assert (ox, oy) == (cx0, cy0)
        np.testing.assert_array_equal(field, orientation_field(whole[cy0:y1, cx0:x1]))
    assert big.raster.cached_bytes <= 2**20


def test_the_nearest_cells_vote_like_every_cell_when_k_covers_them(large: Engine, region_id: str,
                                                                    ctx: RegionContext) -> None:
    big = large.cache.get(region_id)
    assert ctx.cells is not None
    rng = np.random.default_rng(2)
    window = SlidingWindow()
    for i, cell in enumerate(rng.choice(len(ctx.cells.xy), 5, replace=False)):
        v = ctx.cells.vectors[cell] + rng.normal(0, 0.02, (ctx.cells.vectors.shape[1],)).astype(np.float32)
        window.push(WindowEntry(v / np.linalg.norm(v), float(ctx.cells.norms[cell]), (10.0 * i, 0.0), 0.0, 1.0))
    dense, nearest = ctx.vote(window), big.vote(window, LARGE)
    assert dense is not None and nearest is not None
    assert math.hypot(dense.x - nearest.x, dense.y - nearest.y) < 1e-3
    assert nearest.frames == dense.frames and nearest.weight == pytest.approx(dense.weight, rel=1e-4)


def test_one_shot_fixes_on_the_large_path_land_like_the_normal_ones(large: Engine, engine: Engine, region_id: str,
                                                                     map_2020: Raster) -> None:
    rng = np.random.default_rng(0)
    errors = {"normal": [], "large": []}  # type: dict[str, list[float]]
    for _ in range(6):
        pose = map_2020.random_pose(rng)
        frame = map_2020.frame(pose, rng)
        for name, eng in (("normal", engine), ("large", large)):
            fix = eng.localize(region_id, frame, Telemetry(pose.altitude_m, pose.heading_deg, HFOV_DEG))
            ok = fix.x is not None and fix.y is not None
            errors[name].append(math.hypot(fix.x - pose.x, fix.y - pose.y) if ok else math.inf)  # type: ignore[operator]
    print(f"one-shot errors, normal {np.round(errors['normal'], 1)} m, large path {np.round(errors['large'], 1)} m")
    within = {k: sum(e < 25.0 for e in v) for k, v in errors.items()}
    assert within["large"] >= within["normal"] - 1 and within["large"] >= 4
