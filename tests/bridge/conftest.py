"""Fixtures of the bridge tests: a real server over the shared NAIP region, recorded flights, a free port."""

from __future__ import annotations

import re
from collections.abc import Iterator

import pytest
from support import ServerThread

from app.config import Settings
from app.sim.recording import Flight
from app.store.models import Region

from .recorded import Straight, write_flight

# 56 frames: locked (six matches on one place and three times a rival's evidence: about 14 frames over this
# cross-year map), tracked until established (ten accepted fixes), then 8 frames of noise (the track coasts,
# then is lost), then locked and tracked again
LOST_AND_FOUND = Straight(56, noise=range(30, 38))


@pytest.fixture(scope="module")
def server(naip_region: tuple[Settings, Region]) -> Iterator[ServerThread]:
    """A real uvicorn server on 127.0.0.1 over the shared NAIP region (auth off)."""
    with ServerThread(naip_region[0]) as running:
        yield running


@pytest.fixture(scope="session")
def untold_flight(tmp_path_factory: pytest.TempPathFactory) -> Flight:
    """LOST_AND_FOUND as a vnps-flight/1 directory without telemetry: heading and height must come from MAVLink."""
    return write_flight(tmp_path_factory.mktemp("untold"), LOST_AND_FOUND, telemetry=False)


@pytest.fixture(scope="session")
def told_flight(tmp_path_factory: pytest.TempPathFactory) -> Flight:
    """LOST_AND_FOUND with its telemetry (exact heading and height) in the flight file."""
    return write_flight(tmp_path_factory.mktemp("told"), LOST_AND_FOUND, telemetry=True)


def url(server: ServerThread) -> str:
    return f"http://127.0.0.1:{server.port}"


def sessions_in(log: str) -> list[str]:
    """The session ids a bridge's log says it opened, in order."""
    return re.findall(r"session (\w+) open on region", log)
