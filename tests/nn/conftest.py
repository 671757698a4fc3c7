"""Fixtures for the network tests: small real NAIP crops and a small model configuration."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rasterio

from app.nn.config import ModelConfig

REPO = Path(__file__).resolve().parents[2]
NAIP = REPO / "data" / "naip"
MODELS = REPO / "app" / "assets" / "models"
CROP_DATES = ("20150926", "20180716")


def small_config(**overrides: object) -> ModelConfig:
    """A few-thousand-parameter model at 32 px for fast tests."""
    base = dict(input_size=32, stem_channels=8, stage_channels=(16, 32), state_dim=4, ssm_heads=4,
                mamba_blocks=1, embedding_dim=1000)
    base.update(overrides)
    return ModelConfig(**base)  # type: ignore[arg-type]


def write_naip_crops(out: Path, window: tuple[int, int, int, int]) -> list[Path]:
    """The CROP_DATES of one NAIP window (col, row, width, height) as small GeoTIFFs in `out`."""
    paths = []
    for date in CROP_DATES:
        src_path = next(NAIP.glob(f"*_{date}.tif"))
        with rasterio.open(src_path) as src:
            win = rasterio.windows.Window(*window)
            data = src.read(window=win)
            profile = src.profile | {"width": window[2], "height": window[3], "transform": src.window_transform(win)}
        dst = out / src_path.name
        with rasterio.open(dst, "w", **profile) as ds:
            ds.write(data)
        paths.append(dst)
    return paths


@pytest.fixture(scope="session")
def naip_crops(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Two dates of a real 256 x 200 px NAIP crop written as small GeoTIFFs."""
    return write_naip_crops(tmp_path_factory.mktemp("naip"), (300, 250, 256, 200))


@pytest.fixture(scope="session")
def crop_rasters(naip_crops: list[Path]) -> list[np.ndarray]:
    """The crops as H x W x 3 uint8 arrays."""
    from app.nn.data import load_rgb

    return [load_rgb(p) for p in naip_crops]


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread() -> None:
    """One intra-op thread: the tests stay fast and leave the other core alone."""
    import torch

    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def tiny_run(naip_crops: list[Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four steps of `train` on the real crops, checkpointing every two."""
    from app.nn.train import TrainConfig, train

    out = tmp_path_factory.mktemp("run")
    tc = TrainConfig(steps=4, batch=4, checkpoint_every=2, val_frames=12, cell_px=(24.0, 32.0), warmup=2,
                     command="vnps train tiny")
    train(naip_crops, out, tc, small_config(), progress=False)
    return out
