"""The fix fields an autopilot needs, over a real server: velocity, covariance, capture time, altitude above
mean sea level (passed through, or from the region's ground elevation) and vehicle yaw."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError
from support import NAIP_2012, ServerThread, api_client, centre_frame_jpeg, make_settings, wait_job
from viewer.flight import flight_frames

from app.api.schemas import FrameHeader
from app.client import Client, StreamRefused
from app.config import Settings
from app.store.models import Region

SIGMA_95 = 2.4477
T0_USEC = 1_790_000_000_000_000  # 2026-09-21


@pytest.fixture(scope="module")
def server(naip_region: tuple[Settings, Region]) -> Iterator[ServerThread]:
    with ServerThread(naip_region[0]) as running:
        yield running


def major_sigma(cov: dict[str, float]) -> float:
    """1-sigma of the covariance's major axis."""
    return math.sqrt(float(np.linalg.eigvalsh(np.array([[cov["ee"], cov["en"]], [cov["en"], cov["nn"]]])).max()))


def test_stream_fixes_carry_time_yaw_velocity_covariance_and_msl_altitude(
        server: ServerThread, naip_region: tuple[Settings, Region]) -> None:
    _, region = naip_region
    frames = flight_frames(22)  # the lock needs six matches on one place: eight frames or more
    answers: list[tuple[dict[str, Any], dict[str, Any], int, int]] = []
    with Client(f"http://127.0.0.1:{server.port}", timeout=60) as vnps, \
            vnps.stream(region.id, camera_yaw_offset_deg=20.0) as stream:
        for i, (header, jpeg) in enumerate(frames):
            sent = dict(header)
            if i % 2 == 0:
                sent["time_usec"] = T0_USEC + i * 500_000
            if i == 3:
                sent["altitude_msl_m"] = 912.5
            before = time.time_ns() // 1000
            answer = stream.send(sent, jpeg)
            answers.append((sent, answer, before, time.time_ns() // 1000))
        bad_time = stream.send({**frames[0][0], "seq": 90, "time_usec": -5}, frames[0][1])  # (its image: an error too)
    assert bad_time["type"] == "error" and bad_time["code"] == "bad_message" and "time_usec" in bad_time["message"]
    with pytest.raises(ValidationError, match="time_usec"):
        FrameHeader.model_validate({"type": "frame", "seq": 1, "t": 0.0, "time_usec": 10**20})  # year 3e6
    tracking = 0
    with_velocity = 0
    for i, (sent, fix, before, after) in enumerate(answers):
        assert fix["type"] == "fix"
        if i % 2 == 0:
            assert fix["time_usec"] == sent["time_usec"]
        else:  # the receive time
            assert before <= fix["time_usec"] <= after
        assert fix["altitude_msl_m"] == (912.5 if i == 3 else None)  # this region has no ground elevation
        if fix["heading_deg"] is not None:
            assert fix["yaw_deg"] == pytest.approx((fix["heading_deg"] - 20.0) % 360.0, abs=1e-3)
        if fix["status"] != "tracking":
            assert fix["velocity_mps"] is None and fix["speed_accuracy_mps"] is None
            continue
        tracking += 1
        assert fix["altitude_m"] == pytest.approx(sent["altitude_m"])
        cov = fix["covariance_m2"]
        assert major_sigma(cov) * SIGMA_95 == pytest.approx(fix["uncertainty_m"], rel=2e-3)
        velocity = fix["velocity_mps"]
        if velocity is not None:
            with_velocity += 1
            assert 0 < fix["speed_accuracy_mps"] <= 10.0
            speed = math.hypot(velocity["east"], velocity["north"])
            course = math.degrees(math.atan2(velocity["east"], velocity["north"]))
            assert speed == pytest.approx(30.0, abs=8.0)  # the flight: 30 m/s along its heading
            # a constant-velocity filter lags in turns (this route turns up to 15 degrees a frame); the straight
            # flight of tests/localize/test_grid_north.py checks the course to 4 degrees
            assert abs((course - sent["heading_deg"] + 180.0) % 360.0 - 180.0) < 45.0
    assert tracking >= 8 and with_velocity >= 5


def test_a_bad_camera_yaw_offset_is_refused(server: ServerThread, naip_region: tuple[Settings, Region]) -> None:
    with Client(f"http://127.0.0.1:{server.port}") as vnps:
        with pytest.raises(StreamRefused) as refused, vnps.stream(naip_region[1].id, camera_yaw_offset_deg=math.nan):
            pass
    assert refused.value.code == "invalid_input" and "camera_yaw_offset_deg" in refused.value.detail


def test_ground_elevation_gives_msl_altitude_and_re_ingest_replaces_it(tmp_path: Path, model_dir: Path,
                                                                        crop_tif: Path) -> None:
    settings = make_settings(tmp_path / "data", model_dir, run_worker=True)
    jpeg = centre_frame_jpeg(crop_tif)
    with api_client(settings) as api:
        with crop_tif.open("rb") as fh:
            created = api.post("/v1/regions", files={"file": ("crop.tif", fh, "image/tiff")},
                               data={"name": "elevated", "altitude_m_min": "380", "altitude_m_max": "480",
                                     "ground_elevation_m": "250.5"})
        assert created.status_code == 202, created.text
        rid = created.json()["region"]["id"]
        assert created.json()["region"]["ground_elevation_m"] == 250.5
        assert wait_job(api, created.json()["job"]["id"], 120)["state"] == "succeeded"
        form = {"region_id": rid, "altitude_m": "430", "heading_deg": "30", "hfov_deg": "60"}
        before = time.time_ns() // 1000
        fix = api.post("/v1/localize", files={"image": ("f.jpg", jpeg, "image/jpeg")}, data=form).json()
        after = time.time_ns() // 1000
        given = api.post("/v1/localize", files={"image": ("f.jpg", jpeg, "image/jpeg")},
                         data=form | {"altitude_msl_m": "700", "time_usec": str(T0_USEC),
                                      "camera_yaw_offset_deg": "-90"}).json()
        bad = api.post("/v1/localize", files={"image": ("f.jpg", jpeg, "image/jpeg")},
                       data=form | {"time_usec": "-1"})
        with NAIP_2012.open("rb") as fh:
            again = api.post(f"/v1/regions/{rid}/ingest", files={"file": ("map.tif", fh, "image/tiff")},
                             data={"ground_elevation_m": "300"})
        too_high = api.post(f"/v1/regions/{rid}/ingest", data={"source": "x.tif", "ground_elevation_m": "99999"})
        assert again.status_code == 202, again.text
        assert api.get(f"/v1/regions/{rid}").json()["ground_elevation_m"] == 300.0  # at once, not at publish
        wait_job(api, again.json()["job"]["id"], 300)
    assert fix["status"] == "ok" and fix["altitude_m"] == 430.0
    assert fix["altitude_msl_m"] == pytest.approx(680.5)
    assert before <= fix["time_usec"] <= after
    assert fix["yaw_deg"] == pytest.approx(fix["heading_deg"])  # no camera offset given
    assert given["altitude_msl_m"] == 700.0 and given["time_usec"] == T0_USEC
    assert given["yaw_deg"] == pytest.approx((given["heading_deg"] + 90.0) % 360.0)
    assert given["covariance_m2"]["en"] == 0.0  # a one-shot fix has no filter: a circle
    assert major_sigma(given["covariance_m2"]) * SIGMA_95 == pytest.approx(given["uncertainty_m"], rel=2e-3)
    assert given["velocity_mps"] is None
    assert bad.status_code == 422 and bad.json()["detail"].startswith("time_usec")
    assert too_high.status_code == 422 and "ground_elevation_m" in too_high.json()["detail"]
