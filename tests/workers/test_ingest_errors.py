"""Bad rasters through the job path: the job fails with a clear error and leaves nothing behind."""

from __future__ import annotations

from pathlib import Path

import pytest
from rasters import BAD_RASTERS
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
    leftovers = list((settings.rasters_dir / region_id).glob("*")) if (settings.rasters_dir / region_id).exists() else []
    assert leftovers == [], f"working raster left behind: {leftovers}"
    assert not (settings.data_dir / "scratch" / job.id).exists()
