"""Jobs that run out of attempts, concurrent loads of a cold region, regions too big for one SQL statement,
ingestion memory, and the input checks that used to end in a 500."""

from __future__ import annotations

import threading
import time
import tracemalloc
from pathlib import Path

import httpx
import numpy as np
import pytest
from affine import Affine
from support import ServerThread, enqueue_ingest, write_geotiff

from app.config import Settings
from app.localize.context import RegionCache
from app.runtime.encoder import Encoders
from app.store import Stores, open_stores
from app.store.models import Region
from workers.runner import Worker


def test_a_job_out_of_attempts_fails_its_region_and_cleans_up(settings: Settings, stores: Stores,
                                                              encoders: Encoders, small_geotiff: Path) -> None:
    upload = settings.files.uploads / "abandoned.tif"
    upload.parent.mkdir(parents=True)
    upload.write_bytes(small_geotiff.read_bytes())
    region_id, job = enqueue_ingest(stores, upload)
    with stores.db.tx() as c:  # its worker died on its last attempt, half-way through
        c.execute("UPDATE jobs SET state = 'running', worker_id = 'dead', attempts = ?, heartbeat_at = 0,"
                  " params = json_set(params, '$.keep_source', json('false')) WHERE id = ?",
                  (settings.job_max_attempts, job.id))
    stores.regions.set_region_state(region_id, "ingesting")
    scratch = settings.files.scratch(job.id)
    scratch.mkdir(parents=True)
    (scratch / "vectors.f32").write_bytes(bytes(4000))
    partial = settings.files.raster(region_id, 1)
    partial.parent.mkdir(parents=True)
    partial.write_bytes(b"partial")
    assert Worker(settings, stores, encoders).run_once() is None  # nothing left to run
    failed = stores.jobs.get_job(job.id)
    region = stores.regions.get_region(region_id)
    assert failed.state == "failed" and "giving up" in (failed.error or "")
    assert region.state == "failed" and region.error == failed.error
    assert not scratch.exists() and not partial.exists() and not upload.exists()


