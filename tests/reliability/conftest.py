"""Fixtures of the reliability suite: a `vnps serve` process over the shared NAIP region, PNG bombs."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from app.config import Settings
from app.store.models import Region
from reliability.servers import ServerProcess, png_bomb


@pytest.fixture(scope="package")
def naip_process(naip_region: tuple[Settings, Region], tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    """`vnps serve` over the shared NAIP region (auth off, loopback)."""
    settings, _ = naip_region
    with ServerProcess(settings, tmp_path_factory.mktemp("logs") / "server.log") as server:
        yield server


@pytest.fixture(scope="package")
def bombs() -> dict[str, bytes]:
    """The 8000 x 8000 and 30000 x 30000 PNG bombs of the finding."""
    return {"8000": png_bomb(8000, 8000), "30000": png_bomb(30000, 30000)}
