"""The real-photo crash, reproduced with frames of ours: a tilted oblique frame sent with only its field of
view, and keypoint proposals with degenerate or extreme scales. The answer is a fix or a clear no_match,
within the memory ceiling."""

from __future__ import annotations

import cv2
import httpx
import numpy as np
import pytest
from support import NAIP_2012, naip_rgb

from app.config import Settings
from app.localize.frame import Telemetry, decode_image
from app.localize.keypoints import MapKeypoints, PoseGuess
from app.services import open_services
from app.store.models import Region
from reliability.servers import ServerProcess


def oblique_frame(width: int = 1200, height: int = 900) -> bytes:
    """A 1200 x 900 JPEG of a map patch seen from a strongly tilted camera (the far edge squeezed to a third)."""
    patch = naip_rgb((250, 200, 480, 360), NAIP_2012).transpose(1, 2, 0)
    h, w = patch.shape[:2]
    src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    dst = np.float32([[w / 3, 0], [2 * w / 3, 0], [w, h], [0, h]])
    tilted = cv2.warpPerspective(patch, cv2.getPerspectiveTransform(src, dst), (w, h), borderMode=cv2.BORDER_REFLECT)
    big = cv2.resize(tilted, (width, height), interpolation=cv2.INTER_CUBIC)
    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(big, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return jpeg.tobytes()


def test_a_tilted_oblique_frame_with_only_hfov_is_answered_within_the_ceiling(
    naip_process: ServerProcess, naip_region: tuple[Settings, Region],
) -> None:
    settings, region = naip_region
    image = oblique_frame()
    naip_process.reset_peak()
    before = naip_process.rss_mb()
    r = httpx.post(f"{naip_process.url}/v1/localize", data={"region_id": region.id, "hfov_deg": "70"},
                   files={"image": ("oblique.jpg", image, "image/jpeg")}, timeout=300)
    growth = naip_process.peak_mb() - before
    assert r.status_code == 200, r.text
    assert r.json()["status"] in ("ok", "ambiguous", "no_match")
    assert growth < settings.request_memory_mb, f"grew by {growth:.0f} MB"
    assert naip_process.alive()


@pytest.mark.parametrize("scale", [0.0, float("nan"), float("inf"), 1e5])
def test_keypoint_proposals_with_degenerate_scales(scale: float, naip_region: tuple[Settings, Region],
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    settings, region = naip_region
    frame = decode_image(oblique_frame())

    def propose(self: MapKeypoints, _: np.ndarray) -> PoseGuess:
        return PoseGuess(heading_deg=33.0, scale=scale, cx=400.0, cy=300.0, inliers=40)

    monkeypatch.setattr(MapKeypoints, "guess", propose)
    with open_services(settings, ort_threads=1) as services:
        fix = services.engine.localize(region.id, frame, Telemetry(hfov_deg=70.0))
    assert fix.status in ("ok", "ambiguous", "no_match")
    assert fix.status == "no_match" or (fix.lat is not None and np.isfinite(fix.lat))
