"""The cross-date patch descriptor: patches follow their keypoints, the loss ranks pairs, training learns."""

from __future__ import annotations

import cv2
import numpy as np
import torch

from app.nn.data import load_rgb
from app.nn.patch_descriptor import (
    PATCH,
    PairSet,
    PatchNet,
    contrastive_loss,
    cut_patches,
    describe,
    sift_keypoints,
    standardise,
    train_descriptor,
)
from tests.nn.conftest import CROP_DATES, NAIP


def _gray(date: str, window: tuple[int, int, int, int] = (100, 100, 256, 256)) -> np.ndarray:
    rgb = load_rgb(next(NAIP.glob(f"*_{date}.tif")), window)
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


def test_a_patch_turns_and_scales_with_its_keypoint() -> None:
    gray = _gray(CROP_DATES[0])
    h, w = gray.shape
    centre = ((w - 1) / 2.0, (h - 1) / 2.0)
    turned = cv2.warpAffine(gray, cv2.getRotationMatrix2D(centre, 30.0, 1.25), (w, h), flags=cv2.INTER_CUBIC)
    at = np.array([[140.0, 120.0], [110.0, 135.0]])
    m = cv2.getRotationMatrix2D(centre, 30.0, 1.25)
    moved = (m[:, :2] @ at.T).T + m[:, 2]
    size = np.array([6.0, 8.0])
    a = standardise(cut_patches(gray, at, size, np.array([10.0, 200.0])))
    b = standardise(cut_patches(turned, moved, size * 1.25, np.array([40.0, 230.0])))
    other = standardise(cut_patches(gray, at[::-1], size, np.array([10.0, 200.0])))
    assert a.shape == (2, PATCH, PATCH)
    same = (a * b).mean(axis=(1, 2))
    assert np.all(same > 0.9), same
    assert np.all((a * other).mean(axis=(1, 2)) < 0.5)


def test_the_loss_prefers_matched_pairs() -> None:
    g = torch.Generator().manual_seed(0)
    a = torch.nn.functional.normalize(torch.randn(64, 128, generator=g), dim=1)
    noisy = torch.nn.functional.normalize(a + 0.02 * torch.randn(64, 128, generator=g), dim=1)
    shuffled = noisy[torch.randperm(64, generator=g)]
    assert float(contrastive_loss(a, noisy)) < 0.1 < float(contrastive_loss(a, shuffled)) - 3.0


def test_training_across_two_dates_learns_to_match_them() -> None:
    dates = [_gray(d, (0, 0, 400, 400)) for d in CROP_DATES]
    data = PairSet([dates], [[sift_keypoints(g, 600) for g in dates]])
    kp = data.keypoints[0][0][:200]
    a = standardise(cut_patches(dates[0], kp[:, :2], kp[:, 2], kp[:, 3]))
    p = standardise(cut_patches(dates[1], kp[:, :2], kp[:, 2], kp[:, 3]))

    def top1(net: PatchNet) -> float:
        da, dp = describe(net, a), describe(net, p)
        return float(np.mean(np.argmax(da @ dp.T, axis=1) == np.arange(len(da))))

    torch.manual_seed(0)
    before = top1(PatchNet())
    after = top1(train_descriptor(data, steps=60, batch=64, seed=0, log_every=0))
    assert after > before + 0.15, (before, after)
