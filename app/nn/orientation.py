"""A fixed (not learned) input stage: gradient orientation, the representation that survives seasons.

Fields turn from green to brown and lakes come and go between two dates, but the orientation of field
edges, roads and shorelines stays. The stem turns the normalised RGB input into the doubled-angle
orientation field (cos 2t, sin 2t, softly normalised by gradient energy; blind to contrast inversion)
plus its soft magnitude; the learned network works on that. It also exposes the field pooled onto a
coarse grid, a descriptor that is already discriminative before any training and that the head keeps
as part of the embedding. The same computation as `app.localize.correlate.orientation_field`, written
with fixed convolutions so that it exports to ONNX.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

SOFT_EPS = 100.0  # gradient energy (0..255 grey levels) below which orientation is damped
SMOOTH_SIGMA = 1.0
GRID = 8  # the pooled descriptor is GRID x GRID x 2


def _gaussian_kernel(sigma: float) -> torch.Tensor:
    radius = max(1, int(math.ceil(3 * sigma)))
    x = torch.arange(-radius, radius + 1, dtype=torch.float32)
    g = torch.exp(-(x**2) / (2 * sigma**2))
    g = g / g.sum()
    return (g[:, None] * g[None, :])[None, None]


class OrientationStem(nn.Module):
    """(N, 3, S, S) normalised RGB -> (N, 3, S, S): cos 2t, sin 2t, soft magnitude."""

    # registered buffers
    mean: torch.Tensor
    std: torch.Tensor
    luma: torch.Tensor
    blur: torch.Tensor
    sobel: torch.Tensor

    def __init__(self, mean: tuple[float, float, float], std: tuple[float, float, float]) -> None:
        super().__init__()
        self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1))
        self.register_buffer("luma", torch.tensor([0.299, 0.587, 0.114], dtype=torch.float32).view(1, 3, 1, 1))
        self.register_buffer("blur", _gaussian_kernel(SMOOTH_SIGMA))
        sobel_x = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]])
        self.register_buffer("sobel", torch.stack([sobel_x, sobel_x.t()])[:, None])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        rgb = (x * self.std + self.mean) * 255.0
        gray = (rgb * self.luma).sum(dim=1, keepdim=True)
        pad = self.blur.shape[-1] // 2
        gray = F.conv2d(F.pad(gray, (pad, pad, pad, pad), mode="replicate"), self.blur)
        g = F.conv2d(F.pad(gray, (1, 1, 1, 1), mode="replicate"), self.sobel)
        gx, gy = g[:, :1], g[:, 1:]
        energy = gx * gx + gy * gy
        soft = energy + SOFT_EPS
        return torch.cat([(gx * gx - gy * gy) / soft, 2.0 * gx * gy / soft, energy / soft], dim=1)


def pooled_orientation(field: torch.Tensor, input_size: int) -> torch.Tensor:
    """The orientation channels pooled onto a GRID x GRID grid, L2-normalised: (N, 2 * GRID**2).

    The pooling window comes from the (static) input size, so the graph exports with a dynamic batch.
    """
    k = input_size // GRID
    pooled = F.avg_pool2d(field[:, :2], kernel_size=k, stride=k).flatten(1)
    return F.normalize(pooled, dim=1)