def test_a_cold_region_is_loaded_once_for_concurrent_callers(naip_region: tuple[Settings, Region],
                                                            encoders: Encoders, monkeypatch: pytest.MonkeyPatch) -> None:
    settings, region = naip_region
    stores = open_stores(settings)
    try:
        cache = RegionCache(stores.regions, encoders, (60.0, 150.0))
        loads = []
        original = RegionCache._load

        def counted(self: RegionCache, r: Region):  # noqa: ANN202
            loads.append(r.id)
            time.sleep(0.2)  # a slow load: every caller arrives while it runs
            return original(self, r)

        monkeypatch.setattr(RegionCache, "_load", counted)
        contexts: list[object] = []
        threads = [threading.Thread(target=lambda: contexts.append(cache.get(region.id))) for _ in range(20)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(60)
    finally:
        stores.close()
    assert len(contexts) == 20 and len({id(c) for c in contexts}) == 1
    assert loads == [region.id]


def test_vectors_of_a_region_over_250k_cells_load(settings: Settings, stores: Stores) -> None:
    """SQLite allows 250,000 variables in one statement here: one placeholder per cell failed above that."""
    region = stores.regions.create_region("huge", {})
    n = 250_001
    vectors = np.random.default_rng(0).standard_normal((n, 128)).astype(np.float32)
    with stores.db.tx() as c:  # written in bulk (as write_cells would, row by row, only slower)
        c.executemany("INSERT INTO cells (id, region_id, generation, cell_row, cell_col, x, y, lat, lon, norm)"
                      " VALUES (?, ?, 1, ?, ?, 0, 0, 0, 0, 1)",
                      ((i + 1, region.id, i // 1000, i % 1000) for i in range(n)))
        c.executemany("INSERT INTO cell_vectors (cell_id, part, embedding, cell_row, cell_col) VALUES (?, ?, ?, ?, ?)",
                      ((i + 1, f"{region.id}/1", vectors[i].tobytes(), i // 1000, i % 1000) for i in range(n)))
    with stores.db.read() as c:
        ids = [r[0] for r in c.execute("SELECT id FROM cells WHERE region_id = ? ORDER BY cell_row, cell_col",
                                       (region.id,))]
    loaded = stores.regions.cell_vectors(region.id, ids)
    assert loaded.shape == (n, 128) and np.array_equal(loaded, vectors)


def test_ingestion_memory_is_bounded_by_a_block_not_the_raster(tmp_path: Path, settings: Settings, stores: Stores,
                                                               encoders: Encoders) -> None:
    """A 4000 x 4000 px map (16 MP): arrays of the whole raster took ~12 bytes a pixel (190 MB)."""
    side = 4000
    yy, xx = np.mgrid[0:side, 0:side]
    data = np.stack([(xx * 7 + yy * 3) % 251, (xx * 5) % 241, (yy * 11) % 239]).astype(np.uint8)
    source = write_geotiff(tmp_path / "big.tif", data, "EPSG:32614", Affine(1.0, 0, 487400.0, 0, -1.0, 5208000.0),
                           tiled=True, blockxsize=256, blockysize=256)
    del data, yy, xx
    region_id, job = enqueue_ingest(stores, source, cell_size_m=1000, stride_m=1000, gsd_m=1.0)
    tracemalloc.start()
    try:
        done = Worker(settings, stores, encoders).run_once()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert done is not None and done.state == "succeeded", done.error if done else None
    assert stores.regions.get_region(region_id).cells == 16
    assert peak < 80 * 2**20, f"{peak / 2**20:.0f} MB of arrays at the peak for a {side} x {side} px map"


@pytest.fixture(scope="module")
def low_server(naip_region: tuple[Settings, Region], tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    settings, region = naip_region
    imports = tmp_path_factory.mktemp("imports")
    with ServerThread(settings.model_copy(update={"import_dir": imports})) as server:
        yield f"http://127.0.0.1:{server.port}", region


@pytest.mark.parametrize("source", ["a\x00b.tif", "x" * 5000])
def test_odd_sources_are_422_not_500(source: str, low_server: tuple[str, Region]) -> None:
    base, _ = low_server
    r = httpx.post(f"{base}/v1/regions", data={"name": "odd", "source": source}, timeout=30)
    assert r.status_code == 422 and r.json()["code"] == "invalid_input", r.text


@pytest.mark.parametrize(("prior", "words"), [
    ({"prior_lat": "47.03", "prior_lon": "-99.16", "prior_radius_m": "inf"}, "prior_radius_m"),
    ({"prior_lat": "0", "prior_lon": "0", "prior_radius_m": "1000"}, "outside the region"),
    ({"prior_lat": "-89.9", "prior_lon": "179.9", "prior_radius_m": "5000000"}, "outside the region"),
])
def test_impossible_priors_are_422_not_500(prior: dict[str, str], words: str, frame: bytes,
                                          low_server: tuple[str, Region]) -> None:
    base, region = low_server
    r = httpx.post(f"{base}/v1/localize", data={"region_id": region.id, "altitude_m": "400", **prior},
                   files={"image": ("f.jpg", frame, "image/jpeg")}, timeout=60)
    assert r.status_code == 422 and r.json()["code"] == "invalid_input" and words in r.json()["detail"], r.text


def test_a_streams_track_keeps_a_bounded_number_of_points(naip_region: tuple[Settings, Region],
                                                         encoders: Encoders, frame: bytes) -> None:
    from dataclasses import replace

    from app.localize.config import DEFAULT
    from app.localize.frame import Telemetry, decode_image
    from app.localize.session import StreamSession

    settings, region = naip_region
    config = replace(DEFAULT, stream=replace(DEFAULT.stream, track_max_points=3))
    stores = open_stores(settings)
    try:
        cache = RegionCache(stores.regions, encoders, (60.0, 150.0), config)
        session = StreamSession(region.id, cache, stores.regions, 60.0, config)
        rgb = decode_image(frame)
        for i in range(5):
            session.process(rgb, Telemetry(400.0, 0.0, 60.0), float(i))
    finally:
        stores.close()
    assert [p["t"] for p in session.track] == [2.0, 3.0, 4.0]


