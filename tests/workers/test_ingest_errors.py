"""Bad rasters through the job path: the job fails with a clear error and leaves nothing behind."""

from __future__ import annotations

from pathlib import Path

import pytest
from rasters import BAD_RASTERS, all_nodata
from support import enqueue_ingest, run_jobs

from app.config import Settings
from app.runtime.encoder import Encoders
from app.store import Stores


@pytest.mark.parametrize("case", list(BAD_RASTERS))
def test_bad_raster_fails_the_job_cleanly(case: str, tmp_path: Path, settings: Settings, stores: Stores,
                                          encoders: Encoders) -> None:
    make, words, max_pixels = BAD_RASTERS[case]
    settings = settings.model_copy(update={"max_raster_pixels": max_pixels})
    source = make(tmp_path / f"{case}.tif")
    region_id, job = enqueue_ingest(stores, source, case)
    job = run_jobs(stores, settings, encoders, job.id)
    assert job.state == "failed" and job.attempts == 1
    assert words in (job.error or ""), job.error
    region = stores.regions.get_region(region_id)
    assert region.state == "failed" and region.error == job.error
    assert region.cells == 0 and region.generation == 0
    with stores.db.read() as c:
        assert c.execute("SELECT COUNT(*) FROM cells WHERE region_id = ?", (region_id,)).fetchone()[0] == 0
        assert c.execute("SELECT COUNT(*) FROM cell_vectors").fetchone()[0] == 0
    leftovers = list((settings.files.rasters / region_id).glob("*")) if (settings.files.rasters / region_id).exists() else []
    assert leftovers == [], f"working raster left behind: {leftovers}"
    assert not (settings.files.scratch(job.id)).exists()


def test_failed_reingest_keeps_the_published_generation(tmp_path: Path, small_geotiff: Path, settings: Settings,
                                                        stores: Stores, encoders: Encoders) -> None:
    region_id, job = enqueue_ingest(stores, small_geotiff, cell_size_m=64, stride_m=32)
    assert run_jobs(stores, settings, encoders, job.id).state == "succeeded"
    before = stores.regions.get_region(region_id)
    old_cells = stores.regions.cells(region_id)
    blank = all_nodata(tmp_path / "blank.tif")
    _, again = enqueue_ingest(stores, blank, region_id=region_id, generation=2)
    failed = run_jobs(stores, settings, encoders, again.id)
    assert failed.state == "failed" and "no valid pixels" in (failed.error or "")
    region = stores.regions.get_region(region_id)
    assert region.state == "ready" and region.generation == 1 and region.cells == before.cells == 49
    assert region.error == f"re-ingest failed: {failed.error}"
    assert stores.regions.cells(region_id) == old_cells
    assert sorted(p.name for p in (settings.files.rasters / region_id).iterdir()) == ["g1.features.npz", "g1.tif"]
    with stores.db.read() as c:
        assert c.execute("SELECT COUNT(*) FROM cells WHERE generation = 2").fetchone()[0] == 0
