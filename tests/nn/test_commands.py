"""`vnps train` and `vnps export` through the real command line, ablation flags included."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from app.cli import main
from app.runtime.encoder import Encoders
from tests.nn.conftest import write_naip_crops


def test_train_then_export_through_the_cli(tmp_path: Path) -> None:
    run, out = tmp_path / "run", tmp_path / "models"
    maps = [str(p) for p in write_naip_crops(tmp_path, (200, 150, 440, 400))]  # room for the largest cells
    code = main(["train", *maps, "--out", str(run), "--steps", "2", "--batch", "2", "--checkpoint-every", "1",
                 "--input-size", "32", "--mamba-blocks", "1", "--no-ssm-state", "--no-global-context"])
    assert code == 0
    ck = torch.load(run / "best.pt", weights_only=False)
    assert ck["model_config"]["ssm_state"] is False and ck["model_config"]["global_context"] is False
    assert ck["model_config"]["gaussian_pyramid"] is True and ck["model_config"]["mamba_blocks"] == 1
    history = json.loads((run / "history.json").read_text())
    assert [m["step"] for m in history["validation"]] == [1, 2]

    assert main(["export", "--checkpoint", str(run / "best.pt"), "--out", str(out), "--maps", *maps]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["encoders"]["realtime"]["input_size"] == 32 and manifest["weights"]["file"] == "weights.pt"
    assert max(manifest["validation"]["parity_max_abs_diff"].values()) <= 1e-4
    vectors = Encoders(out).realtime.encode([np.zeros((50, 50, 3), np.uint8), np.full((32, 32, 3), 200, np.uint8)])
    assert vectors.shape == (2, 1000) and np.isfinite(vectors).all()
