"""Per-region adaptation as a worker job: fine-tune, re-encode, switch atomically; keep or clean up otherwise."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from support import DEMO_ALTITUDES, ingest, make_settings, run_jobs

from app.config import Settings
from app.localize.context import RegionCache
from app.localize.frame import Telemetry
from app.localize.session import StreamSession
from app.runtime.encoder import Encoders
from app.runtime.pca import project
from app.store import Stores, open_stores
from app.store.models import Region
from workers import adapt as adapt_job
from workers.adapt import queue_adaptation

FAST = {"steps": 3, "batch": 4, "seed": 0, "lr": 3e-4, "val_fraction": 0.2}


@pytest.fixture
def region_env(
    tmp_path: Path, shipped_model_dir: Path, crop_tif: Path
) -> Iterator[tuple[Settings, Stores, Encoders, Region]]:
    """A fresh data dir with the crop ingested as a ready region (the shipped encoders)."""
    settings = make_settings(tmp_path / "data", shipped_model_dir, encode_batch=32)
    stores = open_stores(settings)
    encoders = Encoders(shipped_model_dir, threads=1)
    region, job = ingest(stores, settings, encoders, crop_tif, "crop",
                         altitude_m_min=DEMO_ALTITUDES[0], altitude_m_max=DEMO_ALTITUDES[1])
    assert job.state == "succeeded", job.error
    yield settings, stores, encoders, region
    stores.close()


def _pixels(path: Path) -> np.ndarray:
    import rasterio

    with rasterio.open(path) as ds:
        return ds.read()


def _frame(region: Region) -> np.ndarray:
    """A north-up crop of the region's own working raster (a frame the engine can certainly place)."""
    import rasterio

    with rasterio.open(Path(str(region.raster_path))) as ds:
        rgb = ds.read([1, 2, 3]).transpose(1, 2, 0)
    return np.ascontiguousarray(rgb[150:246, 150:246])


def test_adaptation_re_encodes_and_switches_the_region(region_env: tuple[Settings, Stores, Encoders, Region]) -> None:
    settings, stores, encoders, region = region_env
    cache = RegionCache(stores.regions, encoders, DEMO_ALTITUDES)
    session = StreamSession(region.id, cache, stores.regions, settings.default_hfov_deg)
    tel = Telemetry(altitude_m=430.0, heading_deg=0.0, hfov_deg=60.0)
    frame = _frame(region)
    session.process(frame, tel, 0.0)
    assert session.generation == 1 and len(session.window.entries) == 1
    old_entry = session.window.entries[0]

    job = queue_adaptation(stores, region.id, {**FAST, "force": True})
    assert job.params["generation"] == 2
    done = run_jobs(stores, settings, encoders, job.id)
    assert done.state == "succeeded", done.error
    result = done.result
    assert result is not None and result["applied"] is True and result["generation"] == 2
    for side in ("before", "after"):
        assert 0.0 <= result[side]["recall_at_1"] <= result[side]["recall_at_5"] <= 1.0
        assert result[side]["frames"] == 200 and result[side]["cells"] >= 9
    assert result["gain_recall_at_1"] == pytest.approx(result["after"]["recall_at_1"] - result["before"]["recall_at_1"])
    assert result["steps"] == 3 and result["base_version"] == encoders.version
    assert result["validation"] == "same-date" and "another season" in result["caveat"]

    after = stores.regions.get_region(region.id)
    assert after.generation == 2 and after.cells == region.cells and after.state == "ready"
    model_dir = Path(str(after.model_dir))
    assert model_dir == settings.files.models / region.id / job.id
    manifest = json.loads((model_dir / "manifest.json").read_text())
    assert manifest["adaptation"]["base_version"] == encoders.version
    assert max(manifest["adaptation"]["parity_max_abs_diff"].values()) <= 1e-4
    assert (model_dir / "weights.pt").exists() and (model_dir / "baseline.onnx").exists()
    rasters = sorted(p.name for p in (settings.files.rasters / region.id).iterdir())
    assert rasters == ["g2.features.npz", "g2.tif"]  # the raster and its map features, linked into the new generation
    assert not (settings.files.scratch(job.id)).exists()

    # the stored vectors are the adapted baseline's, projected with the new generation's PCA
    adapted = encoders.for_model(model_dir)
    ctx = cache.get(region.id)
    assert ctx.region.generation == 2 and ctx.realtime.spec.file == model_dir / "realtime.onnx"
    cell = stores.regions.cells(region.id)[5]
    x0, y0 = ctx.grid.cell_origin_px(cell.row, cell.col)
    n = ctx.grid.cell_px
    mine = project(ctx.pca, adapted.baseline.encode([ctx.rgb(x0, y0, x0 + n, y0 + n)]))[0]
    stored = stores.regions.cell_vectors(region.id, [cell.id])[0]
    cos = float(mine @ stored / (np.linalg.norm(mine) * np.linalg.norm(stored)))
    assert cos > 0.999
    old = project(ctx.pca, encoders.baseline.encode([ctx.rgb(x0, y0, x0 + n, y0 + n)]))[0]
    assert float(old @ stored / (np.linalg.norm(old) * np.linalg.norm(stored))) < 0.999

    # a live stream drops the window vectors of the old encoders and goes on with the new ones
    fix = session.process(frame, tel, 1.0)
    assert session.generation == 2 and all(e is not old_entry for e in session.window.entries)
    assert fix.fix.status != "no_match"


