"""`POST /v1/regions/{id}/adapt`: the job through the API, its result, and every refusal."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from support import DEMO_ALTITUDES, api_client, make_settings, wait_job

from app.config import Settings
from workers import runner

FAST = {"steps": 2, "batch": 4, "force": True}


def _ingest(client: object, crop_tif: Path) -> str:
    with crop_tif.open("rb") as fh:
        r = client.post("/v1/regions", files={"file": ("crop.tif", fh, "image/tiff")},  # type: ignore[attr-defined]
                        data={"name": "crop", "altitude_m_min": DEMO_ALTITUDES[0], "altitude_m_max": DEMO_ALTITUDES[1]})
    assert r.status_code == 202, r.text
    done = wait_job(client, r.json()["job"]["id"])  # type: ignore[arg-type]
    assert done["state"] == "succeeded", done
    return str(r.json()["region"]["id"])


def test_adapt_through_the_api_switches_the_region(tmp_path: Path, shipped_model_dir: Path, crop_tif: Path) -> None:
    settings = make_settings(tmp_path / "data", shipped_model_dir, run_worker=True, encode_batch=32)
    with api_client(settings) as client:
        region_id = _ingest(client, crop_tif)
        before = client.get(f"/v1/regions/{region_id}").json()
        shipped = json.loads((shipped_model_dir / "manifest.json").read_text())["version"]
        assert before["adapted"] is False and before["model_version"] == shipped
        r = client.post(f"/v1/regions/{region_id}/adapt", json=FAST)
        assert r.status_code == 202, r.text
        job = r.json()["job"]
        # the worker may take the job before the answer is written: queued or already running, never done
        assert job["kind"] == "adapt" and job["state"] in ("queued", "running") and job["params"]["steps"] == 2
        assert job["params"]["val_fraction"] == 0.2 and job["result"] is None
        done = wait_job(client, job["id"], timeout_s=300)
        assert done["state"] == "succeeded", done
        result = done["result"]
        assert result["applied"] is True and result["generation"] == 2
        assert set(result["before"]) >= {"recall_at_1", "recall_at_5", "median_error_m", "frames", "cells"}
        assert done["message"].startswith("adapted: same-date recall@1") and result["validation"] == "same-date"
        after = client.get(f"/v1/regions/{region_id}").json()
        assert after["adapted"] is True and after["model_version"] == result["version"]
        assert after["model_version"].startswith(f"{shipped}+adapted-")
        assert after["cells"] == before["cells"] and after["state"] == "ready"
        assert (settings.files.models / region_id).is_dir()
        assert client.delete(f"/v1/regions/{region_id}").status_code == 204
        assert not (settings.files.models / region_id).exists()


@pytest.mark.parametrize(
    ("body", "words"),
    [({"steps": 0}, "steps"), ({"batch": 1}, "batch"), ({"lr": -1}, "lr"), ({"val_fraction": 0.9}, "val_fraction"),
     ({"epochs": 3}, "epochs")],
)
def test_bad_adapt_fields_are_refused(body: dict[str, object], words: str, settings: Settings) -> None:
    with api_client(settings) as client:
        region_id = client.app.state.services.stores.regions.create_region("x", {}).id  # type: ignore[attr-defined]
        r = client.post(f"/v1/regions/{region_id}/adapt", json=body)
        assert r.status_code == 422 and r.json()["code"] == "invalid_input" and words in r.json()["detail"]


def test_adapt_is_refused_for_missing_unready_or_busy_regions(
    settings: Settings, naip_region: tuple[Settings, object]
) -> None:
    with api_client(settings) as client:
        missing = client.post("/v1/regions/nope/adapt", json={})
        assert missing.status_code == 404 and missing.json()["code"] == "not_found"
        stores = client.app.state.services.stores  # type: ignore[attr-defined]
        pending = stores.regions.create_region("pending", {})
        r = client.post(f"/v1/regions/{pending.id}/adapt")
        assert r.status_code == 409 and r.json()["code"] == "not_ready" and "only a ready region" in r.json()["detail"]
    naip_settings = naip_region[0].model_copy(update={"data_dir": settings.data_dir.parent / "naip-copy"})
    shutil.copytree(naip_region[0].data_dir, naip_settings.data_dir)
    with api_client(naip_settings) as client:
        region_id = client.get("/v1/regions").json()[0]["id"]
        first = client.post(f"/v1/regions/{region_id}/adapt", json={"steps": 5})
        assert first.status_code == 202  # no worker here: it stays queued
        second = client.post(f"/v1/regions/{region_id}/adapt", json={"steps": 5})
        assert second.status_code == 409 and second.json()["code"] == "conflict"
        assert first.json()["job"]["id"] in second.json()["detail"]
        # a queued job nobody can run may be cancelled; then the region accepts a new one
        assert client.delete(f"/v1/jobs/{first.json()['job']['id']}").status_code == 204
        assert client.delete(f"/v1/jobs/{first.json()['job']['id']}").status_code == 404
        third = client.post(f"/v1/regions/{region_id}/adapt", json={"steps": 5})
        assert third.status_code == 202
        client.app.state.services.stores.jobs.claim("w")  # type: ignore[attr-defined]
        running = client.delete(f"/v1/jobs/{third.json()['job']['id']}")
        assert running.status_code == 409 and "only a job no worker has started" in running.json()["detail"]


def test_a_server_whose_worker_lacks_torch_says_so(settings: Settings, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(runner, "available_kinds", lambda: ("ingest",))
    with api_client(settings.model_copy(update={"run_worker": True})) as client:
        region_id = client.app.state.services.stores.regions.create_region("x", {}).id  # type: ignore[attr-defined]
        r = client.post(f"/v1/regions/{region_id}/adapt", json={})
        assert r.status_code == 503 and r.json()["code"] == "unavailable"
        assert "vnps[train]" in r.json()["detail"] and "--no-worker" in r.json()["detail"]


def test_other_dates_must_be_rasters_inside_the_import_dir(settings: Settings, tmp_path: Path) -> None:
    imports = tmp_path / "imports"
    imports.mkdir()
    (imports / "notes.tif").write_text("not a raster")
    with api_client(settings.model_copy(update={"import_dir": imports})) as client:
        region_id = client.app.state.services.stores.regions.create_region("x", {}).id  # type: ignore[attr-defined]
        outside = client.post(f"/v1/regions/{region_id}/adapt", json={"sources": ["/etc/passwd"]})
        assert outside.status_code == 403 and "import directory" in outside.json()["detail"]
        missing = client.post(f"/v1/regions/{region_id}/adapt", json={"sources": ["absent.tif"]})
        assert missing.status_code == 422 and "not a file" in missing.json()["detail"]
        bad = client.post(f"/v1/regions/{region_id}/adapt", json={"sources": ["notes.tif"]})
        assert bad.status_code == 422 and bad.json()["code"] == "bad_raster"
        assert client.get("/v1/jobs").json() == []
