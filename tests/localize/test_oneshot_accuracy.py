"""Acceptance: one-shot fixes of 2020 frames against the 2012 map land within 25 m, through the API."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from support import DEMO_ALTITUDES, NAIP_2020, api_client

from app.config import Settings
from app.geo.camera import footprint_m
from app.sim.flight import load_rgb
from app.sim.render import render_view
from app.store.models import Region

PLACES = 10
NEEDED = 8
TOLERANCE_M = 25.0
HFOV_DEG = 60.0
FRAME_PX = 256
MARGIN_M = 400.0  # keep the frame (up to ~550 m wide) inside the map


def localization_errors(settings: Settings, region: Region, seed: int = 2020) -> list[float]:
    """Errors (m) of one-shot fixes of frames cut from the 2020 image at random places and headings."""
    image, transform = load_rgb(NAIP_2020)
    gsd = abs(transform.a)
    x0, y1 = transform.c, transform.f
    x1, y0 = x0 + image.shape[1] * gsd, y1 - image.shape[0] * gsd
    rng = np.random.default_rng(seed)
    errors = []
    with api_client(settings) as client:
        for _ in range(PLACES):
            x = rng.uniform(x0 + MARGIN_M, x1 - MARGIN_M)
            y = rng.uniform(y0 + MARGIN_M, y1 - MARGIN_M)
            heading = rng.uniform(0, 360)
            altitude = rng.uniform(*DEMO_ALTITUDES)
            ratio = footprint_m(altitude, HFOV_DEG) / FRAME_PX / gsd
            view = render_view(image, tuple(~transform @ (x, y)), heading, ratio, FRAME_PX)  # type: ignore[arg-type]
            jpeg = cv2.imencode(".jpg", cv2.cvtColor(view, cv2.COLOR_RGB2BGR))[1].tobytes()
            r = client.post("/v1/localize", files={"image": ("frame.jpg", jpeg, "image/jpeg")},
                            data={"region_id": region.id, "altitude_m": altitude, "heading_deg": heading,
                                  "hfov_deg": HFOV_DEG})
            assert r.status_code == 200, r.text
            fix = r.json()
            errors.append(math.hypot(fix["x"] - x, fix["y"] - y) if fix["x"] is not None else math.inf)
    return errors


@pytest.mark.slow
def test_oneshot_fixes_within_25_m(shipped_model_dir: Path, naip_region: tuple[Settings, Region]) -> None:
    settings, region = naip_region
    assert settings.model_dir == shipped_model_dir
    errors = localization_errors(settings, region)
    print("one-shot errors (m):", ", ".join(f"{e:.1f}" for e in errors))
    good = sum(e <= TOLERANCE_M for e in errors)
    assert good >= NEEDED, f"only {good}/{PLACES} fixes within {TOLERANCE_M:g} m: {[round(e, 1) for e in errors]}"
