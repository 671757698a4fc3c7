"""The viewer in a real Chromium against a real server: regions, upload + job, live track, one-shot fix."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import httpx
from affine import Affine
from support import REPO, ServerThread, make_settings, naip_rgb, write_geotiff

from app.client import Client
from app.store import open_stores
from viewer.chromium import BROWSER_MARKS
from viewer.flight import Flight, flight_frames

DOCS_SCREENSHOT = REPO / "docs" / "viewer.png"
FRAMES = 40

pytestmark = BROWSER_MARKS


def path_points(d: str | None) -> int:
    """How many vertices an SVG path's `d` attribute draws (M and L commands)."""
    return sum(d.count(c) for c in "ML") if d else 0


def test_viewer_end_to_end(browser, base_url: str, live_server, sample_region: dict, client: httpx.Client,
                           tmp_path: Path) -> None:
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    errors: list[str] = []
    page.on("console", lambda m: errors.append(f"console: {m.text}") if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(f"page error: {e}"))
    page.on("requestfailed", lambda r: errors.append(f"request failed: {r.url} {r.failure}"))
    rid = sample_region["id"]
    try:
        page.goto(base_url + "/")
        page.wait_for_selector("#feed-status[data-state=live]")

        # the sample region: listed as ready, its footprint drawn, its imagery loaded as tiles
        page.wait_for_selector(f".region[data-region-id='{rid}'][data-state=ready]")
        page.wait_for_selector(f"path.footprint[data-region-id='{rid}']", state="attached")
        page.wait_for_function("document.querySelectorAll('.region-tiles img.leaflet-tile-loaded').length >= 2")
        srcs = page.eval_on_selector_all(".region-tiles img.leaflet-tile-loaded", "els => els.map(e => e.src)")
        assert all(f"/v1/regions/{rid}/tiles/" in s for s in srcs)

        # upload a small GeoTIFF through the page and watch its job finish
        upload = write_geotiff(tmp_path / "field.tif", naip_rgb((500, 300, 256, 256)), "EPSG:32614",
                               Affine(1.0, 0, 488900.0, 0, -1.0, 5207000.0))
        page.click("#upload summary")
        page.fill("#upload-form input[name=name]", "uploaded field")
        page.set_input_files("#upload-form input[name=file]", str(upload))
        page.click("#upload-form button[type=submit]")
        page.wait_for_selector("#upload-result:has-text('queued as job')")
        job_id = page.inner_text("#upload-result").split()[-1]
        page.wait_for_selector(f".job[data-job-id='{job_id}'] .progress", state="attached")
        page.wait_for_selector(f".job[data-job-id='{job_id}'][data-state=succeeded]", timeout=120_000)
        assert page.get_attribute(f".job[data-job-id='{job_id}'] [role=progressbar]", "aria-valuenow") == "100"
        new_region = client.get(f"/v1/jobs/{job_id}").json()["region_id"]
        page.wait_for_selector(f".region[data-region-id='{new_region}'][data-state=ready]")

        # a short simulated flight over the sample region: its track and current position appear live
        frames = flight_frames(FRAMES)
        flight = Flight(base_url, rid, frames).start()
        assert flight.done.wait(180), "the flight did not finish"
        assert flight.error is None, flight.error
        located = [f for f in flight.fixes if f.get("lat") is not None]
        assert len(located) >= 2, [f.get("status") for f in flight.fixes]
        sid = flight.session_id
        card = f".session[data-session-id='{sid}']"
        page.wait_for_selector(f"{card}[data-live=true]")
        page.wait_for_function(f"document.querySelector(\"{card}\").textContent.includes('{FRAMES}')")
        page.click(f"{card} .zoom-track")
        page.wait_for_selector(f"path.position[data-session-id='{sid}']", state="attached")
        page.wait_for_function(
            f"(document.querySelector(\"path.track[data-session-id='{sid}']\")?.getAttribute('d') || '')"
            ".split(/[ML]/).length - 1 >= 2")
        d = page.get_attribute(f"path.track[data-session-id='{sid}']", "d")
        assert path_points(d) >= 2  # Leaflet may simplify nearly collinear points away
        state = page.get_attribute(card, "data-state")
        assert state == flight.fixes[-1]["status"]
        assert page.locator(f"{card} dd").count() >= 3  # position, frames, confidence, latency...
        page.wait_for_timeout(800)  # let the zoomed-in tiles arrive
        page.screenshot(path=str(tmp_path / "viewer-live.png"))
        if os.environ.get("VNPS_UPDATE_DOCS") == "1":  # refresh the README's screenshot on request only
            DOCS_SCREENSHOT.parent.mkdir(exist_ok=True)
            shutil.copy(tmp_path / "viewer-live.png", DOCS_SCREENSHOT)

        # a one-shot fix: drop one of the frames on the page
        header, jpeg = frames[FRAMES // 2]
        shot = tmp_path / "frame.jpg"
        shot.write_bytes(jpeg)
        page.select_option("#oneshot-region", rid)
        page.fill("#oneshot-form input[name=altitude_m]", f"{header['altitude_m']:.0f}")
        page.fill("#oneshot-form input[name=heading_deg]", f"{header['heading_deg']:.0f}")
        page.fill("#oneshot-form input[name=hfov_deg]", "60")
        page.set_input_files("#oneshot-file", str(shot))
        page.wait_for_selector("#oneshot-result .oneshot[data-status]", timeout=60_000)
        status = page.get_attribute("#oneshot-result .oneshot", "data-status")
        if status != "no_match":
            page.wait_for_selector("path.oneshot-fix", state="attached")
        assert page.locator("path.candidate").count() >= 1

        # the stream closes: the session stays on the map as closed, after a page reload too, with its exports
        flight.land()
        page.wait_for_selector(f"{card}[data-live=false]")
        page.reload()
        page.wait_for_selector("#feed-status[data-state=live]")
        page.wait_for_selector(f"{card}[data-live=false][data-state=closed]")
        page.wait_for_selector(f"path.track[data-session-id='{sid}']", state="attached")
        links = {a.get_attribute("data-format"): a.get_attribute("href")
                 for a in page.locator(f"{card} .exports a").all()}
        assert links == {f: f"/v1/sessions/{sid}/{p}" for f, p in
                         (("geojson", "track"), ("gpx", "track.gpx"), ("kml", "track.kml"))}
        for href in links.values():
            assert client.get(href).status_code == 200

        # adapting the uploaded region (two clicks): its job shows, and fails saying why (the map is too
        # small to hold out a validation strip); the region keeps serving
        adapt = f".region[data-region-id='{new_region}'] button.adapt"
        page.click(adapt)
        page.click(adapt)
        page.wait_for_selector(".job[data-state=failed]:has-text('adapt'):has-text('too small')")
        page.wait_for_selector(f".region[data-region-id='{new_region}'][data-state=ready] .meta.error")
        assert client.get(f"/v1/regions/{new_region}").json()["state"] == "ready"

        # deleting the uploaded region through the page (two clicks: arm, confirm)
        button = f".region[data-region-id='{new_region}'] button.danger"
        page.click(button)
        page.click(button)
        page.wait_for_selector(f".region[data-region-id='{new_region}']", state="detached")
        page.wait_for_selector(f".job[data-job-id='{job_id}']", state="detached")  # its jobs go with it
        assert client.get(f"/v1/regions/{new_region}").status_code == 404
        page.screenshot(path=str(tmp_path / "viewer-end.png"))
    finally:
        page.close()
    assert not errors, errors


def test_viewer_sends_the_api_key_when_auth_is_on(browser, tmp_path: Path, model_dir: Path, small_geotiff: Path) -> None:
    settings = make_settings(tmp_path / "data", model_dir, auth=True, run_worker=True, worker_poll_s=0.2)
    stores = open_stores(settings)
    _, key = stores.keys.create_key("viewer", "operator")
    stores.close()
    with ServerThread(settings) as server:
        base = f"http://127.0.0.1:{server.port}"
        with Client(base, api_key=key, timeout=60) as api:
            region = api.add_region(small_geotiff, "small", timeout_s=120, poll_s=0.2)
        page = browser.new_page()
        errors: list[str] = []
        try:
            page.goto(base + "/")
            page.wait_for_selector("#feed-status[data-state=refused]")
            page.wait_for_selector("#notice:has-text('API key')")
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.fill("#api-key", key)
            with page.expect_navigation():
                page.press("#api-key", "Enter")
            page.wait_for_selector("#feed-status[data-state=live]")
            page.wait_for_selector(f".region[data-region-id='{region['id']}'][data-state=ready]")
            page.wait_for_selector(".region-tiles img.leaflet-tile-loaded")
            src = page.get_attribute(".region-tiles img.leaflet-tile-loaded", "src")
            assert src and f"token={key}" in src
            assert page.evaluate("localStorage.getItem('vnps.apiKey')") == key
            # jobs load apart from the regions: wait for the list, then there must be exactly the one job
            page.wait_for_selector(".job[data-state=succeeded]")
            assert page.locator(".job[data-state=succeeded]").count() == 1  # jobs: an operator key
        finally:
            page.close()
    assert not errors, errors
