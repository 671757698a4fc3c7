"""Adaptation building blocks: the held-out window, the single-date sampler, a resumable fine-tuning run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import rasterio

from app.nn.adapt import AdaptConfig, RegionImagery, adapt_model, region_validation_set, validation_window
from app.nn.data import TripletSampler
from app.nn.export import encoder_entries, save_weights, write_encoders
from app.nn.networks import VNPSNet
from tests.nn.conftest import NAIP, small_config


def _imagery(width: int = 360, height: int = 300) -> RegionImagery:
    path = next(NAIP.glob("*_20160816.tif"))
    with rasterio.open(path) as ds:
        rgb = ds.read([1, 2, 3], window=rasterio.windows.Window(100, 100, width, height)).transpose(1, 2, 0)
    valid = np.ones(rgb.shape[:2], bool)
    valid[:, :40] = False  # a nodata margin on the west
    return RegionImagery(np.ascontiguousarray(rgb), valid, cell_px=48, stride_px=12, gsd_m=5.0)


def test_validation_window_is_capped_and_centred() -> None:
    xs, ys = validation_window(1000, 1000, (800.0, 1000.0), 64, 16, max_cells=40)
    assert len(xs) * len(ys) <= 40
    assert xs.min() >= 832 and xs.max() <= 968  # inside the strip, a half cell from its edges
    assert abs((ys.min() + ys.max()) / 2 - 500) <= 16  # the block stays about the middle


def test_region_validation_set_uses_valid_cells_and_refuses_a_tiny_strip() -> None:
    img = _imagery()
    vs = region_validation_set(img, (280.0, 360.0), 32, n_frames=20, max_cells=500)
    assert vs.cells.shape[1:] == (32, 32, 3) and len(vs.frames) == 20
    assert (vs.cell_xy[:, 0] >= 280 + 24).all() and (vs.frame_xy[:, 0] >= 280).all()
    assert vs.cell_px == 48 and vs.gsd_m == 5.0
    with pytest.raises(ValueError, match="too small"):
        region_validation_set(img, (0.0, 60.0), 32, n_frames=5, max_cells=500)  # the nodata margin only


def test_single_date_sampler_keeps_anchors_on_valid_data() -> None:
    img = _imagery()
    sampler = TripletSampler([img.rgb], (0.0, 280.0), 32, seed=1, cell_px=(40.0, 56.0), valid=img.valid)
    batch = sampler.sample(12)
    assert batch["anchors"].shape == (12, 32, 32, 3) and batch["positives"].shape == (12, 3, 32, 32, 3)
    assert (batch["anchor_centres"][:, 0] >= 40).all()
    assert not np.array_equal(batch["anchors"][0], batch["positives"][0, 0])  # the frame rendering differs
    tiny = TripletSampler([img.rgb], (0.0, 60.0), 32, seed=1, cell_px=(40.0, 56.0))
    with pytest.raises(ValueError, match="smaller than"):
        tiny.sample(1)


def _base_model(out: Path) -> Path:
    net = VNPSNet(small_config(orientation_stem=True)).eval()
    files, _ = write_encoders(net, out)
    manifest = {"version": "small-1", "embedding_dim": 1000, "encoders": encoder_entries(net, files),
                "weights": save_weights(net, out)}
    (out / "manifest.json").write_text(json.dumps(manifest))
    return out


class Crash(Exception):
    pass


def test_adaptation_writes_a_pair_and_resumes_from_its_checkpoint(tmp_path: Path) -> None:
    base = _base_model(tmp_path / "base")
    ac = AdaptConfig(steps=4, batch=4, val_frames=30, max_val_cells=60, checkpoint_every=2, threads=1)
    messages: list[str] = []

    def crash_at_step_3(fraction: float, message: str) -> None:
        messages.append(message)
        if message.startswith("fine-tuning: step 3/4"):
            raise Crash  # the worker dies after the step-2 checkpoint

    with pytest.raises(Crash):
        adapt_model(_imagery(), base, tmp_path / "out", tmp_path / "work", ac, crash_at_step_3)
    assert (tmp_path / "work" / "last.pt").exists() and not (tmp_path / "out" / "manifest.json").exists()

    messages.clear()  # the job runs again: training continues after step 2
    first = adapt_model(_imagery(), base, tmp_path / "out", tmp_path / "work", ac, lambda f, m: messages.append(m))
    steps = [m.split()[2] for m in messages if m.startswith("fine-tuning")]
    assert steps == ["3/4,", "4/4,"]
    assert first["steps"] == 4 and first["base_version"] == "small-1"
    assert [h["step"] for h in first["history"]] == [2, 4]
    assert first["best_step"] == max(first["history"], key=lambda h: (h["recall_at_1"], -h["median_error_m"]))["step"]
    assert first["gain_recall_at_1"] == pytest.approx(first["after"]["recall_at_1"] - first["before"]["recall_at_1"])
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert manifest["version"].startswith("small-1+adapted-") and manifest["adaptation"]["steps"] == 4
    assert {"baseline", "realtime"} <= set(manifest["encoders"]) and (tmp_path / "out" / "weights.pt").exists()

    messages.clear()  # once more after it finished: only export and validation run again
    again = adapt_model(_imagery(), base, tmp_path / "out", tmp_path / "work", ac, lambda f, m: messages.append(m))
    assert not any(m.startswith("fine-tuning") for m in messages)
    assert again["best_step"] == first["best_step"] and again["after"] == first["after"]
