"""ONNX export of the encoder pair and the model manifest the runtime reads."""

from __future__ import annotations

import datetime as dt
import json
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
import torch

from app.nn.config import ModelConfig
from app.nn.data import normalise
from app.nn.networks import ExportEncoder, VNPSNet, encoder_parameters
from app.nn.train import TrainConfig, load_training_rasters, make_validation
from app.nn.validate import Encoder, evaluate

OPSET = 17
REPO_DIR = Path(__file__).resolve().parents[2]
INT8_MAX_RECALL_DROP = 0.03
MAX_PARITY_DIFF = 1e-4
WEIGHTS_FILE = "weights.pt"


def load_checkpoint(path: Path) -> tuple[VNPSNet, dict[str, Any]]:
    """Network (eval mode) and the raw checkpoint dict."""
    ck = torch.load(path, weights_only=False, map_location="cpu")
    cfg = ModelConfig.from_dict(ck["model_config"])
    if cfg.spatial_grid and "head.reduce.0.weight" not in ck["model"]:
        cfg = replace(cfg, spatial_grid=0)  # trained before the layout grid existed
    net = VNPSNet(cfg)
    net.load_state_dict(ck["model"])
    return net.eval(), ck


def save_weights(net: VNPSNet, out: Path) -> dict[str, Any]:
    """Write the torch weights beside the ONNX files (float16, the start of a region's adaptation)."""
    state = {k: v.half() if v.is_floating_point() else v for k, v in net.state_dict().items()}
    path = out / WEIGHTS_FILE
    tmp = path.with_suffix(".tmp")
    torch.save({"model": state, "model_config": net.cfg.to_dict()}, tmp)
    tmp.replace(path)
    return {"file": WEIGHTS_FILE, "dtype": "float16", "size_bytes": path.stat().st_size}


def load_weights(model_dir: Path) -> VNPSNet:
    """The torch network of a model folder (from its ``weights.pt``), in float32 eval mode."""
    path = model_dir / WEIGHTS_FILE
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: this model folder cannot be fine-tuned (re-export it)")
    ck = torch.load(path, weights_only=False, map_location="cpu")
    net = VNPSNet(ModelConfig.from_dict(ck["model_config"]))
    net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in ck["model"].items()})
    return net.eval()


def write_encoders(net: VNPSNet, out: Path) -> tuple[dict[str, Path], dict[str, float]]:
    """Export both encoders into ``out``; returns their paths and the torch/onnxruntime parity.

    Raises ValueError when an export differs from torch by more than ``MAX_PARITY_DIFF``.
    """
    out.mkdir(parents=True, exist_ok=True)
    files = {"baseline": out / "baseline.onnx", "realtime": out / "realtime.onnx"}
    for name, path in files.items():
        export_onnx(net, name == "realtime", path)
    diffs = {name: parity(net, name == "realtime", path) for name, path in files.items()}
    if max(diffs.values()) > MAX_PARITY_DIFF:
        raise ValueError(f"ONNX export differs from torch by {max(diffs.values()):.2e} (> {MAX_PARITY_DIFF})")
    return files, diffs


def encoder_entries(net: VNPSNet, files: dict[str, Path]) -> dict[str, Any]:
    """The manifest's ``encoders`` section."""
    return {name: _encoder_entry(path, net, name == "realtime") for name, path in files.items()}


def export_onnx(net: VNPSNet, realtime: bool, path: Path) -> None:
    """Write one encoder: input ``image`` (N,3,S,S) float32, output ``embedding`` (N,D)."""
    s = net.cfg.input_size
    enc = ExportEncoder(net, realtime).eval()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            enc, (torch.zeros(2, 3, s, s),), str(path), input_names=["image"], output_names=["embedding"],
            dynamic_axes={"image": {0: "n"}, "embedding": {0: "n"}}, opset_version=OPSET,
            do_constant_folding=True, dynamo=False,
        )


def onnx_encoder(path: Path, cfg: ModelConfig, threads: int = 2, batch: int = 64) -> Encoder:
    """onnxruntime session as a uint8 (N,S,S,3) -> (N,D) encoder with the runtime preprocessing."""
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])

    def encode(images: np.ndarray) -> np.ndarray:
        out = [sess.run(None, {"image": normalise(images[i : i + batch], cfg.mean, cfg.std)})[0]
               for i in range(0, len(images), batch)]
        return np.concatenate(out)

    return encode


