"""Learned retrieval baselines, reduced versions trained on the map itself in about a minute (torch, CPU).

- ``AutoencoderRetrieval`` (the Bianchi & Barfoot idea): a small conv autoencoder trained to reconstruct map
  cells; each frame (north-up, map-scaled, centre crop of one cell) is encoded and the nearest latent among the
  map cells gives the fix (the cell centre).
- ``TripletCNNRetrieval``: a small ResNet-style CNN trained with a triplet loss (anchor and positive: two
  augmented views of one cell; negative: another cell), the same nearest-cell lookup.
Reduced: 64 x 64 inputs, 2-4 conv stages, ``train_s`` seconds of training (default 45), a single thread.
Both search the cells near the last fix once they have one (``window_m``), the whole map before.
"""

from __future__ import annotations

import math
import time
from typing import Any

import cv2
import numpy as np
from affine import Affine

from app.baselines.common import frame_scale, north_up_square, px_to_xy, xy_to_px
from app.geo.camera import footprint_m

_TRAINED: dict[tuple, tuple[Any, np.ndarray, np.ndarray, np.ndarray, int]] = {}  # one training per map and kind
DEFAULTS = {"input_px": 64, "stride_fraction": 0.1, "train_s": 45.0, "batch": 32, "latent": 128,
            "window_m": 200.0, "seed": 0}


def _cells(map_rgb: np.ndarray, cell_px: int, stride_px: int, size: int) -> tuple[np.ndarray, np.ndarray]:
    h, w = map_rgb.shape[:2]
    xs = list(range(0, max(w - cell_px, 0) + 1, stride_px))
    ys = list(range(0, max(h - cell_px, 0) + 1, stride_px))
    tiles, centres = [], []
    for y in ys:
        for x in xs:
            tiles.append(cv2.resize(map_rgb[y:y + cell_px, x:x + cell_px], (size, size), interpolation=cv2.INTER_AREA))
            centres.append((x + cell_px / 2.0, y + cell_px / 2.0))
    return np.stack(tiles), np.array(centres)


