"""A measurement of a region's localizability with another date reaches an open viewer: the overlay reloads
its tiles (the region's generation is the same, its map's model is not)."""

from __future__ import annotations

import shutil
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from support import ServerThread, make_settings

from app.client import Client
from viewer.chromium import BROWSER_MARKS

pytestmark = BROWSER_MARKS


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory, model_dir: Path, crop_2016_tif: Path) -> Iterator[str]:
    """A real server with its worker and an import directory holding the 2016 date of the NAIP crop."""
    imports = tmp_path_factory.mktemp("imports")
    shutil.copy(crop_2016_tif, imports / "crop16.tif")
    settings = make_settings(tmp_path_factory.mktemp("refresh-data"), model_dir, run_worker=True,
                             worker_poll_s=0.2, import_dir=imports)
    with ServerThread(settings) as running:
        yield f"http://127.0.0.1:{running.port}"


def tile_sources(page: object, region_id: str) -> list[str]:
    srcs: list[str] = page.eval_on_selector_all(  # type: ignore[attr-defined]
        ".localizability-tiles img.leaflet-tile-loaded", "els => els.map(e => e.src)")
    return [s for s in srcs if f"/v1/regions/{region_id}/localizability/" in s]


def test_the_overlay_reloads_after_a_measurement(browser, server: str, crop_tif: Path) -> None:
    with httpx.Client(base_url=server, timeout=120) as http:
        region = Client(server, http=http).add_region(crop_tif, "crop", poll_s=0.2, altitude_m_min=380,
                                                      altitude_m_max=480)
        rid = region["id"]
        page = browser.new_page(viewport={"width": 1200, "height": 800})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(f"page error: {e}"))
        try:
            page.goto(server + "/")
            page.wait_for_selector("#feed-status[data-state=live]")
            page.wait_for_selector(f".region[data-region-id='{rid}'][data-state=ready]")
            page.click(f".region[data-region-id='{rid}'] button[title='zoom to the region']")
            page.check("#localizability-toggle")
            page.wait_for_function("document.querySelectorAll('.localizability-tiles img.leaflet-tile-loaded').length >= 1")
            before = tile_sources(page, rid)
            assert before and all("localizability%2F1" in s for s in before), before  # the map-only model

            r = http.post(f"/v1/regions/{rid}/localizability", json={"sources": ["crop16.tif"], "step": 3})
            assert r.status_code == 202, r.text
            job_id = r.json()["job"]["id"]
            deadline = time.monotonic() + 120
            while (job := http.get(f"/v1/jobs/{job_id}").json())["state"] in ("queued", "running"):
                assert time.monotonic() < deadline, job
                time.sleep(0.2)
            assert job["state"] == "succeeded", job
            model = http.get(f"/v1/regions/{rid}/localizability", params={"bbox": "0,0,1,1"}).json()["properties"]["model"]
            assert model.startswith("localizability/dates-1+")
            page.wait_for_function(  # the feed's job event made the overlay load the new map's tiles
                "m => [...document.querySelectorAll('.localizability-tiles img.leaflet-tile-loaded')]"
                ".some(e => e.src.includes(encodeURIComponent(m)))", arg=f"-{model}", timeout=30_000)
            assert len(page.locator(".localizability-tiles").all()) == 1  # replaced, not stacked
            assert errors == []
        finally:
            page.close()
