"""The region use-cases of app/services.py, through each of their callers."""

from __future__ import annotations

from pathlib import Path

import pytest
from support import api_client, make_settings, wait_job

from app.cli import main
from app.config import Settings
from app.services import open_services


def _files(data_dir: Path) -> list[str]:
    """Every file under the data dir except the database itself."""
    return sorted(str(p.relative_to(data_dir)) for p in data_dir.rglob("*")
                  if p.is_file() and not p.name.startswith("vnps.db"))


def _region_with_everything(settings: Settings, tif: Path) -> str:
    """A ready region with a working raster, an adapted-encoder folder and a queued re-ingest whose
    uploaded source waits in the uploads folder; returns its id."""
    with api_client(settings.model_copy(update={"run_worker": True})) as client, tif.open("rb") as fh:
        created = client.post("/v1/regions", files={"file": ("map.tif", fh, "image/tiff")}, data={"name": "a"}).json()
        assert wait_job(client, created["job"]["id"])["state"] == "succeeded"
    region_id = created["region"]["id"]
    adapted = settings.files.model(region_id, "job0")
    adapted.mkdir(parents=True)
    (adapted / "manifest.json").write_text("{}")
    with api_client(settings) as client, tif.open("rb") as fh:  # no worker: the re-ingest stays queued
        queued = client.post(f"/v1/regions/{region_id}/ingest", files={"file": ("new.tif", fh, "image/tiff")})
        assert queued.status_code == 202, queued.text
    assert any(settings.files.uploads.iterdir())
    return region_id


def test_cli_rm_and_api_delete_leave_the_same_files(
    tmp_path: Path, model_dir: Path, small_geotiff: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    by_cli = make_settings(tmp_path / "cli", model_dir)
    by_api = make_settings(tmp_path / "api", model_dir)
    cli_region = _region_with_everything(by_cli, small_geotiff)
    api_region = _region_with_everything(by_api, small_geotiff)
    assert len(_files(by_cli.data_dir)) >= 3  # raster, adapted manifest, upload

    for key, value in {"VNPS_DATA_DIR": by_cli.data_dir, "VNPS_MODEL_DIR": model_dir, "VNPS_AUTH": "false"}.items():
        monkeypatch.setenv(key, str(value))
    assert main(["regions", "rm", cli_region]) == 0
    with api_client(by_api) as client:
        assert client.delete(f"/v1/regions/{api_region}").status_code == 204

    assert _files(by_cli.data_dir) == _files(by_api.data_dir) == []
    for settings, region_id in ((by_cli, cli_region), (by_api, api_region)):
        with open_services(settings) as services:
            assert services.stores.regions.list_regions() == []
            assert services.stores.jobs.list_jobs(region_id) == []


def test_a_region_is_checked_before_it_is_created(settings: Settings, tmp_path: Path) -> None:
    """The use-case refuses a file that is not a raster before any row exists (CLI and API alike)."""
    bad = tmp_path / "notes.tif"
    bad.write_text("not a raster")
    with open_services(settings) as services:
        with pytest.raises(Exception, match="raster|GeoTIFF|read"):
            services.add_region(bad, "bad", {})
        assert services.stores.regions.list_regions() == []


def test_ingest_here_ingests_with_progress(settings: Settings, small_geotiff: Path) -> None:
    seen: list[float] = []
    with open_services(settings) as services:
        region, job = services.ingest_here(small_geotiff, "small", {}, on_progress=lambda j, f, m: seen.append(f))
    assert job.state == "succeeded", job.error
    assert region.state == "ready" and region.cells > 0
    assert seen[-1] == 1.0 and seen == sorted(seen)
    assert settings.files.raster(region.id, 1).is_file()
