"""Work stops when its client has gone: a one-shot whose client disconnects stops at its next step and frees
its slot, instead of keeping the cores busy until it ends."""

from __future__ import annotations

import threading
import time
from typing import Any

import httpx
import pytest
from support import ServerThread

import app.localize.register as register
from app.config import Settings
from app.store.models import Region


def test_a_one_shot_stops_when_its_client_goes(naip_region: tuple[Settings, Region], frame: bytes,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    settings, region = naip_region
    calls: list[float] = []
    original = register.place

    def slow_place(*args: Any, **kwargs: Any) -> Any:  # every dense placement takes 0.1 s more
        calls.append(time.monotonic())
        time.sleep(0.1)
        return original(*args, **kwargs)

    monkeypatch.setattr(register, "place", slow_place)
    monkeypatch.setattr("app.localize.oneshot.place", slow_place)
    settings = settings.model_copy(update={"work_concurrency": 1})
    with ServerThread(settings) as server:
        url = f"http://127.0.0.1:{server.port}/v1/localize"
        form = {"region_id": region.id, "hfov_deg": "60"}  # no heading, no altitude: 48 hypotheses to verify

        def give_up() -> None:
            try:
                httpx.post(url, data=form, files={"image": ("f.jpg", frame, "image/jpeg")}, timeout=1.0)
            except httpx.TimeoutException:
                pass

        client = threading.Thread(target=give_up)
        client.start()
        client.join(10)
        gone_at = time.monotonic()
        time.sleep(1.5)
        # the slot is free again: a quick request (heading and altitude given) gets through at once
        start = time.monotonic()
        quick = httpx.post(url, data={**form, "altitude_m": "400", "heading_deg": "0"},
                           files={"image": ("f.jpg", frame, "image/jpeg")}, timeout=60)
        waited = time.monotonic() - start
    after = [t for t in calls if gone_at + 0.6 < t < start]  # the server notices within a poll and a step
    assert calls, "the slow request never reached dense registration"
    assert quick.status_code == 200
    assert len(after) <= 2, f"{len(after)} placements ran after the client had gone"
    assert waited < 8.0
