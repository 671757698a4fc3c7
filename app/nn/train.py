"""Self-supervised dynamic-triplet training of the encoder pair (paper sec 4.4)."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from tqdm import tqdm

from app.nn.config import ModelConfig
from app.nn.data import TripletSampler, is_excluded, load_rgb, normalise
from app.nn.losses import distillation, far_mask, info_nce, mine_semihard, triplet_loss
from app.nn.networks import VNPSNet
from app.nn.validate import ValidationSet, build_validation_set, evaluate_net

VALIDATION_MAP_DATE = "20160816"


@dataclass
class TrainConfig:
    """Optimisation and sampling settings (the model lives in ``ModelConfig``)."""

    steps: int = 2000
    batch: int = 24
    seed: int = 0
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup: int = 100
    margin: float = 0.4
    tau: float = 0.07
    w_triplet: float = 0.5
    w_nce: float = 1.0
    mine_after: int = 200
    w_distill: float = 1.0
    w_keep: float = 0.0  # fine-tuning: pull the embeddings towards the starting model's (needs a teacher)
    bank_size: int = 512
    val_fraction: float = 0.25
    val_frames: int = 300
    checkpoint_every: int = 200
    threads: int = 1
    cell_px: tuple[float, float] = (48.0, 80.0)
    command: str = ""
    data: list[str] = field(default_factory=list)


def split_x(width: int, val_fraction: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """Training and validation x ranges (the validation area is the eastern ``val_fraction``)."""
    cut = width * (1.0 - val_fraction)
    return (0.0, cut), (cut, float(width))


def load_training_rasters(paths: list[Path]) -> tuple[list[np.ndarray], list[str]]:
    """Load the usable dates (the acceptance-test dates are skipped)."""
    usable = sorted(p for p in paths if not is_excluded(p))
    if len(usable) < 2:
        raise ValueError("need at least two usable dates (2012-07-31 and 2020-08-31 are reserved)")
    return [load_rgb(p) for p in usable], [p.name for p in usable]


def make_validation(rasters: list[np.ndarray], names: list[str], tc: TrainConfig, size: int) -> ValidationSet:
    """Held-out set: cells from the 2016 map (or the first date), frames from the other dates."""
    idx = next((i for i, n in enumerate(names) if VALIDATION_MAP_DATE in n), 0)
    others = [r for i, r in enumerate(rasters) if i != idx]
    _, val_x = split_x(rasters[0].shape[1], tc.val_fraction)
    return build_validation_set(rasters[idx], others, val_x, size, n_frames=tc.val_frames)


class EmbeddingBank:
    """FIFO of recent baseline cell embeddings and their centres: extra mined negatives."""

    def __init__(self, size: int, dim: int) -> None:
        self.emb = torch.zeros(0, dim)
        self.xy = torch.zeros(0, 2)
        self.size = size

    def push(self, emb: torch.Tensor, xy: torch.Tensor) -> None:
        self.emb = torch.cat([emb.detach(), self.emb])[: self.size]
        self.xy = torch.cat([xy, self.xy])[: self.size]


def train_step(
    net: VNPSNet, batch: dict[str, np.ndarray], bank: EmbeddingBank, tc: TrainConfig, step: int = 10**9,
    teacher: VNPSNet | None = None,
) -> tuple[torch.Tensor, dict[str, float]]:
    """Loss of one batch: triplet (3 positives, mined far negative) + InfoNCE + distillation, and
    with a ``teacher`` (the frozen starting model of a fine-tuning run) ``w_keep`` times the squared
    distance of the embeddings to the teacher's, so that what the start already knew is kept.

    The negative is a random far cell for the first ``mine_after`` steps, then the semi-hard far
    cell of the batch and the bank (see ``mine_semihard``).
    """
    cfg = net.cfg
    b, s = batch["anchors"].shape[0], cfg.input_size
    images = np.concatenate([batch["anchors"], batch["positives"].reshape(3 * b, s, s, 3)])
    inputs = torch.from_numpy(normalise(images, cfg.mean, cfg.std))
    feats = net.trunk(inputs)
    fixed = net.fixed_descriptor(inputs)

    def part(sl: slice) -> torch.Tensor | None:
        return fixed[sl] if fixed is not None else None

    anchor = net.head_from_trunk([f[:b] for f in feats], realtime=True, fixed=part(slice(0, b)))
    pos = net.head_from_trunk([f[b:] for f in feats], realtime=False, fixed=part(slice(b, None))).view(b, 3, -1)
    high_rt = net.head_from_trunk([f[b : 4 * b : 3] for f in feats], realtime=True, fixed=part(slice(b, 4 * b, 3)))
    xy = torch.from_numpy(batch["centres"]).float()
    cands = torch.cat([pos.reshape(3 * b, -1), bank.emb])
    cand_xy = torch.cat([xy.reshape(3 * b, 2), bank.xy])
    far = far_mask(torch.from_numpy(batch["anchor_centres"]).float(), cand_xy, torch.from_numpy(batch["cell_px"]).float())
    if step < tc.mine_after:
        idx = torch.rand(far.shape).masked_fill(~far, -1.0).argmax(dim=1)
    else:
        idx = mine_semihard(anchor, pos, cands, far)
    negative = cands[idx]
    l_tri = triplet_loss(anchor, pos, negative, tc.margin)
    l_nce = info_nce(anchor, pos[:, 0], cands, far, tc.tau)
    l_dis = distillation(high_rt, pos[:, 0])
    loss = tc.w_triplet * l_tri + tc.w_nce * l_nce + tc.w_distill * l_dis
    parts = {"triplet": l_tri.item(), "nce": l_nce.item(), "distill": l_dis.item()}
    if teacher is not None and tc.w_keep > 0:
        with torch.no_grad():
            t_anchor = teacher.embed(inputs[:b], realtime=True)
            t_pos = teacher.embed(inputs[b:], realtime=False)
        l_keep = ((anchor - t_anchor) ** 2).sum(1).mean() + ((pos.reshape(3 * b, -1) - t_pos) ** 2).sum(1).mean()
        loss = loss + tc.w_keep * l_keep
        parts["keep"] = l_keep.item()
    bank.push(pos[:, 0], xy[:, 0])
    return loss, {"loss": loss.item(), **parts}


def lr_at(step: int, tc: TrainConfig) -> float:
    """Linear warm-up then cosine decay to 5% of the peak."""
    if step < tc.warmup:
        return tc.lr * (step + 1) / tc.warmup
    t = (step - tc.warmup) / max(1, tc.steps - tc.warmup)
    return tc.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(1.0, t))))


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Atomic torch.save."""
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    tmp.replace(path)


