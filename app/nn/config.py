"""Model configuration: widths and the ablation switches of the encoders."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of the shared VNPS encoder pair (baseline = trunk + Mamba, realtime = trunk only).

    Every switch changes the graph, so each one can be ablated:
    - ``gaussian_pyramid``: multi-level Gaussian pyramid input (off: the full-resolution level only).
    - ``residual_network``: identity skips in the residual stages (off: plain conv stacks).
    - ``cross_scale_fusion``: learned, softmax-normalised fusion of pyramid levels and of the
      multi-scale branches in each stage (off: one branch, no fusion weights).
    - ``mamba_blocks``: number of Mamba blocks in the baseline (0, 1, 2 or 4).
    - ``ssm_state``: long-sequence memory, the SSM recurrence (off: memoryless per-token mixing).
    - ``adaptive_weighting``: input-dependent selective step delta (off: a learned fixed delta).
    - ``global_context``: squeeze-excitation gates in the Mamba blocks and a context gate on the
      pooled descriptor (off: neither).
    - ``spatial_grid``: also pool the final map onto an n x n grid of ``spatial_channels`` reduced
      channels, keeping the layout of the cell (0: global pooling only).
    - ``orientation_stem``: the network sees the doubled-angle gradient-orientation field instead of
      RGB, and the embedding keeps the pooled field as its last 128 dimensions (see app/nn/orientation.py).
    """

    input_size: int = 96
    embedding_dim: int = 1000
    pyramid_levels: int = 3
    stem_channels: int = 24
    stage_channels: tuple[int, ...] = (48, 128)
    state_dim: int = 16
    ssm_heads: int = 8
    mlp_ratio: float = 2.0
    spatial_grid: int = 0  # 0: global pooling only; n: also an n x n layout grid of the final map
    spatial_channels: int = 64
    gaussian_pyramid: bool = True
    residual_network: bool = True
    cross_scale_fusion: bool = True
    mamba_blocks: int = 4
    ssm_state: bool = True
    adaptive_weighting: bool = True
    global_context: bool = True
    orientation_stem: bool = False  # fixed gradient-orientation input stage + pooled orientation descriptor
    orientation_weight: float = 1.0  # share of the pooled orientation descriptor in the embedding
    mean: tuple[float, float, float] = field(default=(0.485, 0.456, 0.406))
    std: tuple[float, float, float] = field(default=(0.229, 0.224, 0.225))

    def __post_init__(self) -> None:
        if self.mamba_blocks not in (0, 1, 2, 4):
            raise ValueError(f"mamba_blocks must be 0, 1, 2 or 4, got {self.mamba_blocks}")
        if self.pyramid_levels < 1:
            raise ValueError("pyramid_levels must be >= 1")
        if self.stage_channels[-1] % self.ssm_heads:
            raise ValueError("the last stage width must be divisible by ssm_heads")
        if self.input_size % 32:
            raise ValueError("input_size must be a multiple of 32")

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """Inverse of :meth:`to_dict`; unknown keys are ignored."""
        known = {f.name for f in fields(cls)}
        kwargs: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items() if k in known}
        return cls(**kwargs)
