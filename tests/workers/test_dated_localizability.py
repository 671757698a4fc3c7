"""Localizability measured with other dates of a region: frames from each date over the cells, localized as
one-shots; cells whose ground changed get a low p_unique and a wide predicted error, the rest a high one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rasterio
from affine import Affine
from support import api_client, ingest_in, write_geotiff

from app.config import Settings
from app.errors import BadRaster, Conflict, InvalidInput, TooLarge
from app.geo.tiles import lonlat_to_pixel, zoom_range
from app.localize.dated_localizability import MODEL_NAME, LockCount, pooled_p_unique
from app.runtime.encoder import Encoders
from app.services import open_services
from app.store.models import Region
from workers import dated_localizability as dated
from workers.dated_localizability import queue_dated_localizability


def test_a_cell_pools_its_neighbours_frames_and_the_map_only_prior() -> None:
    counts = {(5, 5): LockCount(0, 2), (5, 6): LockCount(2, 2), (9, 9): LockCount(3, 3)}
    prior = {(5, 5): 0.8, (5, 6): 0.8, (5, 7): 0.8, (0, 0): 0.3}
    p = pooled_p_unique(counts, prior)
    # (5, 5): prior 0.8 as a quarter frame, its own 0 of 2, its neighbour (5, 6) 2 of 2 at half weight
    assert p[(5, 5)] == pytest.approx((0.25 * 0.8 + 0 + 0.5 * 2) / (0.25 + 2 + 0.5 * 2))
    assert p[(5, 6)] == pytest.approx((0.25 * 0.8 + 2 + 0.5 * 0) / (0.25 + 2 + 0.5 * 2))
    assert p[(5, 7)] == pytest.approx((0.25 * 0.8 + 0.5 * 2) / (0.25 + 0.5 * 2))  # measured only through (5, 6)
    assert p[(0, 0)] == 0.3  # nothing measured near it: the map-only prediction stands
    assert set(p) == set(prior)  # only the generation's cells


@pytest.fixture(scope="module")
def crop_region(tmp_path_factory: pytest.TempPathFactory, model_dir: Path, encoders: Encoders,
                crop_tif: Path) -> tuple[Settings, Region]:
    return ingest_in(tmp_path_factory.mktemp("dated-loc"), model_dir, encoders, crop_tif, "crop",
                     altitude_m_min=380, altitude_m_max=480)


def half_changed(crop_tif: Path, out: Path) -> tuple[Path, float]:
    """The crop with its eastern half replaced by flat ground (a new field, a flood): the easting of the change."""
    with rasterio.open(crop_tif) as src:
        data, transform, crs = src.read(), src.transform, src.crs
    half = data.shape[2] // 2
    data[:, :, half:] = 120
    return write_geotiff(out, data, crs, transform), transform.c + transform.a * half


def test_cells_whose_ground_changed_are_predicted_to_fail(crop_region: tuple[Settings, Region], crop_tif: Path,
                                                          tmp_path: Path) -> None:
    settings, region = crop_region
    other, change_x = half_changed(crop_tif, tmp_path / "changed.tif")
    tile = tile_of(settings, region)
    with api_client(settings) as client:
        etag_before = client.get(tile).headers["etag"]
    with open_services(settings) as services:
        before = {(s.cell.row, s.cell.col): s for s in services.stores.regions.localizability(region.id).cells}
        job = queue_dated_localizability(services.stores, region.id, {"sources": [str(other)], "step": 2, "seed": 3})
        after_region, job = services.run_here(job)
        loc = services.stores.regions.localizability(region.id)
    assert job.state == "succeeded", job.error
    assert after_region.generation == region.generation and after_region.state == "ready"
    assert loc.reference.model.startswith(MODEL_NAME + "+") and loc.reference.altitude_m == 430.0
    assert job.result is not None and job.result["dates"] == 1 and job.result["cells"] == region.cells
    measured = job.result["cells_measured"]
    assert region.cells / 6 < measured <= region.cells / 3  # every other row and column
    margin = 1.5 * float(region.cell_size_m or 0)  # frames and neighbours of these cells see no changed ground
    kept = [s for s in loc.cells if s.cell.x < change_x - margin]
    changed = [s for s in loc.cells if s.cell.x > change_x + margin]
    assert len(kept) >= 10 and len(changed) >= 10
    assert np.mean([s.p_unique for s in kept]) > 0.8  # the map's own date, unchanged: frames lock
    assert np.mean([s.p_unique for s in changed]) < 0.35  # flat ground: nothing to lock on
    assert np.median([s.predicted_error_m for s in changed]) > 10 * np.median([s.predicted_error_m for s in kept])
    assert np.mean([s.p_unique for s in changed]) < np.mean([before[(s.cell.row, s.cell.col)].p_unique for s in changed])
    with api_client(settings) as client:  # a client's cached tile of the old predictions is stale now
        r = client.get(tile, headers={"If-None-Match": etag_before})
    assert r.status_code == 200 and r.headers["etag"] != etag_before


def tile_of(settings: Settings, region: Region) -> str:
    """The URL of a localizability tile over the region's centre."""
    assert region.bounds is not None and region.gsd_m is not None
    b = region.bounds
    z = zoom_range(region.gsd_m, b)[0]
    px, py = lonlat_to_pixel((b.west + b.east) / 2, (b.south + b.north) / 2, z)
    return f"/v1/regions/{region.id}/localizability/{z}/{int(px // 256)}/{int(py // 256)}.png"