def test_adaptation_that_does_not_help_leaves_the_region_as_it_was(
    region_env: tuple[Settings, Stores, Encoders, Region], monkeypatch: pytest.MonkeyPatch
) -> None:
    settings, stores, encoders, region = region_env
    import app.nn.adapt

    monkeypatch.setattr(app.nn.adapt, "improved", lambda before, after: False)
    job = queue_adaptation(stores, region.id, FAST)
    done = run_jobs(stores, settings, encoders, job.id)
    assert done.state == "succeeded", done.error
    assert done.result is not None and done.result["applied"] is False and done.result["improved"] is False
    assert done.message is not None and done.message.startswith("kept the current encoders")
    after = stores.regions.get_region(region.id)
    assert (after.generation, after.model_dir, after.cells) == (1, None, region.cells)
    assert not (settings.files.models / region.id / job.id).exists()
    assert not (settings.files.scratch(job.id)).exists()


def test_adaptation_that_crashes_before_publishing_leaves_nothing_behind(
    region_env: tuple[Settings, Stores, Encoders, Region], monkeypatch: pytest.MonkeyPatch
) -> None:
    settings, stores, encoders, region = region_env
    real = adapt_job.write_generation

    def write_then_crash(*args: object, **kwargs: object) -> np.ndarray:
        real(*args, **kwargs)  # type: ignore[arg-type]
        raise RuntimeError("disk gone")

    monkeypatch.setattr(adapt_job, "write_generation", write_then_crash)
    job = queue_adaptation(stores, region.id, {**FAST, "force": True})
    done = run_jobs(stores, settings, encoders, job.id)
    assert done.state == "failed" and done.error is not None and "disk gone" in done.error
    after = stores.regions.get_region(region.id)
    assert (after.generation, after.model_dir, after.cells, after.state) == (1, None, region.cells, "ready")
    assert after.error is not None and after.error.startswith("adaptation failed")
    with stores.db.read() as c:
        gens = {row[0] for row in c.execute("SELECT DISTINCT generation FROM cells WHERE region_id = ?", (region.id,))}
    assert gens == {1}
    assert not (settings.files.models / region.id / job.id).exists()
    assert sorted(p.name for p in (settings.files.rasters / region.id).iterdir()) == ["g1.features.npz", "g1.tif"]
    assert not (settings.files.scratch(job.id)).exists()


def test_adaptation_is_refused_while_another_job_runs_and_before_the_region_is_ready(
    region_env: tuple[Settings, Stores, Encoders, Region], crop_tif: Path
) -> None:
    from app.errors import Conflict, NotReady

    _, stores, _, region = region_env
    first = queue_adaptation(stores, region.id, FAST)
    with pytest.raises(Conflict, match=first.id):
        queue_adaptation(stores, region.id, FAST)
    pending = stores.regions.create_region("pending", {})
    with pytest.raises(NotReady, match="only a ready region"):
        queue_adaptation(stores, pending.id, FAST)


