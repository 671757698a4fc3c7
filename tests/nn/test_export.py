"""ONNX export parity, the export command, and the shipped encoders + manifest."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from app.nn.config import ModelConfig
from app.nn.export import OPSET, export_checkpoint, export_onnx, parity
from app.nn.networks import VNPSNet, encoder_parameters
from tests.nn.conftest import MODELS, REPO


@pytest.mark.parametrize(("realtime", "orientation"), [(True, False), (False, False), (True, True), (False, True)])
def test_default_architecture_parity(realtime: bool, orientation: bool, tmp_path: Path) -> None:
    torch.manual_seed(0)
    net = VNPSNet(ModelConfig(orientation_stem=orientation, spatial_grid=3 if orientation else 0)).eval()
    path = tmp_path / "enc.onnx"
    export_onnx(net, realtime, path)
    assert parity(net, realtime, path) <= 1e-4
    model = onnx.load(str(path))
    assert model.opset_import[0].version == OPSET
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    for n in (1, 5):
        out = sess.run(None, {"image": np.zeros((n, 3, 96, 96), np.float32)})[0]
        assert out.shape == (n, 1000)


def test_export_checkpoint_writes_manifest(tiny_run: Path, naip_crops: list[Path], tmp_path: Path) -> None:
    out = tmp_path / "models"
    manifest = export_checkpoint(tiny_run / "last.pt", out, maps=naip_crops, int8=True)
    on_disk = json.loads((out / "manifest.json").read_text())
    assert on_disk == manifest
    assert manifest["embedding_dim"] == 1000 and manifest["training"]["steps"] == 4
    assert manifest["training"]["command"] == "vnps train tiny"
    assert manifest["training"]["data"] == [p.name for p in naip_crops]
    for name in ("baseline", "realtime"):
        enc = manifest["encoders"][name]
        assert enc["size_bytes"] == (out / enc["file"]).stat().st_size
        assert enc["input_size"] == 32 and enc["opset"] == OPSET
        assert manifest["validation"]["parity_max_abs_diff"][name] <= 1e-4
    val = manifest["validation"]
    assert 0.0 <= val["recall_at_1"] <= val["recall_at_5"] <= 1.0
    assert "untrained_recall_at_1" in val and "int8_recall_at_1" in val


def _manifest() -> dict:
    return json.loads((MODELS / "manifest.json").read_text())


def test_shipped_manifest_matches_files() -> None:
    manifest = _manifest()
    cfg = ModelConfig.from_dict(manifest["training"]["config"]["model"])
    net = VNPSNet(cfg)
    limits = {"baseline": 25e6, "realtime": 10e6}
    for name in ("baseline", "realtime"):
        enc = manifest["encoders"][name]
        path = MODELS / enc["file"]
        assert enc["size_bytes"] == path.stat().st_size <= limits[name]
        assert enc["params"] == encoder_parameters(net, name == "realtime")
        model = onnx.load(str(path))
        dims = [d.dim_value for d in model.graph.input[0].type.tensor_type.shape.dim]
        assert model.graph.input[0].name == "image" and model.graph.output[0].name == "embedding"
        assert dims[1:] == [3, enc["input_size"], enc["input_size"]] and enc["input_size"] == cfg.input_size
        assert len(enc["mean"]) == len(enc["std"]) == 3 and enc["opset"] == OPSET
    assert manifest["embedding_dim"] == 1000
    val = manifest["validation"]
    # the training gain measured on the held-out area (chance recall@1 is about 0.025)
    assert val["recall_at_1"] >= val["untrained_recall_at_1"] + 0.05 and val["recall_at_1"] >= 0.25
    assert val["recall_at_5"] > val["untrained_recall_at_5"]
    assert val["median_error_m"] < val["untrained_median_error_m"]
    assert not any("20120731" in d or "20200831" in d for d in manifest["training"]["data"])
    assert manifest["training"]["command"].startswith("vnps train ")


def test_shipped_encoders_run_without_torch() -> None:
    code = textwrap.dedent(
        """
        import json, sys
        sys.modules["torch"] = None  # any torch import now fails
        import numpy as np, onnxruntime as ort
        try:
            import torch  # noqa: F401
            raise SystemExit("torch importable")
        except ImportError:
            pass
        models = sys.argv[1]
        manifest = json.load(open(models + "/manifest.json"))
        for name in ("baseline", "realtime"):
            enc = manifest["encoders"][name]
            s = enc["input_size"]
            sess = ort.InferenceSession(models + "/" + enc["file"], providers=["CPUExecutionProvider"])
            rgb = np.random.default_rng(0).integers(0, 256, (3, s, s, 3)).astype(np.float32) / 255
            x = ((rgb - np.array(enc["mean"], np.float32)) / np.array(enc["std"], np.float32)).transpose(0, 3, 1, 2)
            out = sess.run(["embedding"], {"image": np.ascontiguousarray(x)})[0]
            assert out.shape == (3, manifest["embedding_dim"]), out.shape
            assert np.allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-4)
            print(name, out.shape)
        """
    )
    res = subprocess.run([sys.executable, "-c", code, str(MODELS)], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "baseline (3, 1000)" in res.stdout and "realtime (3, 1000)" in res.stdout
