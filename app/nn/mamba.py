"""Mamba Block (paper sec 4.3): strided conv, SS2D selective scan, MLP, residual."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from app.nn.config import ModelConfig
from app.nn.pyramid import conv_bn
from app.nn.ssm import SelectiveScan2D


class SqueezeExcite(nn.Module):
    """Global-context channel gate: x * sigmoid(W2 relu(W1 mean(x)))."""

    def __init__(self, channels: int, reduction: int = 4) -> None:
        super().__init__()
        self.fc1 = nn.Conv2d(channels, channels // reduction, 1)
        self.fc2 = nn.Conv2d(channels // reduction, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        g = x.mean(dim=(2, 3), keepdim=True)
        return x * torch.sigmoid(self.fc2(F.relu(self.fc1(g))))


class ChannelLayerNorm(nn.Module):
    """LayerNorm over the channels of each token of a (B, C, H, W) map (same in train and eval)."""

    def __init__(self, channels: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.ones(1, channels, 1, 1))
        self.bias = nn.Parameter(torch.zeros(1, channels, 1, 1))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mu = x.mean(dim=1, keepdim=True)
        var = (x - mu).pow(2).mean(dim=1, keepdim=True)
        return (x - mu) / torch.sqrt(var + self.eps) * self.weight + self.bias


class MambaBlock(nn.Module):
    """x' = conv_stride(x);  y = x' + MLP(SSM(x')).

    SSM(x') = out_proj(norm(SS2D(silu(dwconv(in_x)))) * silu(z)) with (in_x, z) = in_proj(norm(x')),
    optionally gated by global context (squeeze-excitation). The MLP is two 1x1 convs with GELU.
    Both norms are per-token channel LayerNorms (as in Mamba-2): the scan output is cubic in its
    input, and BatchNorm running statistics let it blow up in eval mode.
    """

    def __init__(self, channels: int, stride: int, cfg: ModelConfig) -> None:
        super().__init__()
        c = channels
        self.reduce = conv_bn(c, c, stride=stride)
        self.norm = ChannelLayerNorm(c)
        self.out_norm = ChannelLayerNorm(c)
        self.in_proj = nn.Conv2d(c, 2 * c, 1, bias=False)
        self.dwconv = nn.Conv2d(c, c, 3, padding=1, groups=c)
        self.scan = SelectiveScan2D(c, cfg.state_dim, cfg.ssm_heads, cfg.ssm_state, cfg.adaptive_weighting)
        self.out_proj = nn.Conv2d(c, c, 1, bias=False)
        self.context = SqueezeExcite(c) if cfg.global_context else None
        hidden = int(c * cfg.mlp_ratio)
        self.mlp = nn.Sequential(nn.Conv2d(c, hidden, 1), nn.GELU(), nn.Conv2d(hidden, c, 1))
        mlp_out = self.mlp[2]
        assert isinstance(mlp_out, nn.Conv2d) and mlp_out.bias is not None  # the Conv2d built just above
        nn.init.zeros_(mlp_out.weight)
        nn.init.zeros_(mlp_out.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.reduce(x)
        u, z = self.in_proj(self.norm(x)).chunk(2, dim=1)
        s = self.out_norm(self.scan(F.silu(self.dwconv(u)))) * F.silu(z)
        s = self.out_proj(s)
        if self.context is not None:
            s = self.context(s)
        return x + self.mlp(s)
