"""Shapes, parameter counts and the ablation switches of the encoder pair."""

from __future__ import annotations

from collections import Counter
from dataclasses import replace
from functools import cache

import pytest
import torch

from app.nn.config import ModelConfig
from app.nn.networks import ExportEncoder, VNPSNet, count_parameters, encoder_parameters
from tests.nn.conftest import small_config

# parameter counts of the shipped default architecture (ModelConfig())
DEFAULT_TOTAL = 2_133_611
DEFAULT_MAMBA = 1_174_400


@cache
def traced_ops(cfg: ModelConfig, realtime: bool = False) -> Counter[str]:
    """Multiset of aten op kinds in the traced graph of one encoder."""
    enc = ExportEncoder(VNPSNet(cfg), realtime).eval()
    x = torch.randn(1, 3, cfg.input_size, cfg.input_size)
    with torch.no_grad():
        graph = torch.jit.trace(enc, x, check_trace=False).inlined_graph
    return Counter(n.kind() for n in graph.nodes())


def test_default_parameter_counts() -> None:
    net = VNPSNet(ModelConfig())
    assert count_parameters(net) == DEFAULT_TOTAL
    assert count_parameters(net.mamba) == DEFAULT_MAMBA
    assert encoder_parameters(net, realtime=True) == DEFAULT_TOTAL - DEFAULT_MAMBA
    assert encoder_parameters(net, realtime=False) == DEFAULT_TOTAL


def test_embeddings_are_unit_1000_vectors() -> None:
    torch.manual_seed(0)
    net = VNPSNet(ModelConfig()).eval()
    x = torch.randn(3, 3, 96, 96)
    with torch.no_grad():
        base, rt = net.embed(x), net.embed(x, realtime=True)
    assert base.shape == rt.shape == (3, 1000)
    assert torch.allclose(base.norm(dim=1), torch.ones(3), atol=1e-5)
    assert torch.allclose(rt.norm(dim=1), torch.ones(3), atol=1e-5)
    # the Mamba blocks make the two paths differ
    assert float((base - rt).abs().max()) > 1e-3


def test_trunk_resolutions() -> None:
    net = VNPSNet(ModelConfig()).eval()
    with torch.no_grad():
        feats = net.trunk(torch.randn(1, 3, 96, 96))
        final = feats[-1]
        for block in net.mamba:
            final = block(final)
    assert [tuple(f.shape[1:]) for f in feats] == [(48, 24, 24), (128, 12, 12)]
    assert tuple(final.shape[1:]) == (128, 6, 6)


SWITCHES = [
    ("gaussian_pyramid", False),
    ("residual_network", False),
    ("cross_scale_fusion", False),
    ("mamba_blocks", 0),
    ("mamba_blocks", 1),
    ("mamba_blocks", 2),
    ("ssm_state", False),
    ("adaptive_weighting", False),
    ("global_context", False),
    ("spatial_grid", 2),
    ("orientation_stem", True),
]


@pytest.mark.parametrize(("name", "value"), SWITCHES)
def test_each_switch_changes_the_graph(name: str, value: object) -> None:
    cfg = small_config(mamba_blocks=4)
    off = replace(cfg, **{name: value})
    params_on, params_off = count_parameters(VNPSNet(cfg)), count_parameters(VNPSNet(off))
    ops_on, ops_off = traced_ops(cfg), traced_ops(off)
    assert params_on != params_off or ops_on != ops_off
    assert sum(ops_on.values()) != sum(ops_off.values())


def test_switch_effects_on_ops() -> None:
    cfg = small_config(mamba_blocks=4)
    assert traced_ops(cfg)["aten::cumsum"] == 4
    assert traced_ops(replace(cfg, ssm_state=False))["aten::cumsum"] == 0
    assert traced_ops(replace(cfg, mamba_blocks=2))["aten::cumsum"] == 2
    assert traced_ops(cfg)["aten::softplus"] == 4
    # fixed delta: softplus of a constant parameter, no dt projection conv
    assert traced_ops(cfg)["aten::_convolution"] - traced_ops(replace(cfg, adaptive_weighting=False))[
        "aten::_convolution"
    ] == 4
    # the real-time path bypasses every Mamba block
    assert traced_ops(cfg, realtime=True)["aten::cumsum"] == 0


def test_invalid_mamba_count() -> None:
    with pytest.raises(ValueError, match="mamba_blocks"):
        ModelConfig(mamba_blocks=3)
