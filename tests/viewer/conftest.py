"""Fixtures for the viewer tests: one real server (uvicorn in a thread) with the NAIP sample ingested."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from support import ServerThread, make_settings

from app.config import Settings
from app.demo import ensure_sample_region
from viewer.chromium import CHROMIUM


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    """A headless Chromium (Debian's, driven by Playwright) for one test module."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="needs playwright (the dev extra)")
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=str(CHROMIUM), headless=True,
            args=["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update"],
        )
        yield browser
        browser.close()


@pytest.fixture(scope="session")
def viewer_settings(tmp_path_factory: pytest.TempPathFactory, model_dir: Path) -> Settings:
    """Auth off, a fresh data dir, the in-process worker on."""
    return make_settings(tmp_path_factory.mktemp("viewer-data"), model_dir, run_worker=True,
                         session_idle_s=300.0, worker_poll_s=0.2)


@pytest.fixture(scope="session")
def live_server(viewer_settings: Settings) -> Iterator[ServerThread]:
    """A real VNPS server (uvicorn in a thread) on a free loopback port."""
    with ServerThread(viewer_settings) as server:
        yield server


@pytest.fixture(scope="session")
def base_url(live_server: ServerThread) -> str:
    return f"http://127.0.0.1:{live_server.port}"


@pytest.fixture(scope="session")
def client(base_url: str) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=base_url, timeout=120) as c:
        yield c


@pytest.fixture(scope="session")
def sample_region(client: httpx.Client) -> dict:
    """The bundled 2012 NAIP image ingested through the API (altitudes 380-480 m), as `vnps demo` does."""
    return ensure_sample_region(client)
