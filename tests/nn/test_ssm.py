"""The parallel four-direction selective scan equals the step-by-step recurrence."""

from __future__ import annotations

import pytest
import torch

from app.nn.ssm import SelectiveScan2D, reference_scan


@pytest.mark.parametrize(("ssm_state", "adaptive"), [(True, True), (True, False), (False, True)])
def test_parallel_scan_matches_recurrence(ssm_state: bool, adaptive: bool) -> None:
    torch.manual_seed(0)
    scan = SelectiveScan2D(8, state_dim=4, heads=2, ssm_state=ssm_state, adaptive=adaptive)
    with torch.no_grad():
        for p in scan.parameters():
            p.add_(0.3 * torch.randn_like(p))
    x = torch.randn(2, 8, 3, 5)
    with torch.no_grad():
        fast, slow = scan(x), reference_scan(x, scan)
    assert fast.shape == (2, 8, 3, 5)
    assert torch.allclose(fast, slow, atol=1e-5), float((fast - slow).abs().max())


def test_scan_mixes_the_whole_sequence() -> None:
    """With memory on, changing one corner token changes the output at the opposite corner."""
    torch.manual_seed(1)
    scan = SelectiveScan2D(8, 4, 2, ssm_state=True, adaptive=True).eval()
    memoryless = SelectiveScan2D(8, 4, 2, ssm_state=False, adaptive=True)
    x = torch.randn(1, 8, 4, 4)
    x2 = x.clone()
    x2[..., 0, 0] += 1.0
    with torch.no_grad():
        diff = (scan(x2) - scan(x)).abs()
        d2 = (memoryless(x2) - memoryless(x)).abs()
    assert float(diff[..., 3, 3].max()) > 1e-4
    assert float(d2[..., 3, 3].max()) == 0.0