def parity(net: VNPSNet, realtime: bool, path: Path, n: int = 4, seed: int = 0) -> float:
    """Max abs difference between torch and onnxruntime embeddings on random normalised inputs."""
    s = net.cfg.input_size
    x = torch.from_numpy(np.random.default_rng(seed).normal(size=(n, 3, s, s)).astype(np.float32))
    with torch.no_grad():
        ref = net.embed(x, realtime=realtime).numpy()
    got = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(None, {"image": x.numpy()})[0]
    return float(np.abs(ref - got).max())


def quantize_int8(src: Path, dst: Path) -> None:
    """Dynamic int8 quantisation of the MatMul/Gemm weights (convs stay float for speed)."""
    from onnxruntime.quantization import QuantType, quantize_dynamic

    quantize_dynamic(str(src), str(dst), weight_type=QuantType.QInt8, op_types_to_quantize=["MatMul", "Gemm"])


def _encoder_entry(path: Path, net: VNPSNet, realtime: bool) -> dict[str, Any]:
    cfg = net.cfg
    return {
        "file": path.name, "input_size": cfg.input_size, "mean": list(cfg.mean), "std": list(cfg.std),
        "params": encoder_parameters(net, realtime), "size_bytes": path.stat().st_size, "opset": OPSET,
        "input": "image", "output": "embedding", "normalized_output": True,
    }


def export_checkpoint(
    checkpoint: Path, out: Path, maps: list[Path] | None = None, int8: bool = False, untrained: bool = False
) -> dict[str, Any]:
    """Export both encoders of ``checkpoint`` into ``out`` and write ``manifest.json``.

    ``untrained`` exports the checkpoint's architecture with fresh weights (seed 0): the baseline a
    trained model is compared with.
    """
    net, ck = load_checkpoint(checkpoint)
    if untrained:
        torch.manual_seed(0)
        net = VNPSNet(net.cfg).eval()
        ck = {**ck, "step": 0}
    tc = TrainConfig(**{k: v for k, v in ck["train_config"].items() if k in TrainConfig.__dataclass_fields__})
    files, diffs = write_encoders(net, out)
    paths = maps if maps else [REPO_DIR / "data" / "naip" / n for n in tc.data]
    rasters, names = load_training_rasters(list(paths))
    val = make_validation(rasters, names, tc, net.cfg.input_size)
    cfg = net.cfg
    metrics = evaluate(val, onnx_encoder(files["realtime"], cfg), onnx_encoder(files["baseline"], cfg))
    untrained_metrics = ck["history"]["untrained"]
    validation: dict[str, Any] = {
        **{k: metrics[k] for k in ("recall_at_1", "recall_at_5", "median_error_m", "mean_error_m")},
        **{f"untrained_{k}": untrained_metrics[k] for k in ("recall_at_1", "recall_at_5", "median_error_m")},
        "frames": metrics["frames"], "cells": metrics["cells"],
        "protocol": (f"held-out eastern {tc.val_fraction:.0%} of the NAIP scene; cells 64 px (320 m), stride 32 px, "
                     "of the 2016-08-16 map; frames from the other training dates with heading +-10 deg, "
                     "scale +-15%, tilt, photometric noise; realtime frames vs baseline cells via onnxruntime; "
                     "a hit is a cell centre within half a cell of the frame centre"),
        "parity_max_abs_diff": diffs,
    }
    manifest: dict[str, Any] = {
        "version": f"{dt.date.today():%Y.%m.%d}-step{ck['step']}",
        "embedding_dim": cfg.embedding_dim,
        "created_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "encoders": encoder_entries(net, files),
        "weights": save_weights(net, out),
        "training": {
            "command": tc.command, "data": tc.data, "seed": tc.seed, "steps": ck["step"],
            "config": {"model": cfg.to_dict(), "train": {k: v for k, v in ck["train_config"].items()
                                                          if k not in ("command", "data")}},
        },
        "validation": validation,
    }
    int8_path = out / "realtime_int8.onnx"
    if int8:
        quantize_int8(files["realtime"], int8_path)
        q = evaluate(val, onnx_encoder(int8_path, cfg), onnx_encoder(files["baseline"], cfg))
        validation["int8_recall_at_1"] = q["recall_at_1"]
        validation["int8_recall_at_5"] = q["recall_at_5"]
        validation["int8_median_error_m"] = q["median_error_m"]
        if metrics["recall_at_1"] - q["recall_at_1"] <= INT8_MAX_RECALL_DROP:
            manifest["encoders"]["realtime_int8"] = _encoder_entry(int8_path, net, True)
        else:
            int8_path.unlink()
    elif int8_path.exists():
        int8_path.unlink()
    text = json.dumps(manifest, indent=2) + "\n"
    (out / "manifest.json").write_text(text)
    return json.loads(text)
