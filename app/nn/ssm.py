"""Four-direction 2-D selective state-space model (SS2D) in a parallel, ONNX-exportable form.

For one scan direction the selective SSM (Mamba / VMamba, with the scalar-per-head decay of
Mamba-2) is the recurrence

    h_t = exp(delta_t * A) h_{t-1} + delta_t * B_t x_t,      y_t = C_t . h_t + D x_t

with input-dependent step ``delta_t`` and projections ``B_t``, ``C_t``. Unrolled, it is the masked
quadratic form ``y_t = sum_{k<=t} (C_t . B_k) exp(P_t - P_k) delta_k x_k`` with the log-space
cumulative sum ``P_t = sum_{j<=t} delta_j A``. The reversed scan is the same with ``k >= t`` and
``exp(P_k - P_t)``, so all four directions (row-major, reversed, column-major, reversed) are one
batched CumSum + Exp + MatMul, with no Python loop over the sequence. This is exact, fast for the
short sequences used here (L <= 144) and exports to ONNX opset 17 (CumSum, Where, Exp, MatMul).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

DIRECTIONS = 4


def _to_sequences(t: torch.Tensor) -> torch.Tensor:
    """(B, 4, X, H, W) -> (B, 4, X, L): directions 0-1 row-major, 2-3 column-major."""
    rows = t[:, :2].flatten(3)
    cols = t[:, 2:].transpose(3, 4).flatten(3)
    return torch.cat([rows, cols], dim=1)


def _from_sequences(y: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """(B, 4, X, L) -> sum over directions, back to (B, X, H, W)."""
    b, _, x, _ = y.shape
    rows = y[:, :2].reshape(b, 2, x, h, w)
    cols = y[:, 2:].reshape(b, 2, x, w, h).transpose(3, 4)
    return (rows + cols).sum(dim=1)


class SelectiveScan2D(nn.Module):
    """SS2D: the four-direction selective scan over a (B, C, H, W) feature map.

    ``ssm_state=False`` removes the recurrence (no A, each token only sees itself: no long-sequence
    memory). ``adaptive=False`` replaces the input-dependent step by a learned constant per head.
    """

    sign: torch.Tensor  # registered buffer

    def __init__(self, channels: int, state_dim: int, heads: int, ssm_state: bool, adaptive: bool) -> None:
        super().__init__()
        self.c, self.n, self.heads = channels, state_dim, heads
        self.p = channels // heads
        self.ssm_state, self.adaptive = ssm_state, adaptive
        k = DIRECTIONS
        self.bc_proj = nn.Conv2d(channels, k * 2 * state_dim, 1, bias=False)
        dt_init = torch.log(torch.expm1(torch.linspace(0.01, 0.2, heads))).repeat(k)
        if adaptive:
            self.dt_proj = nn.Conv2d(channels, k * heads, 1)
            nn.init.normal_(self.dt_proj.weight, std=0.02)
            assert self.dt_proj.bias is not None  # nn.Conv2d built with its default bias=True
            with torch.no_grad():
                self.dt_proj.bias.copy_(dt_init)
        else:
            self.dt_bias = nn.Parameter(dt_init.clone())
        if ssm_state:
            self.a_log = nn.Parameter(torch.log(torch.linspace(1.0, 8.0, heads)).repeat(k, 1))
        self.d_skip = nn.Parameter(torch.ones(channels))
        sign = torch.tensor([1.0, -1.0, 1.0, -1.0]).view(1, k, 1, 1, 1)
        self.register_buffer("sign", sign, persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        k, length = DIRECTIONS, h * w
        u = _to_sequences(x.unsqueeze(1).expand(b, k, c, h, w))  # (B, K, C, L)
        bc = _to_sequences(self.bc_proj(x).view(b, k, 2 * self.n, h, w))
        bm, cm = bc[:, :, : self.n], bc[:, :, self.n :]  # (B, K, N, L)
        if self.adaptive:
            dt = _to_sequences(self.dt_proj(x).view(b, k, self.heads, h, w))
        else:
            dt = self.dt_bias.view(1, k, self.heads, 1).expand(b, k, self.heads, length)
        delta = F.softplus(dt)  # (B, K, Hh, L)
        gram = torch.matmul(cm.transpose(2, 3), bm)  # (B, K, L_t, L_k) = C_t . B_k
        idx = torch.arange(length, device=x.device)
        if self.ssm_state:
            a = -torch.exp(self.a_log).view(1, k, self.heads, 1)
            cum = torch.cumsum(delta * a, dim=-1)  # P_t, non-increasing
            diff = (cum.unsqueeze(-1) - cum.unsqueeze(-2)) * self.sign  # (B, K, Hh, t, k)
            lower = idx.view(-1, 1) >= idx.view(1, -1)
            mask = torch.stack([lower, lower.t(), lower, lower.t()]).view(1, k, 1, length, length)
            decay = torch.exp(torch.where(mask, diff, -math.inf))
        else:
            eye = (idx.view(-1, 1) == idx.view(1, -1)).to(x.dtype)
            decay = eye.view(1, 1, 1, length, length)
        mix = gram.unsqueeze(2) * decay * delta.unsqueeze(-2)  # (B, K, Hh, t, k)
        uh = u.view(b, k, self.heads, self.p, length).transpose(3, 4)  # (B, K, Hh, L, P)
        y = torch.matmul(mix, uh).transpose(3, 4).reshape(b, k, c, length)
        return _from_sequences(y, h, w) / k + self.d_skip.view(1, c, 1, 1) * x


def reference_scan(x: torch.Tensor, module: SelectiveScan2D) -> torch.Tensor:
    """Step-by-step recurrent evaluation of ``module`` (slow; used to test the parallel form)."""
    b, c, h, w = x.shape
    k, length = DIRECTIONS, h * w
    u = _to_sequences(x.unsqueeze(1).expand(b, k, c, h, w))
    bc = _to_sequences(module.bc_proj(x).view(b, k, 2 * module.n, h, w))
    bm, cm = bc[:, :, : module.n], bc[:, :, module.n :]
    if module.adaptive:
        dt = _to_sequences(module.dt_proj(x).view(b, k, module.heads, h, w))
    else:
        dt = module.dt_bias.view(1, k, module.heads, 1).expand(b, k, module.heads, length)
    delta = F.softplus(dt)
    a = -torch.exp(module.a_log).view(1, k, module.heads, 1) if module.ssm_state else None
    uh = u.view(b, k, module.heads, module.p, length)
    y = torch.zeros_like(uh)
    for d in range(k):
        order = range(length) if d % 2 == 0 else range(length - 1, -1, -1)
        state = torch.zeros(b, module.heads, module.p, module.n)
        prev = None
        for t in order:
            inp = (delta[:, d, :, t, None, None] * uh[:, d, :, :, t, None]) * bm[:, d, None, None, :, t]
            if module.ssm_state and a is not None:
                # forward: decay of the target step; reversed: decay of the source step
                step = t if d % 2 == 0 else prev
                factor = torch.exp(delta[:, d, :, step] * a[:, d, :, 0]) if step is not None else None
                state = state * factor[..., None, None] + inp if factor is not None else inp
            else:
                state = inp
            y[:, d, :, :, t] = (state * cm[:, d, None, None, :, t]).sum(-1)
            prev = t
    return _from_sequences(y.reshape(b, k, c, length), h, w) / k + module.d_skip.view(1, c, 1, 1) * x
