"""The encoders as the service runs them: ONNX files executed by onnxruntime (no torch)."""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import onnxruntime as ort

from app.errors import VNPSError

ENCODER_NAMES = ("baseline", "realtime")
REALTIME_PRECISIONS = ("auto", "fp32", "int8")  # VNPS_REALTIME_PRECISION
INT8_RECALL_TOLERANCE = 0.01  # `auto` serves the int8 model when its validation recall is at most this much lower


@dataclass(frozen=True)
class EncoderSpec:
    """One encoder's entry in the manifest."""

    name: str
    file: Path
    input_size: int
    mean: tuple[float, float, float]
    std: tuple[float, float, float]


def load_manifest(model_dir: Path) -> dict[str, Any]:
    """The model directory's `manifest.json`."""
    path = model_dir / "manifest.json"
    if not path.exists():
        raise VNPSError(f"no model manifest at {path}; run `vnps export` or set VNPS_MODEL_DIR")
    return json.loads(path.read_text())


def encoder_spec(model_dir: Path, name: str) -> EncoderSpec:
    """The spec of encoder `name` (baseline or realtime) from the manifest."""
    entry = load_manifest(model_dir)["encoders"][name]
    return EncoderSpec(
        name=name, file=model_dir / entry["file"], input_size=int(entry["input_size"]),
        mean=tuple(entry["mean"]), std=tuple(entry["std"]),
    )


def realtime_entry(manifest: dict[str, Any], precision: str = "auto") -> str:
    """The manifest entry that serves the real-time (frame) encoder: `realtime` (fp32) or `realtime_int8`.
    `auto` takes the int8 model when the manifest has one whose validation recall@1 and @5 (`vnps export
    --int8` measures them on the held-out cells) are within `INT8_RECALL_TOLERANCE` of the fp32 model's;
    `int8` insists on it (VNPSError without one)."""
    if precision not in REALTIME_PRECISIONS:
        raise VNPSError(f"real-time encoder precision must be one of {REALTIME_PRECISIONS}, got {precision!r}")
    has_int8 = "realtime_int8" in manifest.get("encoders", {})
    if precision == "int8" and not has_int8:
        raise VNPSError("VNPS_REALTIME_PRECISION=int8, but the model manifest has no realtime_int8 encoder")
    if precision == "int8" or (precision == "auto" and has_int8 and int8_recall_matches(manifest)):
        return "realtime_int8"
    return "realtime"


def int8_recall_matches(manifest: dict[str, Any]) -> bool:
    """Whether the manifest's validation shows the int8 real-time encoder retrieving as well as the fp32 one."""
    validation = manifest.get("validation", {})
    try:
        return all(float(validation[f"int8_recall_at_{k}"]) >= float(validation[f"recall_at_{k}"]) - INT8_RECALL_TOLERANCE
                   for k in (1, 5))
    except (KeyError, TypeError, ValueError):
        return False


class OnnxEncoder:
    """Images (H x W x 3 uint8 RGB, any size) -> N x D float32 embeddings."""

    def __init__(self, spec: EncoderSpec, threads: int = 1) -> None:
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        # idle pool threads sleep instead of spinning: frames of other sessions need the cores in between
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        # no arena: it keeps the largest batch's buffers for good (about 10 MB a session after a batch of 8),
        # and freeing them after each run cost 4 % of an encode's time here
        options.enable_cpu_mem_arena = False
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        self.spec = spec
        self._session = ort.InferenceSession(str(spec.file), options, providers=["CPUExecutionProvider"])
        self._input = self._session.get_inputs()[0].name
        self._mean = np.asarray(spec.mean, np.float32).reshape(1, 3, 1, 1)
        self._std = np.asarray(spec.std, np.float32).reshape(1, 3, 1, 1)
        self._lock = threading.Lock()

    @property
    def input_size(self) -> int:
        return self.spec.input_size

    def resized(self, img: np.ndarray) -> np.ndarray:
        """An image at the input size, as `encode` resizes it (an image kept to be encoded later is kept small)."""
        size = self.spec.input_size
        if img.shape[:2] == (size, size):
            return img
        shrink = img.shape[0] > size
        return cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)

    def preprocess(self, images: list[np.ndarray]) -> np.ndarray:
        """Resize to the input size and normalise: N x 3 x S x S float32."""
        size = self.spec.input_size
        batch = np.empty((len(images), size, size, 3), np.float32)
        for i, img in enumerate(images):
            batch[i] = self.resized(img)
        batch = batch.transpose(0, 3, 1, 2) / 255.0
        return ((batch - self._mean) / self._std).astype(np.float32)

    def encode(self, images: list[np.ndarray]) -> np.ndarray:
        """Embeddings of the images, N x D float32."""
        if not images:
            return np.zeros((0, 1000), np.float32)
        batch = self.preprocess(images)
        with self._lock:
            (out,) = self._session.run(None, {self._input: batch})
        return np.asarray(out, np.float32)


class Encoders:
    """The pair the service runs, loaded lazily once per process.

    The default pair also hands out the pairs of adapted regions (``for_model``), loaded once each.
    """

    def __init__(self, model_dir: Path, threads: int = 1, realtime_precision: str = "auto") -> None:
        """`realtime_precision`: which real-time model serves the frames (see `realtime_entry`)."""
        self.model_dir = model_dir
        self.threads = threads
        self.realtime_precision = realtime_precision
        self._realtime_name: str | None = None
        self._loaded: dict[str, OnnxEncoder] = {}
        self._others: dict[Path, Encoders] = {}
        self._version: str | None = None
        self._lock = threading.Lock()

    def for_model(self, model_dir: str | Path | None) -> Encoders:
        """The pair in `model_dir` (a region's adapted model); None or this pair's own folder: this pair."""
        if model_dir is None or Path(model_dir) == self.model_dir:
            return self
        path = Path(model_dir)
        with self._lock:
            if path not in self._others:
                if not (path / "manifest.json").exists():
                    raise VNPSError(f"the region's model folder {path} has no manifest.json")
                self._others[path] = Encoders(path, self.threads, self.realtime_precision)
            return self._others[path]

    def forget(self, model_dir: str | Path) -> None:
        """Drop a pair loaded by ``for_model`` (its region was deleted or re-adapted)."""
        with self._lock:
            self._others.pop(Path(model_dir), None)

    @property
    def version(self) -> str:
        """The manifest's model version (read once)."""
        if self._version is None:
            self._version = str(load_manifest(self.model_dir).get("version", "unknown"))
        return self._version

    def get(self, name: str) -> OnnxEncoder:
        """The encoder `name`, loading it on first use."""
        with self._lock:
            if name not in self._loaded:
                self._loaded[name] = OnnxEncoder(encoder_spec(self.model_dir, name), self.threads)
            return self._loaded[name]

    @property
    def baseline(self) -> OnnxEncoder:
        return self.get("baseline")

    @property
    def realtime_name(self) -> str:
        """The manifest entry serving the frames (`realtime` or `realtime_int8`), decided once."""
        if self._realtime_name is None:
            self._realtime_name = realtime_entry(load_manifest(self.model_dir), self.realtime_precision)
        return self._realtime_name

    @property
    def realtime(self) -> OnnxEncoder:
        return self.get(self.realtime_name)
