"""Which real-time encoder serves the frames: the int8 model where its measured recall matches the fp32 one's."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError
from support import api_client, make_settings

from app.config import Settings
from app.errors import VNPSError
from app.runtime.encoder import Encoders, realtime_entry


def manifest(int8: bool = True, **validation: float) -> dict[str, Any]:
    encoders = {"baseline": {}, "realtime": {}} | ({"realtime_int8": {}} if int8 else {})
    return {"encoders": encoders, "validation": validation}


MEASURED = {"recall_at_1": 0.353, "recall_at_5": 0.647}


def test_auto_serves_int8_only_where_its_validation_recall_matches() -> None:
    assert realtime_entry(manifest(**MEASURED, int8_recall_at_1=0.353, int8_recall_at_5=0.647)) == "realtime_int8"
    assert realtime_entry(manifest(**MEASURED, int8_recall_at_1=0.346, int8_recall_at_5=0.650)) == "realtime_int8"
    assert realtime_entry(manifest(**MEASURED, int8_recall_at_1=0.30, int8_recall_at_5=0.647)) == "realtime"
    assert realtime_entry(manifest(**MEASURED, int8_recall_at_1=0.353, int8_recall_at_5=0.60)) == "realtime"
    assert realtime_entry(manifest(**MEASURED)) == "realtime"  # never measured: not served
    assert realtime_entry(manifest(int8=False, **MEASURED, int8_recall_at_1=0.4, int8_recall_at_5=0.7)) == "realtime"


def test_a_precision_setting_overrides_the_measurement_and_bad_values_are_refused() -> None:
    measured = manifest(**MEASURED, int8_recall_at_1=0.1, int8_recall_at_5=0.1)
    assert realtime_entry(measured, "int8") == "realtime_int8"
    assert realtime_entry(manifest(**MEASURED, int8_recall_at_1=0.353, int8_recall_at_5=0.647), "fp32") == "realtime"
    with pytest.raises(VNPSError, match="no realtime_int8"):
        realtime_entry(manifest(int8=False), "int8")
    with pytest.raises(VNPSError, match="precision"):
        realtime_entry(measured, "fp16")
    with pytest.raises(ValidationError):
        Settings(realtime_precision="fp16")  # type: ignore[arg-type]


def textured(seed: int) -> np.ndarray:
    """A frame-like RGB image: blobs and edges at several scales, and noise."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:192, 0:256].astype(np.float32)
    img = np.zeros((192, 256, 3), np.float32)
    for _ in range(12):
        cx, cy, r = rng.uniform(0, 256), rng.uniform(0, 192), rng.uniform(5, 40)
        img += rng.uniform(20, 90, 3) * (np.hypot(x - cx, y - cy) < r)[..., None]
    img += rng.normal(0, 8, img.shape)
    return np.clip(img + 40, 0, 255).astype(np.uint8)


def test_the_shipped_int8_encoder_serves_by_default_with_the_fp32_vectors(shipped_model_dir: Path) -> None:
    served = Encoders(shipped_model_dir, threads=1)
    assert served.realtime_name == "realtime_int8"
    assert served.realtime.spec.file.name == "realtime_int8.onnx"
    fp32 = Encoders(shipped_model_dir, threads=1, realtime_precision="fp32").realtime
    assert fp32.spec.file.name == "realtime.onnx"
    images = [textured(seed) for seed in range(4)]
    a, b = served.realtime.encode(images), fp32.encode(images)
    cosine = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    assert np.all(cosine > 0.999), cosine
    assert not np.array_equal(a, b)  # another model really runs
    other = np.sum(a[0] * b[1]) / (np.linalg.norm(a[0]) * np.linalg.norm(b[1]))
    assert other < 0.99  # ... and different images still differ


def test_healthz_names_the_served_real_time_encoder(tmp_path: Path, shipped_model_dir: Path) -> None:
    for precision, name in (("auto", "realtime_int8"), ("fp32", "realtime")):
        settings = make_settings(tmp_path / precision, shipped_model_dir, realtime_precision=precision)
        with api_client(settings) as client:
            assert client.get("/healthz").json()["models"]["realtime"] == name