def train(
    paths: list[Path], out: Path, tc: TrainConfig, mc: ModelConfig, resume: Path | None = None, progress: bool = True
) -> dict[str, Any]:
    """Train, validating and checkpointing every ``checkpoint_every`` steps; returns the history.

    With ``resume`` the model configuration is the checkpoint's (``mc`` is ignored)."""
    ck = torch.load(resume, weights_only=False) if resume is not None else None
    if ck is not None:
        mc = ModelConfig.from_dict(ck["model_config"])
    torch.set_num_threads(tc.threads)
    torch.manual_seed(tc.seed)
    rasters, names = load_training_rasters(paths)
    tc.data = names
    train_x, _ = split_x(rasters[0].shape[1], tc.val_fraction)
    cell_px = cast(tuple[float, float], tuple(tc.cell_px))  # tuple(): a list after a JSON round trip
    sampler = TripletSampler(rasters, train_x, mc.input_size, seed=tc.seed, cell_px=cell_px)
    val = make_validation(rasters, names, tc, mc.input_size)
    return fit(VNPSNet(mc), sampler, val, tc, out, resume=ck, progress=progress)


StepCallback = Callable[[int, dict[str, float]], None]


def fit(
    net: VNPSNet,
    sampler: TripletSampler,
    val: ValidationSet,
    tc: TrainConfig,
    out: Path,
    resume: dict[str, Any] | None = None,
    progress: bool = True,
    on_step: StepCallback | None = None,
    initial: dict[str, float] | None = None,
    teacher: VNPSNet | None = None,
) -> dict[str, Any]:
    """The optimisation loop shared by ``vnps train`` and per-region adaptation.

    Writes ``last.pt`` and ``best.pt`` (highest validation recall@1) into ``out`` every
    ``checkpoint_every`` steps; ``resume`` is a checkpoint dict to continue from; ``on_step(step,
    running losses)`` is called after every step; ``initial`` are the validation figures of the
    starting weights when the caller has them already; ``teacher`` a frozen model for the ``w_keep``
    term. Returns the history.
    """
    mc = net.cfg
    out.mkdir(parents=True, exist_ok=True)
    opt = torch.optim.AdamW(net.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    bank = EmbeddingBank(tc.bank_size, mc.embedding_dim)
    history: dict[str, Any] = {"validation": [], "untrained": initial}
    step = 0
    if resume is not None:
        net.load_state_dict(resume["model"])
        opt.load_state_dict(resume["optimizer"])
        sampler.rng.bit_generator.state = resume["sampler_rng"]
        torch.set_rng_state(resume["torch_rng"])
        history, step = resume["history"], resume["step"]
    if history["untrained"] is None:
        history["untrained"] = evaluate_net(val, net)
        if progress:
            tqdm.write(f"untrained: {json.dumps(history['untrained'])}")
    net.train()
    bar = tqdm(total=tc.steps, initial=step, disable=not progress, desc="train", mininterval=5.0)
    running: dict[str, float] = {}
    t0 = time.time()
    while step < tc.steps:
        for g in opt.param_groups:
            g["lr"] = lr_at(step, tc)
        loss, parts = train_step(net, sampler.sample(tc.batch), bank, tc, step, teacher)
        opt.zero_grad(set_to_none=True)
        step += 1
        if torch.isfinite(loss):
            loss.backward()
            if torch.isfinite(torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)):
                opt.step()
                running = {k: 0.95 * running.get(k, v) + 0.05 * v for k, v in parts.items()}
        if progress and (not running or not all(math.isfinite(v) for v in parts.values())):
            tqdm.write(f"step {step}: non-finite loss or gradient, update skipped")
        bar.update(1)
        bar.set_postfix({k: f"{v:.3f}" for k, v in running.items()})
        if on_step is not None:
            on_step(step, running)
        if step % tc.checkpoint_every == 0 or step == tc.steps:
            metrics = {"step": step, "elapsed_s": round(time.time() - t0, 1), **running, **evaluate_net(val, net)}
            history["validation"].append(metrics)
            if progress:
                tqdm.write(f"step {step}: {json.dumps(metrics)}")
            state = {
                "model": net.state_dict(),
                "optimizer": opt.state_dict(),
                "model_config": mc.to_dict(),
                "train_config": asdict(tc),
                "sampler_rng": sampler.rng.bit_generator.state,
                "torch_rng": torch.get_rng_state(),
                "history": history,
                "step": step,
            }
            save_checkpoint(out / "last.pt", state)
            best = max(history["validation"], key=lambda m: (m["recall_at_1"], -m["median_error_m"]))
            if best["step"] == step:
                save_checkpoint(out / "best.pt", state)
            (out / "history.json").write_text(json.dumps(history, indent=2))
    bar.close()
    return history
