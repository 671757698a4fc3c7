"""Fixtures of the reliability suite: a `vnps serve` process over the shared NAIP region, PNG bombs."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from support import NAIP_2020

from app.config import Settings
from app.sim.flight import Camera, load_rgb, render_flight
from app.sim.route import RouteSpec, make_route
from app.store.models import Region
from reliability.servers import ServerProcess, png_bomb


@pytest.fixture(scope="package")
def naip_process(naip_region: tuple[Settings, Region], tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    """`vnps serve` over the shared NAIP region (auth off, loopback)."""
    settings, _ = naip_region
    with ServerProcess(settings, tmp_path_factory.mktemp("logs") / "server.log") as server:
        yield server


@pytest.fixture(scope="package")
def frame() -> bytes:
    """One simulated JPEG frame over the 2020 NAIP image (the region's map is 2012), at 400 m looking north."""
    image, transform = load_rgb(NAIP_2020)
    x0, y1 = transform.c, transform.f
    spec = RouteSpec((x0 + 800, x0 + 1600), (y1 - 1600, y1 - 800), length_m=60.0, speed_mps=30.0, fps=2.0,
                     altitude_m=(400.0, 400.0), seed=5)
    return next(iter(render_flight(image, transform, make_route(spec)[:1], Camera(), seed=5))).jpeg


@pytest.fixture(scope="package")
def bombs() -> dict[str, bytes]:
    """The 8000 x 8000 and 30000 x 30000 PNG bombs of the finding."""
    return {"8000": png_bomb(8000, 8000), "30000": png_bomb(30000, 30000)}
