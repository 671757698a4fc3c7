"""The localizability overlay and route assessment in a real Chromium against a real server."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import httpx
from support import REPO

from viewer.chromium import BROWSER_MARKS

DOCS_SCREENSHOT = REPO / "docs" / "localizability.png"

pytestmark = BROWSER_MARKS


def test_overlay_legend_and_an_assessed_route(browser, base_url: str, sample_region: dict, client: httpx.Client,
                                              tmp_path: Path) -> None:
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    errors: list[str] = []
    page.on("console", lambda m: errors.append(f"console: {m.text}") if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(f"page error: {e}"))
    rid = sample_region["id"]
    try:
        page.goto(base_url + "/")
        page.wait_for_selector("#feed-status[data-state=live]")
        page.wait_for_selector(f".region[data-region-id='{rid}'][data-state=ready]")
        page.click(f".region[data-region-id='{rid}'] button[title='zoom to the region']")

        # the overlay: off until toggled, then the region's localizability tiles and a legend of the scale
        assert page.locator(".localizability-tiles").count() == 0
        page.check("#localizability-toggle")
        page.wait_for_function("document.querySelectorAll('.localizability-tiles img.leaflet-tile-loaded').length >= 1")
        srcs = page.eval_on_selector_all(".localizability-tiles img.leaflet-tile-loaded", "els => els.map(e => e.src)")
        assert all(f"/v1/regions/{rid}/localizability/" in s for s in srcs)
        page.wait_for_selector("#localizability-legend:not([hidden]) .stop")
        scale = client.get(f"/v1/regions/{rid}/localizability", params={"bbox": "0,0,1,1"}).json()["properties"]
        assert page.locator("#localizability-legend .stop").count() == len(scale["colour_scale"])
        assert f"{scale['reference_altitude_m']:g} m" in page.inner_text("#localizability-legend")

        # a route: three vertices clicked across the middle of the region, assessed, drawn by its samples
        box = page.locator("#map").bounding_box()
        assert box is not None
        page.select_option("#assess-region", rid)
        page.click("#assess-draw")
        for fx in (0.3, 0.5, 0.7):
            page.mouse.click(box["x"] + fx * box["width"], box["y"] + (0.4 + 0.2 * fx) * box["height"])
        page.wait_for_selector("path.route-draft", state="attached")
        page.fill("#assess-form input[name=altitude_m]", "430")
        page.click("#assess-run")
        page.wait_for_selector("#assess-result[data-samples]")
        samples = int(page.get_attribute("#assess-result", "data-samples") or 0)
        assert samples >= 5
        assert page.locator("path.assessed-route").count() == samples - 1
        text = page.inner_text("#assess-result")
        assert "available" in text and "longest gap" in text
        page.wait_for_timeout(500)
        page.screenshot(path=str(tmp_path / "localizability.png"))
        if os.environ.get("VNPS_UPDATE_DOCS") == "1":  # refresh the README's screenshot on request only
            shutil.copy(tmp_path / "localizability.png", DOCS_SCREENSHOT)

        page.uncheck("#localizability-toggle")
        page.wait_for_function("document.querySelectorAll('.localizability-tiles').length === 0")
        assert errors == []
    finally:
        page.close()
