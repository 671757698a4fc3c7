"""Pyramid Extraction Block and the residual multi-scale stages of the shared trunk (paper sec 4.2)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from app.nn.config import ModelConfig


def conv_bn(cin: int, cout: int, stride: int = 1, act: bool = True, kernel: int = 3) -> nn.Sequential:
    """Conv (no bias) + BatchNorm (+ ReLU)."""
    layers: list[nn.Module] = [
        nn.Conv2d(cin, cout, kernel, stride, kernel // 2, bias=False),
        nn.BatchNorm2d(cout),
    ]
    if act:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class GaussianPyramid(nn.Module):
    """Fixed 5x5 binomial blur + stride-2 decimation, repeated: returns ``levels`` images."""

    kernel: torch.Tensor  # registered buffer

    def __init__(self, levels: int) -> None:
        super().__init__()
        self.levels = levels
        k1 = torch.tensor([1.0, 4.0, 6.0, 4.0, 1.0])
        k2 = torch.outer(k1, k1) / 256.0
        self.register_buffer("kernel", k2.expand(3, 1, 5, 5).contiguous(), persistent=False)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        out = [x]
        for _ in range(self.levels - 1):
            x = F.conv2d(F.pad(x, (2, 2, 2, 2), mode="reflect"), self.kernel, stride=2, groups=3)
            out.append(x)
        return out


class ResidualBlock(nn.Module):
    """Two 3x3 convs with an identity skip (the skip is dropped when ``residual`` is false)."""

    def __init__(self, channels: int, residual: bool) -> None:
        super().__init__()
        self.body = nn.Sequential(conv_bn(channels, channels), conv_bn(channels, channels, act=False))
        self.residual = residual

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.body(x)
        return F.relu(y + x if self.residual else y)


class ScaleFusion(nn.Module):
    """F = sum_s beta_s * relu(W_s f_s + b_s) with softmax-normalised learned beta."""

    def __init__(self, channels: int, branches: int, kernel: int = 1) -> None:
        super().__init__()
        self.proj = nn.ModuleList(conv_bn(channels, channels, kernel=kernel) for _ in range(branches))
        self.beta = nn.Parameter(torch.zeros(branches))

    def forward(self, feats: list[torch.Tensor], size: tuple[int, int]) -> torch.Tensor:
        w = torch.softmax(self.beta, dim=0)
        out = None
        for i, (f, proj) in enumerate(zip(feats, self.proj, strict=True)):
            y = proj(f)
            if tuple(y.shape[-2:]) != size:
                y = F.interpolate(y, size=size, mode="bilinear", align_corners=False)
            out = w[i] * y if out is None else out + w[i] * y
        assert out is not None
        return out


class PyramidExtractionBlock(nn.Module):
    """Gaussian pyramid -> per-level residual feature extraction -> cross-scale fusion.

    Output: ``f = F + gamma * f_finest`` at 1/2 of the input resolution with ``stem_channels``.
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        levels = cfg.pyramid_levels if cfg.gaussian_pyramid else 1
        c = cfg.stem_channels
        self.pyramid = GaussianPyramid(levels)
        self.extract = nn.ModuleList(
            nn.Sequential(conv_bn(3, c, stride=2), ResidualBlock(c, cfg.residual_network))
            for _ in range(levels)
        )
        self.fusion = ScaleFusion(c, levels) if cfg.cross_scale_fusion and levels > 1 else None
        self.gamma = nn.Parameter(torch.ones(1)) if self.fusion is not None else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        feats = [ext(level) for ext, level in zip(self.extract, self.pyramid(x), strict=True)]
        size = (int(feats[0].shape[-2]), int(feats[0].shape[-1]))
        if self.fusion is not None and self.gamma is not None:
            return self.fusion(feats, size) + self.gamma * feats[0]
        out = feats[0]
        for f in feats[1:]:
            out = out + F.interpolate(f, size=size, mode="bilinear", align_corners=False)
        return out / len(feats)


class MultiScaleStage(nn.Module):
    """Strided conv, then f_l = sum_s beta_s relu(W_s pool_s(f) + b_s) + gamma * f (sec 4.2).

    Branch s sees the feature map average-pooled by 2**s, so the fusion mixes receptive fields.
    Without ``cross_scale_fusion`` only the full-resolution branch is kept; without
    ``residual_network`` the gamma skip is dropped.
    """

    def __init__(self, cin: int, cout: int, cfg: ModelConfig) -> None:
        super().__init__()
        self.down = conv_bn(cin, cout, stride=2)
        self.branches = cfg.pyramid_levels if cfg.cross_scale_fusion else 1
        self.fusion = ScaleFusion(cout, self.branches, kernel=3)
        self.gamma = nn.Parameter(torch.ones(1)) if cfg.residual_network else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f = self.down(x)
        size = (int(f.shape[-2]), int(f.shape[-1]))
        pooled = [f if s == 0 else F.avg_pool2d(f, 2**s) for s in range(self.branches)]
        out = self.fusion(pooled, size)
        return out + self.gamma * f if self.gamma is not None else out
