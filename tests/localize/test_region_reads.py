"""Region reads per frame: one freshness check of the region row, and every search on the context's generation."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from affine import Affine
from support import DEMO_ALTITUDES, ingest

from app.config import Settings
from app.localize.engine import Engine
from app.localize.frame import Telemetry, decode_image
from app.localize.session import StreamFix, StreamSession
from app.runtime.encoder import Encoders
from app.sim.flight import Camera, render_flight
from app.sim.route import RouteSpec, make_route
from app.store import Stores, open_stores
from app.store.models import Neighbour, Region
from app.store.regions import SqliteRegionStore

from .imagery import HFOV_DEG, Raster, noise_image

ALTITUDE_ONLY = Telemetry(altitude_m=430.0, hfov_deg=HFOV_DEG)  # twelve heading hypotheses: twelve searches


class CountingStore(SqliteRegionStore):
    """The real store, counting every read of a region row and recording the generation of every search."""

    def __init__(self, real: SqliteRegionStore) -> None:
        super().__init__(real.db)
        self.region_reads = 0
        self.searches: list[int] = []
        self.before_search: Callable[[], None] | None = None

    def get_region(self, region_id: str) -> Region:
        self.region_reads += 1
        return super().get_region(region_id)

    def search(self, region_id: str, generation: int, query: np.ndarray, k: int,
               rows: tuple[int, int] | None = None, cols: tuple[int, int] | None = None) -> list[Neighbour]:
        self.searches.append(generation)
        if self.before_search is not None:
            self.before_search()
        return super().search(region_id, generation, query, k, rows=rows, cols=cols)

    def reset(self) -> None:
        self.region_reads, self.searches = 0, []


def _frame(store: CountingStore, session: StreamSession, rgb: np.ndarray, telemetry: Telemetry,
           t: float) -> tuple[StreamFix, int, list[int]]:
    """Process one frame; returns its result, its region reads and the generations it searched."""
    store.reset()
    result = session.process(rgb, telemetry, t)
    return result, store.region_reads, list(store.searches)


@pytest.fixture(scope="module")
def counted(naip_region: tuple[Settings, Region], encoders: Encoders) -> Iterator[tuple[CountingStore, Engine]]:
    """An engine over the shared NAIP region whose store counts (its own connection; nothing is written)."""
    stores = open_stores(naip_region[0])
    store = CountingStore(stores.regions)
    yield store, Engine(naip_region[0], store, encoders)
    stores.close()


def test_tracked_and_relocalizing_frames_read_the_region_once(counted: tuple[CountingStore, Engine],
                                                              naip_region: tuple[Settings, Region],
                                                              map_2020: Raster) -> None:
    store, engine = counted
    region = naip_region[1]
    t = map_2020.transform
    w, h = map_2020.rgb.shape[1] * t.a, map_2020.rgb.shape[0] * -t.e
    spec = RouteSpec((t.c + 400, t.c + w - 400), (t.f - h + 400, t.f - 400), length_m=150.0, speed_mps=30.0,
                     fps=2.0, altitude_m=DEMO_ALTITUDES, seed=3)
    frames = list(render_flight(map_2020.rgb, t, make_route(spec)[:10], Camera(width_px=256, hfov_deg=HFOV_DEG), seed=3))
    session_id, session = engine.open_session(region.id)  # loads the context: later frames find it cached
    try:
        seen: dict[str, list[tuple[int, list[int]]]] = {}
        for f in frames:
            before = session.state
            _, reads, searched = _frame(store, session, decode_image(f.jpeg),
                                        Telemetry(f.altitude_m, f.heading_deg, HFOV_DEG), f.pose.t)
            seen.setdefault(before, []).append((reads, searched))
        rng = np.random.default_rng(1)
        _, reads, searched = _frame(store, session, noise_image(rng), ALTITUDE_ONLY, 10.0)  # tracked, on noise
        seen["tracking"].append((reads, searched))
    finally:
        engine.close_session(session_id)
    print({state: [(r, len(s)) for r, s in rows] for state, rows in seen.items()})
    assert "initializing" in seen and "tracking" in seen
    for rows in seen.values():
        for reads, searched in rows:
            assert reads <= 1
            assert set(searched) <= {region.generation}
    assert any(searched for reads, searched in seen["initializing"])  # relocalization searched the cells
    relocalizing = StreamSession(region.id, engine.cache, store, HFOV_DEG, engine.config)
    _, reads, searched = _frame(store, relocalizing, noise_image(np.random.default_rng(2)), ALTITUDE_ONLY, 0.0)
    assert reads == 1 and len(searched) >= 12 and set(searched) == {region.generation}
    store.reset()
    engine.localize(region.id, noise_image(np.random.default_rng(3)), ALTITUDE_ONLY)  # a one-shot fix
    assert store.region_reads == 1 and len(store.searches) >= 12 and set(store.searches) == {region.generation}


@pytest.fixture
def own_region(settings: Settings, stores: Stores, encoders: Encoders, crop_tif: Path) -> Region:
    """A small region of its own (a NAIP crop), which the test may publish new generations of."""
    region, job = ingest(stores, settings, encoders, crop_tif, "crop",
                         altitude_m_min=DEMO_ALTITUDES[0], altitude_m_max=DEMO_ALTITUDES[1])
    assert job.state == "succeeded", job.error
    return region


def _republish(stores: Stores, region: Region, generation: int) -> None:
    """Publish a copy of the published generation's cells, vectors and PCA as `generation` (new cell ids)."""
    regions = stores.regions
    cells = regions.cells(region.id)
    regions.write_cells(region.id, generation, cells, regions.cell_vectors(region.id, [c.id for c in cells]))
    regions.save_pca(region.id, generation, regions.load_pca(region.id))
    regions.publish_generation(region.id, generation, str(region.raster_path), model_version=region.model_version)