def test_a_date_that_misses_the_region_fails_the_job_and_keeps_the_map(
    crop_region: tuple[Settings, Region], crop_tif: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
) -> None:
    settings, region = crop_region
    with rasterio.open(crop_tif) as src:
        data, transform, crs = src.read(), src.transform, src.crs
    far = write_geotiff(tmp_path / "far.tif", data, crs, transform @ Affine.translation(0, -3000))  # 15 km south
    with open_services(settings) as services:
        before = services.stores.regions.localizability(region.id)
        with pytest.raises(InvalidInput):
            queue_dated_localizability(services.stores, region.id, {"sources": []})
        with pytest.raises(BadRaster):
            queue_dated_localizability(services.stores, region.id, {"sources": [str(tmp_path / "missing.tif")]})
        monkeypatch.setattr(dated, "MAX_FRAMES", 4 * region.cells)
        with pytest.raises(TooLarge, match="one-shots"):  # past the job's budget: 2 dates x 3 frames a cell
            queue_dated_localizability(services.stores, region.id, {"sources": [str(far)] * 2, "frames": 3})
        job = queue_dated_localizability(services.stores, region.id, {"sources": [str(far)]})
        with pytest.raises(Conflict):  # one measurement at a time
            queue_dated_localizability(services.stores, region.id, {"sources": [str(far)]})
        after_region, job = services.run_here(job)
        after = services.stores.regions.localizability(region.id)
    assert job.state == "failed" and job.error is not None and "overlap" in job.error, job.error
    assert str(tmp_path) not in job.error  # no server path in what a client reads
    assert after_region.state == "ready" and after_region.generation == region.generation
    assert after_region.error == region.error  # the job tells the failure: the region's map did not change
    assert after.reference == before.reference and [s.p_unique for s in after.cells] == [s.p_unique for s in before.cells]


def test_the_api_queues_a_measurement_of_files_inside_the_import_dir(
    crop_region: tuple[Settings, Region], crop_2016_tif: Path, tmp_path: Path,
) -> None:
    settings, region = crop_region
    imports = tmp_path / "imports"
    imports.mkdir()
    (imports / "crop16.tif").write_bytes(crop_2016_tif.read_bytes())
    url = f"/v1/regions/{region.id}/localizability"
    with api_client(settings) as client:  # no import directory: server-side paths are refused
        assert client.post(url, json={"sources": ["crop16.tif"]}).status_code == 403
    with api_client(settings.model_copy(update={"import_dir": imports})) as client:
        assert client.post(url, json={"sources": ["../crop16.tif"]}).status_code == 403
        assert client.post(url, json={"sources": ["nothing.tif"]}).status_code == 422
        assert client.post(url, json={"sources": []}).status_code == 422
        assert client.post(url, json={"sources": ["crop16.tif"], "frames": 0}).status_code == 422
        assert client.post(url, json={"sources": ["crop16.tif"], "step": "2"}).status_code == 422
        assert client.post(url, json={"sources": ["crop16.tif"], "step": True}).status_code == 422
        assert client.post(url, json={"sources": ["crop16.tif"], "step": 2.5}).status_code == 422
        assert client.post(url, json={"sources": ["crop16.tif"], "step": 4}).status_code == 422  # cells left unmeasured
        assert client.post("/v1/regions/nope/localizability", json={"sources": ["crop16.tif"]}).status_code == 404
        r = client.post(url, json={"sources": ["crop16.tif"], "step": 3.0, "seed": 1992.0})  # JSON integers
        assert r.status_code == 202, r.text
        job = r.json()["job"]
        assert job["kind"] == "localizability" and job["state"] == "queued"
        assert job["params"]["dates"] == 1 and "sources" not in job["params"]  # no server paths
        assert client.delete(f"/v1/jobs/{job['id']}").status_code == 204  # not run here