def _augment(batch: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Photometric jitter, a small rotation and shift (what a frame of the same place looks like)."""
    out = np.empty_like(batch)
    n, s = batch.shape[0], batch.shape[1]
    for i in range(n):
        m: np.ndarray = cv2.getRotationMatrix2D((s / 2, s / 2), rng.uniform(-10, 10), rng.uniform(0.93, 1.07))
        m[:, 2] += rng.uniform(-s * 0.06, s * 0.06, 2)
        img: np.ndarray = cv2.warpAffine(batch[i], m, (s, s), borderMode=cv2.BORDER_REFLECT).astype(np.float32)
        img = img * rng.uniform(0.7, 1.3, 3) + rng.normal(0, 12, 3)
        out[i] = np.clip(img + rng.normal(0, 4, img.shape), 0, 255)
    return out


class _Retrieval:
    trains = True  # the evaluation builds it outside tracemalloc
    steps: int  # training steps taken, set by _train

    def __init__(self, map_rgb: np.ndarray, transform: Affine, conf: dict[str, Any] | None = None) -> None:
        import torch

        torch.set_num_threads(1)
        self.conf = {**DEFAULTS, **(conf or {})}
        self.transform = transform
        self.gsd = abs(transform.a)
        lo, hi = self.conf.get("altitude_m", (60.0, 120.0))
        self.cell_px = max(16, int(footprint_m(math.sqrt(lo * hi), self.conf.get("hfov_deg", 60.0)) / self.gsd))
        size = int(self.conf["input_px"])
        self.rng = np.random.default_rng(int(self.conf["seed"]))
        key = (type(self).__name__, map_rgb.shape, float(map_rgb[::7, ::7].mean()), tuple(transform), self.cell_px,
               size, float(self.conf["train_s"]))
        if key not in _TRAINED:  # flights over the same map share one training (what a deployment would do)
            self.tiles, self.centres = _cells(map_rgb, self.cell_px,
                                              max(1, int(self.cell_px * self.conf["stride_fraction"])), size)
            torch.manual_seed(int(self.conf["seed"]))
            self.net = self._build()
            self._train()
            self.net.eval()
            _TRAINED[key] = (self.net, self.tiles, self.centres, self._encode(self.tiles), self.steps)
        self.net, self.tiles, self.centres, self.latents, self.steps = _TRAINED[key]
        params = sum(p.numel() for p in self.net.parameters()) * 4
        self.model_bytes = int(params + self.latents.nbytes)
        self.last: tuple[float, float] | None = None

    def _build(self) -> Any:
        raise NotImplementedError

    def _loss(self, batch: Any, idx: np.ndarray) -> Any:
        raise NotImplementedError

    def _tensor(self, imgs: np.ndarray) -> Any:
        import torch

        return torch.from_numpy(np.ascontiguousarray(imgs.transpose(0, 3, 1, 2), np.float32) / 127.5 - 1.0)

    def _train(self) -> None:
        import torch

        opt = torch.optim.Adam(self.net.parameters(), lr=2e-3)
        deadline = time.monotonic() + float(self.conf["train_s"])
        self.steps = 0
        while time.monotonic() < deadline:
            idx = self.rng.integers(0, len(self.tiles), int(self.conf["batch"]))
            loss = self._loss(self.tiles[idx], idx)
            opt.zero_grad()
            loss.backward()
            opt.step()
            self.steps += 1

    def _embed(self, x: Any) -> Any:
        raise NotImplementedError

    def _encode(self, imgs: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            z = torch.cat([self._embed(self._tensor(imgs[i:i + 256])) for i in range(0, len(imgs), 256)])
        z = torch.nn.functional.normalize(z.flatten(1), dim=1)
        return z.numpy()

    def start(self, x: float | None, y: float | None, heading_deg: float | None) -> None:
        """Retrieval starts global."""

    def step(self, rgb: np.ndarray, telemetry: dict[str, Any], t: float) -> tuple[float, float] | None:
        scale = frame_scale(rgb, telemetry, self.gsd, self.conf)
        heading = telemetry.get("heading_deg") or 0.0
        img = north_up_square(rgb, heading, scale)
        side = img.shape[0]
        if side > self.cell_px:
            o = (side - self.cell_px) // 2
            img = img[o:o + self.cell_px, o:o + self.cell_px]
        size = int(self.conf["input_px"])
        q = self._encode(cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)[None])[0]
        sims = self.latents @ q
        if self.last is not None:
            px, py = xy_to_px(self.transform, *self.last)
            far = np.hypot(self.centres[:, 0] - px, self.centres[:, 1] - py) > self.conf["window_m"] / self.gsd
            sims = np.where(far, -np.inf, sims)
        best = int(np.argmax(sims))
        self.last = px_to_xy(self.transform, *self.centres[best])
        return self.last


class AutoencoderRetrieval(_Retrieval):
    """Conv autoencoder latent, nearest map cell."""

    def _build(self) -> Any:
        from torch import nn

        enc = nn.Sequential(nn.Conv2d(3, 16, 4, 2, 1), nn.ReLU(), nn.Conv2d(16, 32, 4, 2, 1), nn.ReLU(),
                            nn.Conv2d(32, 32, 4, 2, 1), nn.ReLU(), nn.Conv2d(32, 8, 3, 1, 1))  # 8 x 8 x 8 latent
        dec = nn.Sequential(nn.ConvTranspose2d(8, 32, 4, 2, 1), nn.ReLU(), nn.ConvTranspose2d(32, 16, 4, 2, 1),
                            nn.ReLU(), nn.ConvTranspose2d(16, 3, 4, 2, 1), nn.Tanh())
        return nn.ModuleDict({"enc": enc, "dec": dec})

    def _embed(self, x: Any) -> Any:
        return self.net["enc"](x)

    def _loss(self, batch: np.ndarray, idx: np.ndarray) -> Any:
        x = self._tensor(_augment(batch, self.rng))
        target = self._tensor(batch.astype(np.float32))
        return ((self.net["dec"](self.net["enc"](x)) - target) ** 2).mean()


class TripletCNNRetrieval(_Retrieval):
    """Small ResNet-style CNN trained with a triplet loss on the map cells."""

    def _build(self) -> Any:
        from torch import nn

        class Block(nn.Module):
            def __init__(self, c_in: int, c_out: int) -> None:
                super().__init__()
                self.a = nn.Sequential(nn.Conv2d(c_in, c_out, 3, 2, 1), nn.BatchNorm2d(c_out), nn.ReLU(),
                                       nn.Conv2d(c_out, c_out, 3, 1, 1), nn.BatchNorm2d(c_out))
                self.skip = nn.Conv2d(c_in, c_out, 1, 2)
                self.act = nn.ReLU()

            def forward(self, x: Any) -> Any:
                return self.act(self.a(x) + self.skip(x))

        return nn.Sequential(Block(3, 16), Block(16, 32), Block(32, 64), Block(64, 64),
                             nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(64, int(self.conf["latent"])))

    def _embed(self, x: Any) -> Any:
        return self.net(x)

    def _loss(self, batch: np.ndarray, idx: np.ndarray) -> Any:
        import torch

        neg_idx = (idx + self.rng.integers(len(self.tiles) // 8 + 1, len(self.tiles), len(idx))) % len(self.tiles)
        a = self._tensor(_augment(batch, self.rng))
        p = self._tensor(_augment(batch, self.rng))
        n = self._tensor(_augment(self.tiles[neg_idx], self.rng))
        za, zp, zn = (torch.nn.functional.normalize(self.net(v), dim=1) for v in (a, p, n))
        return torch.nn.functional.triplet_margin_loss(za, zp, zn, margin=0.3)