def test_a_publish_switches_the_next_frame_wholly_to_the_new_generation(
    own_region: Region, settings: Settings, stores: Stores, encoders: Encoders
) -> None:
    region = own_region
    store = CountingStore(stores.regions)
    engine = Engine(settings, store, encoders)
    _, session = engine.open_session(region.id)
    rng = np.random.default_rng(4)
    _, _, searched = _frame(store, session, noise_image(rng), ALTITUDE_ONLY, 0.0)
    assert session.generation == 1 and len(searched) >= 12 and set(searched) == {1}
    old_ids = {c.id for c in stores.regions.cells(region.id)}

    _republish(stores, region, 2)  # between two frames
    _, _, searched = _frame(store, session, noise_image(rng), ALTITUDE_ONLY, 0.5)
    assert session.generation == 2 and len(session.window.entries) == 1  # the old generation's vectors are gone
    assert len(searched) >= 12 and set(searched) == {2}
    ctx = engine.cache.get(region.id)
    assert ctx.generation == 2 and not {c.id for c in stores.regions.cells(region.id)} & old_ids
    assert ctx.cells is not None and ctx.search(ctx.cells.vectors[0], 3)[0].cell.id not in old_ids

    published: list[int] = []

    def publish_once() -> None:  # a publish in the middle of a frame, right before its first search
        if not published:
            _republish(stores, stores.regions.get_region(region.id), 3)
            published.append(3)

    store.before_search = publish_once
    _, _, searched = _frame(store, session, noise_image(rng), ALTITUDE_ONLY, 1.0)
    store.before_search = None
    assert published == [3] and len(searched) >= 12 and set(searched) == {2}  # the frame stays on its generation
    _, reads, searched = _frame(store, session, noise_image(rng), ALTITUDE_ONLY, 1.5)
    assert session.generation == 3 and set(searched) == {3}
    _, reads, searched = _frame(store, session, noise_image(rng), ALTITUDE_ONLY, 2.0)
    assert reads == 1 and set(searched) == {3}


def test_a_generation_on_another_grid_starts_the_odometry_afresh(
    own_region: Region, settings: Settings, stores: Stores, encoders: Encoders, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The frames a stream keeps for its odometry (the previous one, the key) are normalised to the grid they came
    on: a new generation on the same grid (an adaptation) keeps them, one on another grid (a re-ingest at another
    GSD) drops them, so no step compares frames of two grids."""
    engine = Engine(settings, stores.regions, encoders)
    _, session = engine.open_session(own_region.id)
    steps: list[int] = []
    keyed_shift = session._keyed.shift
    monkeypatch.setattr(session._keyed, "shift", lambda *a, **k: steps.append(1) or keyed_shift(*a, **k))
    rng = np.random.default_rng(5)
    session.process(noise_image(rng), ALTITUDE_ONLY, 0.0)
    assert session._previous is not None
    key = session._previous.image
    session._keyed.anchor(key)
    _republish(stores, own_region, 2)  # the same raster: the same grid
    session.process(noise_image(rng), ALTITUDE_ONLY, 0.5)
    assert session.generation == 2 and steps == [1]  # the step from the old generation's frame was measured
    ctx = session.context
    assert ctx is not None
    session._keyed.anchor(key)
    coarser = replace(ctx, region=replace(ctx.region, generation=3),
                      grid=replace(ctx.grid, transform=ctx.grid.transform @ Affine.scale(2.0)))
    session._switch_generation(coarser)  # the session's context is still the last frame's, on the old grid
    assert session.generation == 3 and session._previous is None and session._previous_t is None
    assert session._keyed.key is None and session._keyed.restart  # the next frame starts a new chain
