"""The VNPS encoder pair: baseline (trunk + Mamba blocks) and real-time (trunk, Mamba bypassed).

Both share the Pyramid Extraction Block, the residual multi-scale stages and the aggregation head,
so their 1000-d L2-normalised embeddings live in one space: frames encoded by the real-time path
are matched against map cells encoded by the baseline path.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from app.nn.config import ModelConfig
from app.nn.mamba import MambaBlock
from app.nn.orientation import GRID as ORIENTATION_GRID
from app.nn.orientation import OrientationStem, pooled_orientation
from app.nn.pyramid import MultiScaleStage, PyramidExtractionBlock


class GeM(nn.Module):
    """Generalised-mean pooling with a learned exponent."""

    def __init__(self, p: float = 3.0, eps: float = 1e-3) -> None:
        super().__init__()
        self.p = nn.Parameter(torch.tensor(p))
        self.eps = eps  # keeps the gradient of m ** (1/p) finite where a channel is ~0 everywhere

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        p = self.p.clamp(1.0, 5.0)
        return x.clamp(min=self.eps).pow(p).mean(dim=(2, 3)).pow(1.0 / p)


class AggregationHead(nn.Module):
    """Multi-scale aggregation: a spatial pyramid of the final map (global GeM and, unless
    ``spatial_grid`` is 0, a ``spatial_grid`` x ``spatial_grid`` average grid of reduced channels,
    which keeps the layout of the cell: fields look alike, their arrangement does not), GeM of the
    earlier stages, a global-context gate and the projection to the embedding."""

    def __init__(self, widths: list[int], cfg: ModelConfig, out_dim: int | None = None) -> None:
        super().__init__()
        self.pools = nn.ModuleList(GeM() for _ in widths)
        self.grid = cfg.spatial_grid
        self.reduce = (
            nn.Sequential(
                nn.Conv2d(widths[-1], cfg.spatial_channels, 1, bias=False),
                nn.BatchNorm2d(cfg.spatial_channels),
                nn.ReLU(inplace=True),
            )
            if cfg.spatial_grid > 0
            else None
        )
        dim = sum(widths) + (cfg.spatial_channels * cfg.spatial_grid**2 if self.reduce is not None else 0)
        # batch-centred: pooled CNN features share a large common component that LayerNorm keeps
        self.norm = nn.BatchNorm1d(dim)
        self.context = (
            nn.Sequential(nn.Linear(dim, dim // 4), nn.ReLU(), nn.Linear(dim // 4, dim))
            if cfg.global_context
            else None
        )
        self.proj = nn.Linear(dim, out_dim or cfg.embedding_dim)

    def forward(self, feats: list[torch.Tensor]) -> torch.Tensor:
        pooled = [pool(f) for pool, f in zip(self.pools, feats, strict=True)]
        if self.reduce is not None:
            r = self.reduce(feats[-1])
            k = int(r.shape[-1]) // self.grid  # a static kernel (adaptive pooling does not export)
            pooled.append(F.avg_pool2d(r, k, stride=k).flatten(1))
        v = self.norm(torch.cat(pooled, dim=1))
        if self.context is not None:
            v = v * torch.sigmoid(self.context(v))
        return F.normalize(self.proj(v), dim=1)


class VNPSNet(nn.Module):
    """Shared trunk + Mamba blocks + head. ``embed(x, realtime=True)`` bypasses the Mamba blocks."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.stem = OrientationStem(cfg.mean, cfg.std) if cfg.orientation_stem else None
        self.pyramid = PyramidExtractionBlock(cfg)
        widths = [cfg.stem_channels, *cfg.stage_channels]
        self.stages = nn.ModuleList(
            MultiScaleStage(cin, cout, cfg) for cin, cout in zip(widths[:-1], widths[1:], strict=True)
        )
        c = widths[-1]
        self.mamba = nn.ModuleList(
            MambaBlock(c, stride=2 if i == 0 else 1, cfg=cfg) for i in range(cfg.mamba_blocks)
        )
        keep = 2 * ORIENTATION_GRID**2 if cfg.orientation_stem else 0
        self.head = AggregationHead([*cfg.stage_channels, c], cfg, cfg.embedding_dim - keep)

    def trunk(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Feature maps of the residual stages (shared by both encoders)."""
        f = self.pyramid(self.stem(x) if self.stem is not None else x)
        feats = []
        for stage in self.stages:
            f = stage(f)
            feats.append(f)
        return feats

    def fixed_descriptor(self, x: torch.Tensor) -> torch.Tensor | None:
        """The pooled orientation descriptor kept in the embedding (None without the orientation stem)."""
        if self.stem is None:
            return None
        return pooled_orientation(self.stem(x), self.cfg.input_size) * self.cfg.orientation_weight

    def head_from_trunk(
        self, feats: list[torch.Tensor], realtime: bool, fixed: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Embeddings from trunk features; the Mamba blocks run unless ``realtime``."""
        final = feats[-1]
        if not realtime:
            for block in self.mamba:
                final = block(final)
        learned = self.head([*feats, final])
        if fixed is None:
            return learned
        return F.normalize(torch.cat([learned, fixed], dim=1), dim=1)

    def embed(self, x: torch.Tensor, realtime: bool = False) -> torch.Tensor:
        """(N, 3, S, S) normalised images -> (N, embedding_dim) unit vectors."""
        return self.head_from_trunk(self.trunk(x), realtime, self.fixed_descriptor(x))


class ExportEncoder(nn.Module):
    """One encoder of the pair as a plain image -> embedding module (what goes into ONNX)."""

    def __init__(self, net: VNPSNet, realtime: bool) -> None:
        super().__init__()
        self.net = net
        self.realtime = realtime

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.net.embed(image, realtime=self.realtime)


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def encoder_parameters(net: VNPSNet, realtime: bool) -> int:
    """Parameters that the given encoder actually uses (the real-time one skips the Mamba blocks)."""
    total = count_parameters(net)
    return total - count_parameters(net.mamba) if realtime else total
