"""`/v1/regions` and `/v1/jobs` over HTTP: upload, ingest, list, delete, and every bad input."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient
from rasterio.warp import transform_bounds
from rasters import all_nodata, good_tiff, no_crs, no_geotransform, text_file, truncated, zero_bytes
from support import api_client, wait_job

from app.config import Settings


def upload(client: TestClient, path: Path, **fields: object) -> httpx.Response:
    """POST a GeoTIFF as `file` with form fields."""
    with path.open("rb") as fh:
        return client.post("/v1/regions", files={"file": (path.name, fh, "image/tiff")},
                           data={"name": "test", **fields})


def uploads_left(settings: Settings) -> list[Path]:
    """Files left in the upload folder."""
    return list(settings.files.uploads.glob("*")) if settings.files.uploads.exists() else []


def test_upload_ingest_list_get_delete(tmp_path: Path, settings: Settings) -> None:
    settings = settings.model_copy(update={"run_worker": True})
    with api_client(settings) as client:
        r = upload(client, good_tiff(tmp_path / "map.tif"), cell_size_m=64, stride_m=32)
        assert r.status_code == 202, r.text
        body = r.json()
        region, job = body["region"], body["job"]
        assert region["state"] == "pending" and region["cells"] == 0
        assert job["state"] == "queued" and job["region_id"] == region["id"] and job["kind"] == "ingest"
        done = wait_job(client, job["id"])
        assert done["state"] == "succeeded" and done["progress"] == 1.0 and done["attempts"] == 1
        got = client.get(f"/v1/regions/{region['id']}").json()
        assert got["state"] == "ready" and got["crs"] == "EPSG:32614"
        assert got["gsd_m"] == 1.0 and got["cell_size_m"] == 64.0 and got["stride_m"] == 32.0
        assert got["cells"] == ((256 - 64) // 32 + 1) ** 2 == 49
        west, south, east, north = transform_bounds("EPSG:32614", "EPSG:4326", 487400, 5207744, 487656, 5208000)
        assert [got["bounds"][k] for k in ("west", "south", "east", "north")] == pytest.approx(
            [west, south, east, north], abs=1e-7)
        assert [g["id"] for g in client.get("/v1/regions").json()] == [region["id"]]
        assert [j["id"] for j in client.get(f"/v1/regions/{region['id']}/jobs").json()] == [job["id"]]
        raster_dir = settings.files.rasters / region["id"]
        assert list(raster_dir.glob("*.tif")) == [raster_dir / "g1.tif"]
        assert uploads_left(settings) == []  # the working raster replaces the upload
        assert client.delete(f"/v1/regions/{region['id']}").status_code == 204
        missing = client.get(f"/v1/regions/{region['id']}")
        assert missing.status_code == 404 and missing.json()["code"] == "not_found"
        assert not raster_dir.exists()
        assert client.get(f"/v1/jobs/{job['id']}").status_code == 404
        assert client.delete(f"/v1/regions/{region['id']}").status_code == 404


def test_reingest_through_the_api_switches_to_the_new_map(tmp_path: Path, settings: Settings) -> None:
    settings = settings.model_copy(update={"run_worker": True})
    with api_client(settings) as client:
        first = upload(client, good_tiff(tmp_path / "map.tif"), cell_size_m=64, stride_m=32).json()
        region_id = first["region"]["id"]
        assert wait_job(client, first["job"]["id"])["state"] == "succeeded"
        with (tmp_path / "map.tif").open("rb") as fh:
            r = client.post(f"/v1/regions/{region_id}/ingest", files={"file": ("map.tif", fh, "image/tiff")},
                            data={"stride_m": 16, "altitude_m_max": 200})
        assert r.status_code == 202, r.text
        assert r.json()["region"]["id"] == region_id and r.json()["region"]["state"] == "ready"
        assert r.json()["region"]["cells"] == 49  # the published generation serves until the switch
        assert wait_job(client, r.json()["job"]["id"])["state"] == "succeeded"
        after = client.get(f"/v1/regions/{region_id}").json()
        assert after["state"] == "ready" and after["cells"] == 13 * 13 and after["stride_m"] == 16.0
        assert after["cell_size_m"] == 64.0  # kept from the first ingestion's parameters
        assert after["altitude_m_max"] == 200.0  # the re-ingest's own fields are the region's now
        raster_dir = settings.files.rasters / region_id
        assert [p.name for p in raster_dir.glob("*.tif")] == ["g2.tif"]
        assert client.post("/v1/regions/nope/ingest", data={"source": "x"}).status_code == 404
    assert uploads_left(settings) == []


BAD_UPLOADS = {
    "text": (text_file, "not a readable raster"),
    "zero-bytes": (zero_bytes, "the uploaded file is empty"),
    "no-crs": (no_crs, "has no CRS"),
    "no-geotransform": (no_geotransform, "has no geotransform"),
    "truncated": (truncated, "corrupt or truncated"),
}


@pytest.mark.parametrize("case", list(BAD_UPLOADS))
def test_bad_upload_is_refused_with_the_reason(case: str, tmp_path: Path, settings: Settings) -> None:
    make, words = BAD_UPLOADS[case]
    with api_client(settings) as client:
        r = upload(client, make(tmp_path / f"{case}.tif"))
        assert r.status_code == 422, r.text
        assert words in r.json()["detail"] and r.json()["code"] in ("bad_raster", "invalid_input")
        assert client.get("/v1/regions").json() == [] and client.get("/v1/jobs").json() == []
    assert uploads_left(settings) == []


@pytest.mark.parametrize(
    ("fields", "words"),
    [
        ({"gsd_m": -1}, "gsd_m: Input should be greater than 0"),
        ({"altitude_m_min": "high"}, "altitude_m_min: Input should be a valid number"),
        ({"cell_size_m": 100, "stride_m": 200}, "stride_m 200 is larger than cell_size_m 100"),
        ({"altitude_m_min": 200, "altitude_m_max": 100}, "altitude_m_min <= altitude_m_max"),
    ],
)
def test_bad_field_is_refused(fields: dict[str, object], words: str, tmp_path: Path, settings: Settings) -> None:
    with api_client(settings) as client:
        r = upload(client, good_tiff(tmp_path / "map.tif"), **fields)
        assert r.status_code == 422 and words in r.json()["detail"], r.text
        assert r.json()["code"] == "invalid_input"
    assert uploads_left(settings) == []


def test_raster_over_the_pixel_limit_is_refused_before_queueing(tmp_path: Path, settings: Settings) -> None:
    settings = settings.model_copy(update={"max_raster_pixels": 10_000})
    with api_client(settings) as client:
        r = upload(client, good_tiff(tmp_path / "map.tif"))
        assert r.status_code == 413 and r.json()["code"] == "too_large"
        assert "256 x 256 px at 1 m/px, over the limit of 10000 px" in r.json()["detail"]
        assert client.get("/v1/jobs").json() == []
    assert uploads_left(settings) == []


def test_all_nodata_upload_fails_in_its_job(tmp_path: Path, settings: Settings) -> None:
    settings = settings.model_copy(update={"run_worker": True})
    with api_client(settings) as client:
        r = upload(client, all_nodata(tmp_path / "blank.tif"))
        assert r.status_code == 202
        job = wait_job(client, r.json()["job"]["id"])
        assert job["state"] == "failed" and "no valid pixels" in job["error"]
        region = client.get(f"/v1/regions/{r.json()['region']['id']}").json()
        assert region["state"] == "failed" and region["cells"] == 0 and "no valid pixels" in region["error"]
    assert not (settings.files.rasters / region["id"]).exists() or not any((settings.files.rasters / region["id"]).iterdir())


def test_upload_over_the_size_limit_is_413_and_leaves_no_file(tmp_path: Path, settings: Settings) -> None:
    settings = settings.model_copy(update={"max_upload_mb": 0.125})  # 128 KiB; the map is 197 KB
    path = good_tiff(tmp_path / "map.tif")
    assert path.stat().st_size > 0.125 * 2**20
    with api_client(settings) as client:
        r = upload(client, path)
        assert r.status_code == 413 and r.json()["code"] == "too_large" and "limit of 0.125 MiB" in r.json()["detail"]
        assert client.get("/v1/regions").json() == []
    assert uploads_left(settings) == []


def test_server_side_source_only_inside_the_import_dir(tmp_path: Path, settings: Settings) -> None:
    imports = tmp_path / "imports"
    imports.mkdir()
    good_tiff(imports / "map.tif")
    outside = good_tiff(tmp_path / "outside.tif")
    with api_client(settings) as client:  # no import dir configured: no server-side paths at all
        r = client.post("/v1/regions", data={"name": "x", "source": str(imports / "map.tif")})
        assert r.status_code == 403 and "VNPS_IMPORT_DIR" in r.json()["detail"]
    with api_client(settings.model_copy(update={"import_dir": imports})) as client:
        for source in (str(outside), "../outside.tif"):
            r = client.post("/v1/regions", data={"name": "x", "source": source})
            assert r.status_code == 403 and r.json()["code"] == "forbidden", source
            assert "inside the import directory" in r.json()["detail"]
        r = client.post("/v1/regions", data={"name": "x", "source": "missing.tif"})
        assert r.status_code == 422 and "not a file" in r.json()["detail"]
        r = client.post("/v1/regions", data={"name": "x"})
        assert r.status_code == 422 and "exactly one of" in r.json()["detail"]
        r = client.post("/v1/regions", data={"name": "x", "source": "map.tif"})
        assert r.status_code == 202
        assert client.get(f"/v1/jobs/{r.json()['job']['id']}").json()["state"] == "queued"
    assert (imports / "map.tif").exists()  # an imported source is never moved or deleted
