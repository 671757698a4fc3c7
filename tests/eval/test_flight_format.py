"""`vnps-flight/1` with and without the attitude fields, what replay sends, and the image-centre error."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from support import naip_rgb, write_geotiff

from app.eval.evaluate import MethodRun, Scenario, _record
from app.eval.report import COLUMNS, write_report
from app.sim.attitude import TILTED
from app.sim.flight import Camera, Occluders
from app.sim.recording import FlightWriter, read_flight, to_lonlat
from app.sim.replay import fix_center_lonlat, frame_header, frame_telemetry
from app.sim.simulate import SimConfig, describe_scaling, simulate

CRS = "EPSG:32614"
REGION = {"id": "r1", "gsd_m": 1.0, "cell_size_m": 100.0, "cells": 4}


def old_flight(root: Path) -> Path:
    """A flight written before the attitude fields existed (truth x/y, altitude and heading telemetry)."""
    (root / "frames").mkdir(parents=True)
    frames = []
    for i in range(3):
        (root / "frames" / f"{i:06d}.jpg").write_bytes(b"\xff\xd8not a real jpeg")
        frames.append({"seq": i, "t": float(i), "file": f"frames/{i:06d}.jpg",
                       "truth": {"x": 487500.0 + 10 * i, "y": 5207900.0, "altitude_m": 100.0, "heading_deg": 90.0},
                       "telemetry": {"altitude_m": 101.0, "heading_deg": 91.0, "hfov_deg": 60.0}})
    doc = {"format": "vnps-flight/1", "name": "old", "source": "simulated", "crs": CRS,
           "camera": {"width_px": 256, "height_px": 192, "hfov_deg": 60.0}, "frames": frames}
    (root / "flight.json").write_text(json.dumps(doc))
    return root


def run_of(xy: list[tuple[float, float]], center: list[tuple[float, float]] | None = None) -> MethodRun:
    return MethodRun("ours", np.array(xy, float), [10.0] * len(xy), 100.0, 1.0,
                     center_xy=None if center is None else np.array(center, float))


def test_an_old_flight_file_loads_and_evaluates_with_the_image_centre_at_the_truth(tmp_path: Path) -> None:
    flight = read_flight(old_flight(tmp_path / "old"))
    assert flight.image_center_xy() == pytest.approx(flight.truth_xy())
    assert flight.frames[0].image_center == (487500.0, 5207900.0)
    # replay sends what the file has: no roll / pitch
    assert frame_header(flight.frames[0], True) == {"type": "frame", "seq": 0, "t": 0.0, "hfov_deg": 60.0,
                                                    "altitude_m": 101.0, "heading_deg": 91.0}
    assert describe_scaling(flight) == "recorded flight"
    estimates = [(487503.0, 5207904.0), (math.nan, math.nan), (487520.0, 5207900.0)]
    sc = Scenario("old", tmp_path / "map.tif", (60.0, 120.0), [flight.root], telemetry=(True,), methods=("ours",))
    rec = _record(sc, flight, flight.root, True, run_of(estimates), REGION, 0.0)
    assert rec["errors_m"] == [5.0, None, 0.0]
    assert rec["center_errors_m"] == rec["errors_m"]
    assert rec["center_metrics"]["rmse_m"] == pytest.approx(rec["metrics"]["rmse_m"])
    assert rec["tilt_deg"] is None and rec["attitude"] is True


def tilted_flight(root: Path) -> Path:
    writer = FlightWriter(root, "R1-tilt", CRS, {"width_px": 256, "height_px": 192, "hfov_deg": 60.0},
                          source="simulated", route={"name": "R1", "flown_m": 20.0, "frames": 2,
                                                     "altitude_m": [100.0, 100.0]})
    for i in range(2):
        x, y = 487500.0 + 10 * i, 5207900.0
        writer.add(b"\xff\xd8", float(i),
                   {"x": x, "y": y, "altitude_m": 100.0, "heading_deg": 0.0, "roll_deg": 0.0, "pitch_deg": 10.0,
                    "image_center": {"x": x, "y": y + 100.0 * math.tan(math.radians(10.0))}},
                   {"altitude_m": 100.0, "heading_deg": 0.0, "hfov_deg": 60.0, "roll_deg": 0.3, "pitch_deg": 9.6})
    writer.close()
    return root


def test_the_attitude_fields_round_trip_and_replay_sends_them_unless_told_not_to(tmp_path: Path) -> None:
    flight = read_flight(tilted_flight(tmp_path / "tilt"))
    f = flight.frames[0]
    assert f.truth["roll_deg"] == 0.0 and f.truth["pitch_deg"] == 10.0
    assert f.image_center == pytest.approx((487500.0, 5207900.0 + 17.633), abs=1e-3)
    assert frame_telemetry(f, True) == {"hfov_deg": 60.0, "altitude_m": 100.0, "heading_deg": 0.0,
                                        "roll_deg": 0.3, "pitch_deg": 9.6}
    assert frame_telemetry(f, True, attitude=False) == {"hfov_deg": 60.0, "altitude_m": 100.0, "heading_deg": 0.0}
    assert frame_telemetry(f, False) == {"hfov_deg": 60.0}
    assert "camera tilt median 10.0 deg, max 10.0 deg" in describe_scaling(flight)
    # an image centre given as lat/lon only is filled in the flight CRS
    doc = json.loads((flight.root / "flight.json").read_text())
    lon, lat = to_lonlat(CRS, [487500.0], [5207950.0])
    doc["frames"][1]["truth"]["image_center"] = {"lat": lat[0], "lon": lon[0]}
    (flight.root / "flight.json").write_text(json.dumps(doc))
    again = read_flight(flight.root)
    assert again.frames[1].image_center == pytest.approx((487500.0, 5207950.0), abs=1e-3)


def test_the_fix_image_centre_is_its_own_or_its_position() -> None:
    lon, lat = to_lonlat(CRS, [487510.0], [5207920.0])
    fix = {"lat": 47.0, "lon": -99.0, "crs": CRS}
    assert fix_center_lonlat(fix) == (-99.0, 47.0)  # a fix without image_center: a nadir view
    assert fix_center_lonlat(fix | {"image_center": {"lat": 47.1, "lon": -99.1, "x": 1.0, "y": 2.0}}) == (-99.1, 47.1)
    assert fix_center_lonlat(fix | {"image_center": {"x": 487510.0, "y": 5207920.0}}) == pytest.approx((lon[0], lat[0]))
    assert fix_center_lonlat({"lat": None, "lon": None}) is None


def test_the_report_shows_the_image_centre_error_beside_the_nadir_error(tmp_path: Path) -> None:
    flight = read_flight(tilted_flight(tmp_path / "tilt"))
    truth = flight.truth_xy()
    nadir_est = [(truth[0, 0] + 3.0, truth[0, 1] + 4.0), (truth[1, 0], truth[1, 1] + 17.633)]  # an engine that
    centre_est = [(truth[0, 0] + 3.0, truth[0, 1] + 4.0 + 17.633), (truth[1, 0], truth[1, 1] + 17.633)]  # ignores tilt
    with_att = Scenario("tilt", tmp_path / "map.tif", (60.0, 150.0), [flight.root], telemetry=(True,), methods=("ours",))
    without = Scenario("tilt-noatt", tmp_path / "map.tif", (60.0, 150.0), [flight.root], telemetry=(True,),
                       methods=("ours",), attitude=False)
    recs = [_record(with_att, flight, flight.root, True, run_of(nadir_est, centre_est), REGION, 0.0),
            _record(without, flight, flight.root, True, run_of(nadir_est), REGION, 0.0)]
    assert recs[0]["center_errors_m"] == [5.0, 0.0]
    assert recs[0]["errors_m"] == [5.0, 17.63]
    assert recs[1]["center_errors_m"] == [pytest.approx(math.hypot(3.0, 4.0 - 17.633), abs=0.01), 0.0]
    assert recs[1]["attitude"] is False and recs[0]["tilt_deg"] == {"median": 10.0, "max": 10.0}
    out = tmp_path / "report"
    doc = write_report(out, recs, [with_att, without], {"command": "vnps eval", "date": "-", "machine": "-",
                                                        "models": "-"}, plots=False)
    assert doc["records"][0]["center_metrics"]["rmse_m"] == pytest.approx(math.sqrt(12.5), abs=0.01)
    md = (out / "report.md").read_text()
    assert "center RMSE m" in COLUMNS and COLUMNS[:12] == ("RMSE m", "max m", "std m", "median m", "<=5 m", "<=10 m",
                                                            "<=25 m", "fixed", "p50 ms", "p95 ms", "mem MB", "model MB")
    assert "| method | telemetry | RMSE m | max m |" in md and "| model MB | center RMSE m |" in md
    rmse, centre = recs[0]["metrics"]["rmse_m"], recs[0]["center_metrics"]["rmse_m"]
    assert f"| ours | yes | {rmse:.2f} |" in md and md.count(f" | {centre:.2f} |") >= 1
    assert "| ours | yes, no attitude |" in md
    assert "## Nadir and image centre (ours)" in md
    assert f"| tilt | R1-tilt | yes | 10.0 / 10.0 | {rmse:.2f} | {centre:.2f} | 100% |" in md
    json.loads((out / "report.json").read_text())


def test_simulate_writes_the_attitude_fields(tmp_path: Path) -> None:
    from affine import Affine

    tif = write_geotiff(tmp_path / "map.tif", naip_rgb((100, 100, 400, 400)), CRS,
                        Affine(1.0, 0.0, 487000.0, 0.0, -1.0, 5208000.0))
    cfg = SimConfig(route="R1", length_factor=0.03, camera=Camera(width_px=64, height_px=48, attitude=TILTED),
                    occluders=Occluders(cars=2, clouds=1), altitude_m=(60.0, 90.0), name="R1-t", seed=3)
    flight = simulate(tif, tif, tmp_path / "flight", cfg, progress=False)
    assert flight.name == "R1-t" and len(flight.frames) >= 2
    lo, hi = flight.meta["route"]["altitude_m"]
    assert hi / lo == pytest.approx(1.5)  # 60-90 m, raised so the footprint spans 80 map px
    for f in flight.frames:
        assert {"roll_deg", "pitch_deg", "image_center"} <= set(f.truth)
        assert {"roll_deg", "pitch_deg"} <= set(f.telemetry)
        assert abs(f.telemetry["roll_deg"] - f.truth["roll_deg"]) < 3.0
        centre = f.image_center
        assert centre is not None
        tilt = math.hypot(centre[0] - f.truth["x"], centre[1] - f.truth["y"])
        roll, pitch = math.radians(f.truth["roll_deg"]), math.radians(f.truth["pitch_deg"])
        assert tilt == pytest.approx(f.truth["altitude_m"] * math.tan(math.acos(math.cos(roll) * math.cos(pitch))),
                                     rel=1e-4)  # the angles are stored to 1e-4 deg
    assert flight.camera["attitude"]["max_tilt_deg"] == 20.0
