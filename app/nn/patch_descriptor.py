"""A keypoint patch descriptor trained across dates: the same ground in two co-registered images of
different dates must describe alike, other ground apart (symmetric InfoNCE over the batch; HardNet's
hardest-in-batch triplet loss did not learn here: README, Measured results).

Patches are cut around SIFT keypoints, rotated by the keypoint's orientation and scaled by its size,
so the descriptor replaces SIFT's histogram and keeps SIFT's detector. Training pairs come from the
NAIP dates (other than the acceptance pair) and `bitemporal/dsifn_256`; the anchor patch is cut with
the keypoint as detected, the positive from the other date with the orientation, scale and position a
detector would give there (jittered), and both are photometrically perturbed.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import nn

PATCH = 32  # patch side, pixels
SUPPORT = 6.0  # the patch's side covers SUPPORT x the keypoint's size (OpenCV's `size`, a diameter)


def cut_patches(gray: np.ndarray, xy: np.ndarray, size: np.ndarray, angle_deg: np.ndarray) -> np.ndarray:
    """N x PATCH x PATCH float32 patches of a gray image (0-255) around keypoints: pixel-centre positions
    `xy` (n x 2), OpenCV sizes and angles; each rotated upright by its angle and scaled to the support."""
    out = np.zeros((len(xy), PATCH, PATCH), np.float32)
    src = gray.astype(np.float32)
    half = (PATCH - 1) / 2.0
    for i, ((x, y), s, a) in enumerate(zip(xy, size, angle_deg, strict=True)):
        scale = PATCH / max(1e-3, SUPPORT * float(s))  # patch px per image px
        # OpenCV's keypoint angle and getRotationMatrix2D's both turn counter-clockwise on the image as shown:
        # turning the content back by the keypoint's angle makes the patch upright
        m = cv2.getRotationMatrix2D((float(x), float(y)), -float(a), scale)
        m[0, 2] += half - float(x)
        m[1, 2] += half - float(y)
        out[i] = cv2.warpAffine(src, m, (PATCH, PATCH), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT101)
    return out


def standardise(patches: np.ndarray) -> np.ndarray:
    """Each patch to zero mean, unit deviation (the network's input)."""
    mean = patches.mean(axis=(1, 2), keepdims=True)
    std = patches.std(axis=(1, 2), keepdims=True)
    return ((patches - mean) / np.maximum(std, 1.0)).astype(np.float32)


class PatchNet(nn.Module):
    """A small L2-Net-like CNN: 32 x 32 standardised patch -> unit 128-vector."""

    def __init__(self, width: int = 16, dim: int = 128) -> None:
        super().__init__()

        def block(cin: int, cout: int, stride: int) -> list[nn.Module]:
            return [nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout, affine=False), nn.ReLU()]

        w = width
        self.body = nn.Sequential(
            *block(1, w, 1), *block(w, 2 * w, 2), *block(2 * w, 2 * w, 1),
            *block(2 * w, 4 * w, 2), *block(4 * w, 4 * w, 1), nn.Dropout(0.1),
            nn.Conv2d(4 * w, dim, 8, bias=False), nn.BatchNorm2d(dim, affine=False))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 1, 32, 32) -> (N, dim), L2-normalised."""
        return nn.functional.normalize(self.body(x).flatten(1), dim=1)


def contrastive_loss(a: torch.Tensor, p: torch.Tensor, temperature: float = 0.05) -> torch.Tensor:
    """Symmetric InfoNCE over the batch: each anchor picks its positive among every positive, and back."""
    logits = a @ p.T / temperature
    target = torch.arange(len(a), device=a.device)
    return 0.5 * (nn.functional.cross_entropy(logits, target) + nn.functional.cross_entropy(logits.T, target))


@dataclass(frozen=True)
class Jitter:
    """How the positive's keypoint differs from the anchor's (a detector's repeatability)."""

    angle_deg: float = 10.0
    log_scale: float = 0.15
    shift_share: float = 0.04  # of the patch's support


@dataclass
class PairSet:
    """Co-registered gray images (a list of dates per place) with SIFT keypoints per image."""

    images: list[list[np.ndarray]]  # place -> dates -> gray
    keypoints: list[list[np.ndarray]]  # place -> dates -> n x 4 (x, y, size, angle)


def detect_keypoints(gray: np.ndarray, n: int) -> list[cv2.KeyPoint]:
    """Up to n SIFT keypoints of a gray uint8 image, away from its border and smaller than a quarter of it."""
    h, w = gray.shape
    return [k for k in cv2.SIFT.create(nfeatures=n).detect(gray, None)
            if 8 <= k.pt[0] < w - 8 and 8 <= k.pt[1] < h - 8 and k.size < 0.25 * min(h, w)]


def keypoint_rows(keypoints: list[cv2.KeyPoint]) -> np.ndarray:
    """n x 4 float32 (x, y, size, angle) of OpenCV keypoints."""
    return np.array([(k.pt[0], k.pt[1], k.size, k.angle) for k in keypoints], np.float32).reshape(-1, 4)


def sift_keypoints(gray: np.ndarray, n: int) -> np.ndarray:
    """n x 4 (x, y, size, angle) SIFT keypoints of a gray uint8 image (`detect_keypoints`)."""
    return keypoint_rows(detect_keypoints(gray, n))


def sample_batch(data: PairSet, n: int, rng: np.random.Generator, jitter: Jitter) -> tuple[np.ndarray, np.ndarray]:
    """(anchors, positives): n standardised patch pairs, each of one keypoint in two dates of a place."""
    anchors, positives = [], []
    weight = np.array([sum(len(k) for k in kps) for kps in data.keypoints], np.float64)
    places = rng.choice(len(data.images), n, p=weight / weight.sum())  # each keypoint of a place alike
    for place in np.unique(places):
        k = int((places == place).sum())
        dates = data.images[place]
        i, j = rng.choice(len(dates), 2, replace=False)
        kp = data.keypoints[place][i]
        if not len(kp):
            continue
        pick = kp[rng.integers(0, len(kp), k)]
        a = cut_patches(dates[i], pick[:, :2], pick[:, 2], pick[:, 3])
        angle = pick[:, 3] + rng.normal(0, jitter.angle_deg / 2, k).clip(-jitter.angle_deg, jitter.angle_deg)
        size = pick[:, 2] * np.exp(rng.uniform(-jitter.log_scale, jitter.log_scale, k))
        shift = rng.normal(0, jitter.shift_share * SUPPORT, (k, 2)) * pick[:, 2:3]
        p = cut_patches(dates[j], pick[:, :2] + shift, size, angle)
        anchors.append(_photometric(a, rng))
        positives.append(_photometric(p, rng))
    return standardise(np.concatenate(anchors)), standardise(np.concatenate(positives))


def _photometric(patches: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Per-patch gain, offset and gamma, some blur and noise."""
    n = len(patches)
    gamma = np.exp(rng.normal(0, 0.25, (n, 1, 1)))
    x = 255.0 * (np.clip(patches, 0, 255) / 255.0) ** gamma
    x = x * np.exp(rng.normal(0, 0.2, (n, 1, 1))) + rng.normal(0, 15, (n, 1, 1))
    blur = rng.random(n) < 0.3
    for i in np.flatnonzero(blur):
        x[i] = cv2.GaussianBlur(x[i], (0, 0), float(rng.uniform(0.5, 1.2)))
    return (x + rng.normal(0, 3, x.shape)).astype(np.float32)


def describe(net: PatchNet, patches: np.ndarray, batch: int = 512) -> np.ndarray:
    """Descriptors (n x dim) of standardised patches with the torch network (training side)."""
    net.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(patches), batch):
            out.append(net(torch.from_numpy(patches[i : i + batch, None])).numpy())
    return np.concatenate(out) if out else np.zeros((0, 128), np.float32)


def train_descriptor(data: PairSet, steps: int, batch: int, seed: int = 0, lr: float = 1e-3,
                     jitter: Jitter = Jitter(), log_every: int = 25) -> PatchNet:
    """Train a PatchNet on the pairs (Adam, linearly decayed learning rate, symmetric InfoNCE)."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    net = PatchNet()
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    for step in range(steps):
        net.train()
        for g in opt.param_groups:
            g["lr"] = lr * (1.0 - step / steps)
        a, p = sample_batch(data, batch, rng, jitter)
        da, dp = net(torch.from_numpy(a[:, None])), net(torch.from_numpy(p[:, None]))
        loss = contrastive_loss(da, dp)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if log_every and step % log_every == 0:
            top1 = float((torch.argmax(da @ dp.T, dim=1) == torch.arange(len(da))).float().mean())
            print(f"step {step} loss {float(loss.detach()):.3f} in-batch top-1 {top1:.2f}", flush=True)
    return net
