"""A few training steps on a real NAIP crop lower the loss; checkpoints resume; sampling is sane."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from app.nn.data import POSITIVE_OFFSETS, TripletSampler, is_excluded
from app.nn.losses import far_mask, info_nce, mine_semihard, triplet_loss
from app.nn.networks import VNPSNet
from app.nn.train import EmbeddingBank, TrainConfig, train, train_step
from tests.nn.conftest import small_config


def test_sampler_geometry(crop_rasters: list[np.ndarray]) -> None:
    sampler = TripletSampler(crop_rasters, (0.0, 192.0), 32, seed=3, cell_px=(24.0, 32.0))
    b = sampler.sample(6)
    assert b["anchors"].shape == (6, 32, 32, 3) and b["positives"].shape == (6, 3, 32, 32, 3)
    assert np.all(b["cell_px"] == b["cell_px"][0])  # one scale per batch: no scale shortcut
    offsets = np.linalg.norm(b["centres"] - b["anchor_centres"][:, None], axis=-1) / b["cell_px"][:, None]
    for j, (lo, hi) in enumerate(POSITIVE_OFFSETS):
        assert np.all((offsets[:, j] >= lo - 1e-9) & (offsets[:, j] <= hi + 1e-9))
    # every footprint (rotated, scaled) stays inside the training x range
    assert np.all(b["anchor_centres"][:, 0] + 1.4 * b["cell_px"] <= 192.0)


def test_acceptance_dates_are_excluded() -> None:
    assert is_excluded("m_4709963_se_14_1_20120731.tif") and is_excluded(Path("x_20200831.tif"))
    assert not is_excluded("m_4709963_se_14_1_20160816.tif")


def test_triplet_loss_numbers() -> None:
    a = torch.tensor([[1.0, 0.0]])
    p = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]]])
    n = torch.tensor([[0.0, 1.0]])
    # d_pos = 0, 2, 4; d_neg = 2; margin 0.5 -> [0] + [0.5] + [2.5]
    assert float(triplet_loss(a, p, n, 0.5)) == pytest.approx(3.0)
    far = far_mask(torch.tensor([[0.0, 0.0]]), torch.tensor([[10.0, 0.0], [100.0, 0.0]]), torch.tensor([32.0]))
    assert far.tolist() == [[False, True]]


def test_semihard_mining_and_info_nce() -> None:
    a = torch.tensor([[1.0, 0.0]])
    pos = torch.tensor([[[1.0, 0.0], [0.8, 0.6], [0.6, 0.8]]])  # least similar positive: cos 0.6
    cands = torch.tensor([[0.9, 0.436], [0.5, 0.866], [0.0, 1.0], [0.55, 0.835]])
    far = torch.tensor([[True, True, True, False]])
    # cand 0 is more similar than a positive (too hard), cand 3 is near: the semi-hard one is 1
    assert mine_semihard(a, pos, cands, far).tolist() == [1]
    target = torch.tensor([[1.0, 0.0]])
    expected = np.log(np.exp(1 / 0.5) + np.exp(0.9 / 0.5) + np.exp(0.5 / 0.5) + 1.0) - 1 / 0.5
    assert float(info_nce(a, target, cands, far, 0.5)) == pytest.approx(expected, rel=1e-4)


def test_a_few_steps_lower_the_loss(crop_rasters: list[np.ndarray]) -> None:
    torch.manual_seed(0)
    net = VNPSNet(small_config())
    sampler = TripletSampler(crop_rasters, (0.0, 192.0), 32, seed=0, cell_px=(24.0, 32.0))
    batch = sampler.sample(8)
    tc = TrainConfig(batch=8)
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3)

    def loss_now() -> float:
        with torch.no_grad():
            return train_step(net, batch, EmbeddingBank(0, 1000), tc)[0].item()

    before = loss_now()
    for _ in range(12):
        loss, _ = train_step(net, batch, EmbeddingBank(0, 1000), tc)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = loss_now()
    assert after < 0.7 * before, (before, after)


def test_train_writes_checkpoints_and_history(tiny_run: Path) -> None:
    history = json.loads((tiny_run / "history.json").read_text())
    assert [m["step"] for m in history["validation"]] == [2, 4]
    for m in [history["untrained"], *history["validation"]]:
        assert 0.0 <= m["recall_at_1"] <= m["recall_at_5"] <= 1.0
        assert m["frames"] == 12 and m["cells"] == 5
    assert (tiny_run / "last.pt").exists() and (tiny_run / "best.pt").exists()


def test_resume_continues_where_it_stopped(tiny_run: Path, naip_crops: list[Path], tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    tc = TrainConfig(steps=6, batch=4, checkpoint_every=2, val_frames=12, cell_px=(24.0, 32.0), warmup=2)
    history = train(naip_crops, run, tc, small_config(), resume=run / "last.pt", progress=False)
    assert [m["step"] for m in history["validation"]] == [2, 4, 6]
    assert history["untrained"] == json.loads((tiny_run / "history.json").read_text())["untrained"]
    assert torch.load(run / "last.pt", weights_only=False)["step"] == 6
