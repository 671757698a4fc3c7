"""A one-shot fix is claimed (`ok`) only when it is confident enough; below that it is `ambiguous`."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from app.localize.engine import Engine
from app.localize.frame import Telemetry

from .imagery import HFOV_DEG, Raster


def _engine(engine: Engine, claim: float) -> Engine:
    config = replace(engine.config, oneshot=replace(engine.config.oneshot, claim_min_confidence=claim))
    return Engine(engine.settings, engine.store, engine.encoders, config)


def test_a_fix_below_the_claim_confidence_keeps_its_position_but_is_not_claimed(
        engine: Engine, region_id: str, map_2012: Raster) -> None:
    rng = np.random.default_rng(11)
    pose = map_2012.random_pose(rng)
    rgb = map_2012.frame(pose, rng)
    telemetry = Telemetry(altitude_m=pose.altitude_m, heading_deg=pose.heading_deg, hfov_deg=HFOV_DEG)
    claimed = engine.localize(region_id, rgb, telemetry)
    assert claimed.status == "ok" and claimed.confidence >= engine.config.oneshot.claim_min_confidence
    doubtful = _engine(engine, claimed.confidence + 1e-6).localize(region_id, rgb, telemetry)
    assert doubtful.status == "ambiguous"
    assert (doubtful.x, doubtful.y) == (claimed.x, claimed.y) and doubtful.confidence == claimed.confidence
