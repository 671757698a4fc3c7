"""A tiny random ONNX encoder pair for development and tests when the shipped models are missing."""

from __future__ import annotations

import json
from pathlib import Path

from app.config import PACKAGE_DIR

SHIPPED_DIR = PACKAGE_DIR / "assets" / "models"
MEAN = [0.485, 0.456, 0.406]
STD = [0.229, 0.224, 0.225]


def shipped_models_present(model_dir: Path = SHIPPED_DIR) -> bool:
    """True when `model_dir` holds a manifest and both encoder files."""
    manifest = model_dir / "manifest.json"
    if not manifest.exists():
        return False
    entries = json.loads(manifest.read_text()).get("encoders", {})
    return all((model_dir / entries[n]["file"]).exists() for n in ("baseline", "realtime") if n in entries)


def build_tiny_models(out: Path, seed: int = 0) -> Path:
    """Write `out/manifest.json` + two random conv encoders (N x 3 x 96 x 96 -> N x 1000); needs torch."""
    import torch
    from torch import nn

    out.mkdir(parents=True, exist_ok=True)
    if shipped_models_present(out):
        return out
    torch.manual_seed(seed)
    encoders = {}
    for name, width in (("baseline", 24), ("realtime", 16)):
        net = nn.Sequential(
            nn.Conv2d(3, width, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(width, width * 2, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(width * 2, 40, 3, stride=2, padding=1), nn.ReLU(),
            nn.AdaptiveAvgPool2d(6), nn.Flatten(), nn.Linear(40 * 36, 1000),
        ).eval()
        path = out / f"{name}.onnx"
        torch.onnx.export(net, (torch.zeros(1, 3, 96, 96),), str(path), input_names=["image"],
                          output_names=["embedding"], dynamic_axes={"image": {0: "n"}, "embedding": {0: "n"}},
                          opset_version=17, dynamo=False)
        encoders[name] = {"file": path.name, "input_size": 96, "mean": MEAN, "std": STD}
    manifest = {"version": "tiny-random-dev", "embedding_dim": 1000, "encoders": encoders}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return out
