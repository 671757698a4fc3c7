"""Training losses: the paper's 3-positive triplet loss with mined negatives, InfoNCE, distillation."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def far_mask(anchor_xy: torch.Tensor, cand_xy: torch.Tensor, cell_px: torch.Tensor) -> torch.Tensor:
    """(B, M) True where candidate cell and anchor footprint cannot overlap (Chebyshev > 1.5 cells)."""
    d = (anchor_xy[:, None, :] - cand_xy[None, :, :]).abs().amax(dim=-1)
    return d > 1.5 * cell_px[:, None]


def triplet_loss(
    anchor: torch.Tensor, positives: torch.Tensor, negative: torch.Tensor, margin: float
) -> torch.Tensor:
    """sum_i [||a - p_i||^2 - ||a - n||^2 + margin]_+ (sec 4.4), averaged over the batch.

    anchor (B, D), positives (B, 3, D), negative (B, D); all L2-normalised.
    """
    d_pos = (anchor[:, None, :] - positives).pow(2).sum(-1)
    d_neg = (anchor - negative).pow(2).sum(-1)
    return F.relu(d_pos - d_neg[:, None] + margin).sum(dim=1).mean()


def mine_semihard(
    anchor: torch.Tensor, positives: torch.Tensor, cands: torch.Tensor, far: torch.Tensor
) -> torch.Tensor:
    """Hardest far candidate that is still less similar than the anchor's least similar positive
    (FaceNet's semi-hard rule: plain hardest-negative mining collapses the embedding); a random
    far candidate where there is none."""
    sim = anchor.detach() @ cands.detach().t()
    floor = (anchor.detach()[:, None, :] * positives.detach()).sum(-1).amin(dim=1, keepdim=True)
    ok = far & (sim < floor)
    semi = sim.masked_fill(~ok, -4.0).argmax(dim=1)
    rand = torch.rand(far.shape).masked_fill(~far, -1.0).argmax(dim=1)
    return torch.where(ok.any(dim=1), semi, rand)


def info_nce(
    anchor: torch.Tensor, target: torch.Tensor, cands: torch.Tensor, far: torch.Tensor, tau: float
) -> torch.Tensor:
    """-log softmax of the anchor's own cell against the far candidates (near ones are ignored)."""
    pos = (anchor * target).sum(-1, keepdim=True) / tau
    neg = (anchor @ cands.t() / tau).masked_fill(~far, float("-inf"))
    logits = torch.cat([pos, neg], dim=1)
    return (torch.logsumexp(logits, dim=1) - pos[:, 0]).mean()


def distillation(student: torch.Tensor, teacher: torch.Tensor) -> torch.Tensor:
    """1 - cos(realtime(x), stop_grad(baseline(x))) on the same crop."""
    return (1.0 - (student * teacher.detach()).sum(-1)).mean()