def test_a_worker_without_torch_leaves_adaptation_jobs_to_one_that_has_it(
    region_env: tuple[Settings, Stores, Encoders, Region],
) -> None:
    from workers.runner import Worker

    settings, stores, encoders, region = region_env
    job = queue_adaptation(stores, region.id, FAST)
    assert Worker(settings, stores, encoders, kinds=("ingest",)).run_once() is None
    assert stores.jobs.get_job(job.id).state == "queued"


def test_adaptation_learns_from_other_dates_of_the_region(
    region_env: tuple[Settings, Stores, Encoders, Region], crop_2016_tif: Path
) -> None:
    settings, stores, encoders, region = region_env
    working = _pixels(Path(str(region.raster_path)))
    job = queue_adaptation(stores, region.id, {**FAST, "force": True, "keep": 0.5, "sources": [str(crop_2016_tif)]})
    done = run_jobs(stores, settings, encoders, job.id)
    assert done.state == "succeeded", done.error
    assert done.result is not None and done.result["dates"] == 2 and done.result["applied"] is True
    after = stores.regions.get_region(region.id)  # it serves the region's own working raster, not the other date
    assert Path(str(after.raster_path)).name == "g2.tif"
    assert np.array_equal(_pixels(Path(str(after.raster_path))), working)
    assert done.result["validation"] == "cross-date" and "caveat" not in done.result
    assert "frames rendered from the 1 other dates" in done.result["protocol"]
    manifest = json.loads((Path(str(stores.regions.get_region(region.id).model_dir)) / "manifest.json").read_text())
    assert manifest["adaptation"]["config"]["keep"] == 0.5


def test_other_dates_are_checked_when_queued_and_must_cover_the_region(
    region_env: tuple[Settings, Stores, Encoders, Region], tmp_path: Path
) -> None:
    from rasters import good_tiff, text_file

    from app.errors import BadRaster

    settings, stores, encoders, region = region_env
    with pytest.raises(BadRaster):
        queue_adaptation(stores, region.id, {**FAST, "sources": [str(text_file(tmp_path / "notes.tif"))]})
    elsewhere = good_tiff(tmp_path / "elsewhere.tif")  # a valid GeoTIFF of another place (UTM 14N, 256 m)
    job = queue_adaptation(stores, region.id, {**FAST, "sources": [str(elsewhere)]})
    done = run_jobs(stores, settings, encoders, job.id)
    assert done.state == "failed" and done.error is not None and "elsewhere.tif" in done.error
    after = stores.regions.get_region(region.id)
    assert (after.generation, after.model_dir, after.state) == (1, None, "ready")


def test_a_job_run_again_after_it_published_reports_and_touches_nothing(
    region_env: tuple[Settings, Stores, Encoders, Region],
) -> None:
    settings, stores, encoders, region = region_env
    job = queue_adaptation(stores, region.id, {**FAST, "force": True})
    first = run_jobs(stores, settings, encoders, job.id)
    assert first.state == "succeeded" and first.result is not None
    published = stores.regions.get_region(region.id)
    pixels = _pixels(Path(str(published.raster_path)))
    # the worker died between publishing and marking the job done: another worker runs it again
    with stores.db.tx() as c:
        c.execute("UPDATE jobs SET state = 'queued', worker_id = NULL WHERE id = ?", (job.id,))
    again = run_jobs(stores, settings, encoders, job.id)
    assert again.state == "succeeded" and again.result is not None
    assert again.result["applied"] is True and again.result["version"] == first.result["version"]
    assert again.result["after"] == first.result["after"] and again.result["generation"] == 2
    now = stores.regions.get_region(region.id)
    assert (now.generation, now.model_dir, now.cells) == (2, published.model_dir, published.cells)
    assert (Path(str(now.model_dir)) / "realtime.onnx").exists()
    assert np.array_equal(_pixels(Path(str(now.raster_path))), pixels)


def test_re_ingest_waits_for_a_running_adaptation(region_env: tuple[Settings, Stores, Encoders, Region]) -> None:
    from app.errors import Conflict

    _, stores, _, region = region_env
    adapt = queue_adaptation(stores, region.id, FAST)
    with pytest.raises(Conflict, match=adapt.id):
        stores.jobs.enqueue_generation("ingest", region.id, {"source": "x.tif"}, blocked_by=("adapt",))
