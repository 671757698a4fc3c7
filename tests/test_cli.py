"""The `vnps` command line: help with examples for every command, ingest, regions, localize, keys."""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest
import rasterio
from support import VNPS

from app.cli import _parser, main


def subcommands() -> list[str]:
    """Every subcommand the parser knows (including optional ones such as train and eval)."""
    parser = _parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sorted(action.choices)


def test_every_command_has_help_with_an_example(capsys: pytest.CaptureFixture[str]) -> None:
    names = subcommands()
    assert {"serve", "worker", "ingest", "localize", "regions", "keys", "demo"} <= set(names)
    for name in names:
        with pytest.raises(SystemExit) as exited:
            main([name, "--help"])
        assert exited.value.code == 0
        out = capsys.readouterr().out
        assert f"vnps {name}" in out and "example" in out.lower(), name


def test_console_script_help_lists_the_commands() -> None:
    run = subprocess.run([str(VNPS), "--help"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0
    for name in ("serve", "worker", "ingest", "localize", "regions", "keys", "demo"):
        assert f"    {name}" in run.stdout


@pytest.fixture(scope="module")
def cli_env(tmp_path_factory: pytest.TempPathFactory, model_dir: Path) -> dict[str, str]:
    """Environment for `vnps` over a fresh data dir."""
    data = tmp_path_factory.mktemp("cli-data")
    return os.environ | {"VNPS_DATA_DIR": str(data), "VNPS_MODEL_DIR": str(model_dir), "VNPS_ORT_THREADS": "1"}


def vnps(env: dict[str, str], *args: str) -> subprocess.CompletedProcess[str]:
    """Run the console script."""
    return subprocess.run([str(VNPS), *args], env=env, capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def cli_region(cli_env: dict[str, str], small_geotiff: Path) -> dict[str, object]:
    """`vnps ingest` of the small GeoTIFF; returns what it printed."""
    run = vnps(cli_env, "ingest", str(small_geotiff), "--name", "cli-map", "--cell-size-m", "64", "--stride-m", "32")
    assert run.returncode == 0, run.stderr
    assert "ingest cli-map" in run.stderr and "100%" in run.stderr and "encoded 49/49 cells" in run.stderr
    return json.loads(run.stdout.strip().splitlines()[-1])


def test_ingest_prints_the_region_as_json(cli_region: dict[str, object]) -> None:
    assert cli_region["state"] == "ready" and cli_region["cells"] == 49 and cli_region["error"] is None
    assert isinstance(cli_region["region"], str) and len(cli_region["region"]) == 12


def test_ingest_of_a_bad_file_is_refused_with_the_reason(cli_env: dict[str, str], tmp_path: Path) -> None:
    bad = tmp_path / "notes.tif"
    bad.write_text("not a raster")
    run = vnps(cli_env, "ingest", str(bad), "--name", "bad")
    assert run.returncode == 2  # refused before a region exists, as the API refuses it with 422
    assert "not a readable raster" in run.stderr
    assert "bad" not in vnps(cli_env, "regions", "list").stdout


def test_regions_list_shows_it(cli_env: dict[str, str], cli_region: dict[str, object]) -> None:
    run = vnps(cli_env, "regions", "list")
    assert run.returncode == 0
    line = next(ln for ln in run.stdout.splitlines() if ln.startswith(str(cli_region["region"])))
    assert "ready" in line and "49 cells" in line and "1.00 m/px" in line and line.endswith("cli-map")


@pytest.mark.parametrize("named", [True, False])  # --region, or the region found among the ready ones
def test_localize_prints_a_fix(cli_env: dict[str, str], cli_region: dict[str, object], small_geotiff: Path,
                               tmp_path: Path, named: bool) -> None:
    with rasterio.open(small_geotiff) as ds:  # the middle 128 x 128 m of the map, seen north-up at 1 m/px
        crop = ds.read([1, 2, 3], window=rasterio.windows.Window(64, 64, 128, 128)).transpose(1, 2, 0)
        truth = ds.transform @ (128, 128)
    frame = tmp_path / "frame.png"
    cv2.imwrite(str(frame), cv2.cvtColor(np.ascontiguousarray(crop), cv2.COLOR_RGB2BGR))
    altitude = 128 / (2 * math.tan(math.radians(30)))  # a 60 degree camera sees 128 m at this height
    region = ["--region", str(cli_region["region"])] if named else []
    run = vnps(cli_env, "localize", str(frame), *region, "--altitude-m", f"{altitude:.3f}", "--heading-deg", "0",
               "--hfov-deg", "60")
    fix = json.loads(run.stdout)
    assert fix["region_id"] == cli_region["region"] and fix["crs"] == "EPSG:32614"
    assert run.returncode == (0 if fix["status"] == "ok" else 1)
    assert fix["status"] == "ok", fix
    assert math.hypot(fix["x"] - truth[0], fix["y"] - truth[1]) < 3.0
    assert fix["altitude_m"] == pytest.approx(altitude, abs=1e-3)


@pytest.mark.parametrize(("flags", "words"), [
    (["--roll-deg", "60"], "roll_deg must be between -45 and 45 degrees"),
    (["--pitch-deg", "nan"], "pitch_deg must be a finite number"),
    (["--roll-deg", "45"], "tilt + hfov / 2 must stay below 75"),  # with the default HFOV, 60 degrees
])
def test_localize_refuses_a_bad_attitude_before_any_work(flags: list[str], words: str, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    from app.cli import main

    assert main(["localize", str(tmp_path / "absent.jpg"), "--region", "r1", *flags]) == 2
    assert words in capsys.readouterr().err


def test_keys_revoke_unknown_is_an_error(cli_env: dict[str, str]) -> None:
    run = vnps(cli_env, "keys", "revoke", "nope")
    assert run.returncode == 2 and "error: key 'nope' does not exist" in run.stderr


def test_config_lists_every_engine_setting_with_its_description(capsys: pytest.CaptureFixture[str]) -> None:
    from app.cli import main
    from app.localize.config import EngineConfig, config_rows

    assert main(["config", "--format", "json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert list(shown) == [row[0] for row in config_rows(EngineConfig())]
    assert len(shown) > 80 and all(entry["doc"] for entry in shown.values())
    assert shown["stream.use_filter"]["value"] == "True"
    assert main(["config", "--preset", "ours -filter", "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out)["stream.use_filter"]["value"] == "False"
    assert main(["config", "--preset", "no such preset"]) == 2
