"""A region's `map_accuracy_m`: stated at upload, shown on the region, part of every fix's uncertainty."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from support import api_client, centre_frame_jpeg, make_settings, wait_job

from app.localize.enrich import SIGMA_95, complete
from app.localize.fix import Fix
from app.localize.frame import Telemetry

MAP_ACCURACY_M = 40.0


def _major_sigma(cov: dict[str, float]) -> float:
    return math.sqrt(float(np.linalg.eigvalsh(np.array([[cov["ee"], cov["en"]], [cov["en"], cov["nn"]]])).max()))


def test_the_map_error_adds_to_the_radius_and_the_covariance() -> None:
    fix = Fix("ok", "r", "EPSG:32614", lat=1.0, lon=2.0, x=0.0, y=0.0, uncertainty_m=30.0)
    cov = np.array([[16.0, 4.0], [4.0, 9.0]])
    complete(fix, Telemetry(), convergence_deg=0.0, cov_grid=cov, map_accuracy=MAP_ACCURACY_M)
    assert fix.uncertainty_m == pytest.approx(50.0)  # hypot(30, 40)
    assert fix.covariance_m2 is not None
    assert _major_sigma(fix.covariance_m2) * SIGMA_95 == pytest.approx(50.0, rel=1e-3)
    plain = Fix("ok", "r", "EPSG:32614", lat=1.0, lon=2.0, x=0.0, y=0.0, uncertainty_m=30.0)
    complete(plain, Telemetry(), convergence_deg=0.0, cov_grid=cov)
    assert plain.uncertainty_m == 30.0
    assert plain.covariance_m2 is not None
    assert fix.covariance_m2["en"] == plain.covariance_m2["en"]  # an isotropic term leaves the cross term alone


def test_a_region_states_its_map_error_and_its_fixes_carry_it(tmp_path: Path, model_dir: Path,
                                                              crop_tif: Path) -> None:
    settings = make_settings(tmp_path / "data", model_dir, run_worker=True)
    jpeg = centre_frame_jpeg(crop_tif)
    grid = {"altitude_m_min": "380", "altitude_m_max": "480"}
    with api_client(settings) as api:
        refused = []
        for bad in ("-1", "nan", "1e9"):
            with crop_tif.open("rb") as fh:
                refused.append(api.post("/v1/regions", files={"file": ("crop.tif", fh, "image/tiff")},
                                        data={"name": "bad", "map_accuracy_m": bad, **grid}))
        with crop_tif.open("rb") as fh:
            created = api.post("/v1/regions", files={"file": ("crop.tif", fh, "image/tiff")},
                               data={"name": "surveyed", "map_accuracy_m": str(MAP_ACCURACY_M), **grid})
        assert created.status_code == 202, created.text
        rid = created.json()["region"]["id"]
        assert wait_job(api, created.json()["job"]["id"], 120)["state"] == "succeeded"
        region = api.get(f"/v1/regions/{rid}").json()
        form = {"region_id": rid, "altitude_m": "430", "heading_deg": "30", "hfov_deg": "60"}
        fix = api.post("/v1/localize", files={"image": ("f.jpg", jpeg, "image/jpeg")}, data=form).json()
        listed = api.get("/v1/regions").json()
    assert [r.status_code for r in refused] == [422, 422, 422]
    assert all("map_accuracy_m" in r.json()["detail"] for r in refused)
    assert region["map_accuracy_m"] == MAP_ACCURACY_M
    assert fix["status"] == "ok" and fix["uncertainty_m"] > MAP_ACCURACY_M
    assert _major_sigma(fix["covariance_m2"]) * SIGMA_95 == pytest.approx(fix["uncertainty_m"], rel=2e-3)
    regions = listed["regions"] if isinstance(listed, dict) else listed
    assert all(r["map_accuracy_m"] == 0.0 for r in regions if r["id"] != rid)  # not stated: 0
