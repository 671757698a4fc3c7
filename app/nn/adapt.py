"""Per-region self-supervised adaptation: fine-tune the encoder pair on one region's own map.

The region's working raster is split like the training scenes: the eastern ``val_fraction`` is held
out and gives the before/after figures, the rest feeds the triplet sampler. Anchors and positives
come from the same date (a region has one map), so the frame rendering (heading, scale, tilt, blur,
noise, exposure, JPEG, occluders) is what the networks learn to see through.
"""

from __future__ import annotations

import datetime as dt
import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from app.nn.data import FrameJitter, TripletSampler, render_cell, render_frame
from app.nn.export import encoder_entries, load_weights, onnx_encoder, save_weights, write_encoders
from app.nn.train import TrainConfig, fit, split_x
from app.nn.validate import ValidationSet, evaluate

Progress = Callable[[float, str], None]
REPORTED = ("recall_at_1", "recall_at_5", "median_error_m", "mean_error_m", "frames", "cells")
MIN_VALIDATION_CELLS = 9


@dataclass(frozen=True)
class AdaptConfig:
    """What an adaptation job may be asked for (the API and CLI fields)."""

    steps: int = 300
    batch: int = 16
    seed: int = 0
    lr: float = 3e-4
    val_fraction: float = 0.2
    val_frames: int = 200
    max_val_cells: int = 800
    checkpoint_every: int = 50
    threads: int = 2
    keep: float = 0.0  # weight of the pull towards the starting model's embeddings


    def train_config(self) -> TrainConfig:
        """The optimiser settings of a fine-tuning run (short warm-up, mining from the start)."""
        return TrainConfig(
            steps=self.steps, batch=self.batch, seed=self.seed, lr=self.lr, warmup=min(20, self.steps // 5),
            mine_after=0, val_fraction=self.val_fraction, val_frames=self.val_frames,
            checkpoint_every=min(self.checkpoint_every, self.steps), threads=self.threads, w_keep=self.keep,
        )


@dataclass(frozen=True)
class RegionImagery:
    """A region's working raster and grid, in working pixels."""

    rgb: np.ndarray  # H x W x 3 uint8
    valid: np.ndarray  # H x W bool
    cell_px: int
    stride_px: int
    gsd_m: float


def validation_window(
    width: float, height: float, x_range: tuple[float, float], cell_px: int, stride_px: int, max_cells: int
) -> tuple[np.ndarray, np.ndarray]:
    """Cell-centre x and y coordinates of a grid block inside ``x_range``, shrunk about its middle
    until it holds at most ``max_cells`` cells."""
    half = cell_px / 2
    xs = np.arange(x_range[0] + half, x_range[1] - half + 1e-6, stride_px)
    ys = np.arange(half, height - half + 1e-6, stride_px)
    while len(xs) * len(ys) > max_cells:
        if len(ys) >= len(xs):
            ys = ys[1:] if len(ys) % 2 else ys[:-1]
        else:
            xs = xs[1:] if len(xs) % 2 else xs[:-1]
    return xs, ys


def region_validation_set(
    img: RegionImagery, x_range: tuple[float, float], size: int, n_frames: int, max_cells: int, seed: int = 1234,
    frames_from: list[np.ndarray] | None = None,
) -> ValidationSet:
    """Held-out cells on the region's own grid and frames rendered inside them, from the same map or,
    in turn, from the ``frames_from`` dates (other maps on the same pixel grid)."""
    h, w = img.rgb.shape[:2]
    xs, ys = validation_window(w, h, x_range, img.cell_px, img.stride_px, max_cells)
    half = img.cell_px // 2
    cell_xy = np.array(
        [(x, y) for y in ys for x in xs
         if img.valid[int(y) - half : int(y) + half, int(x) - half : int(x) + half].mean() >= 0.9],
        np.float64,
    ).reshape(-1, 2)
    if len(cell_xy) < MIN_VALIDATION_CELLS:
        raise ValueError(
            f"the held-out strip holds {len(cell_xy)} valid cells (needs {MIN_VALIDATION_CELLS}): the region "
            "is too small to measure an adaptation (a larger map or a larger val_fraction)"
        )
    cells = np.stack([render_cell(img.rgb, (float(x), float(y)), img.cell_px, size) for x, y in cell_xy])
    empty = np.zeros((0, size, size, 3), np.uint8)
    held_out = ValidationSet(cells, cell_xy, empty, np.zeros((0, 2)), float(img.cell_px), img.gsd_m)
    return with_frames(held_out, img, n_frames, seed, frames_from)


def with_frames(
    vs: ValidationSet, img: RegionImagery, n_frames: int, seed: int, frames_from: list[np.ndarray] | None = None
) -> ValidationSet:
    """The same cells with ``n_frames`` new frames (random places inside them, drawn with ``seed``)."""
    size = vs.cells.shape[1]
    rng = np.random.default_rng(seed)
    lo, hi = vs.cell_xy.min(0), vs.cell_xy.max(0)
    frame_xy: list[tuple[float, float]] = []
    while len(frame_xy) < n_frames:
        x, y = rng.uniform(lo[0], hi[0]), rng.uniform(lo[1], hi[1])
        if img.valid[int(y), int(x)]:
            frame_xy.append((x, y))
    jitter = FrameJitter(photometric=(0.3, 0.7))
    sources = frames_from or [img.rgb]
    frames = np.stack([render_frame(sources[i % len(sources)], xy, img.cell_px, size, rng, jitter)
                       for i, xy in enumerate(frame_xy)])
    return replace(vs, frames=frames, frame_xy=np.array(frame_xy))


def _figures(metrics: dict[str, float]) -> dict[str, float]:
    return {k: metrics[k] for k in REPORTED}


def improved(before: dict[str, float], after: dict[str, float]) -> bool:
    """An adaptation is kept when recall@1 rises, or holds with a lower median error."""
    if after["recall_at_1"] != before["recall_at_1"]:
        return after["recall_at_1"] > before["recall_at_1"]
    return after["median_error_m"] < before["median_error_m"]


def adapt_model(
    img: RegionImagery, base_dir: Path, out_dir: Path, work_dir: Path, ac: AdaptConfig, progress: Progress,
    dates: list[np.ndarray] | None = None,
    tag: str = "",
) -> dict[str, Any]:
    """Fine-tune the pair in ``base_dir`` on ``img``; write the adapted pair to ``out_dir``.

    ``dates`` are other maps of the region on its pixel grid (``img.valid`` then covers all of them):
    frames and cells come from different dates, as in ``vnps train``, and the validation frames are
    rendered from those dates. ``work_dir`` keeps the checkpoints, so a job restarted after a crash
    continues where it stopped; ``tag`` ends the adapted pair's version (the job id).

    Two sets of held-out frames over the same cells: one picks the best checkpoint, the other gives
    the reported figures before (the ONNX pair in ``base_dir``) and after (the ONNX pair written to
    ``out_dir``), so that the reported gain is not the best of several noisy draws.
    """
    torch.set_num_threads(ac.threads)
    torch.manual_seed(ac.seed)
    net = load_weights(base_dir)
    cfg = net.cfg
    tc = ac.train_config()
    train_x, val_x = split_x(img.rgb.shape[1], ac.val_fraction)
    progress(0.0, "building the held-out validation set")
    val = region_validation_set(img, val_x, cfg.input_size, ac.val_frames, ac.max_val_cells, frames_from=dates)
    report = with_frames(val, img, ac.val_frames, seed=4321, frames_from=dates)
    base_frames = onnx_encoder(base_dir / "realtime.onnx", cfg, ac.threads)
    base_cells = onnx_encoder(base_dir / "baseline.onnx", cfg, ac.threads)
    before = evaluate(report, base_frames, base_cells)
    initial = evaluate(val, base_frames, base_cells)
    cell_px = (0.8 * img.cell_px, 1.25 * img.cell_px)
    rasters = [img.rgb, *(dates or [])]
    sampler = TripletSampler(rasters, train_x, cfg.input_size, seed=ac.seed, cell_px=cell_px, valid=img.valid)
    sampler.sample(1)  # fails here, before any training, when the training area is too small
    last = work_dir / "last.pt"
    resume = torch.load(last, weights_only=False) if last.exists() else None

    def on_step(step: int, losses: dict[str, float]) -> None:
        loss = losses.get("loss", math.nan)
        progress(0.05 + 0.85 * step / tc.steps, f"fine-tuning: step {step}/{tc.steps}, loss {loss:.3f}")

    teacher = load_weights(base_dir).requires_grad_(False) if ac.keep > 0 else None
    history = fit(net, sampler, val, tc, work_dir, resume=resume, progress=False, on_step=on_step, initial=initial,
                  teacher=teacher)
    best_path = work_dir / "best.pt"  # missing only after a crash between the two checkpoint writes
    best = torch.load(best_path if best_path.exists() else last, weights_only=False)
    net.load_state_dict(best["model"])
    net.eval()
    progress(0.92, "exporting the adapted encoders")
    files, diffs = write_encoders(net, out_dir)
    after = evaluate(report, onnx_encoder(files["realtime"], cfg, ac.threads),
                     onnx_encoder(files["baseline"], cfg, ac.threads))
    base_manifest = json.loads((base_dir / "manifest.json").read_text())
    outcome: dict[str, Any] = {
        "before": _figures(before),
        "after": _figures(after),
        "gain_recall_at_1": after["recall_at_1"] - before["recall_at_1"],
        "gain_median_error_m": before["median_error_m"] - after["median_error_m"],
        "improved": improved(before, after),
        "best_step": int(best["step"]),
        "steps": tc.steps,
        "base_version": base_manifest.get("version"),
        "root_version": base_manifest.get("adaptation", {}).get("root_version") or base_manifest.get("version"),
        "dates": 1 + len(dates or []),
        "validation": "cross-date" if dates else "same-date",
        "protocol": (f"held-out eastern {ac.val_fraction:.0%} of the region's map; {len(report.cells)} cells of "
                     f"{img.cell_px} px on the region's grid, {len(report.frames)} frames rendered from "
                     + (f"the {len(dates)} other dates" if dates else "the same map")
                     + " (heading +-10 deg, scale +-15%, tilt, photometric noise), not those that chose the "
                     "checkpoint; a hit is a cell centre within half a cell of the frame centre"),
        "history": [{k: m[k] for k in ("step", "loss", "recall_at_1", "median_error_m") if k in m}
                    for m in history["validation"]],
    }
    manifest = {
        **{k: base_manifest[k] for k in ("embedding_dim",) if k in base_manifest},
        "version": f"{outcome['root_version']}+adapted-{dt.date.today():%Y%m%d}" + (f"-{tag}" if tag else ""),
        "created_at": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "encoders": encoder_entries(net, files),
        "weights": save_weights(net, out_dir),
        "adaptation": {"config": asdict(ac), **{k: v for k, v in outcome.items() if k != "history"},
                       "parity_max_abs_diff": diffs},
        "training": base_manifest.get("training"),
    }
    (out_dir / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    progress(1.0, "adapted encoders written")
    return {**outcome, "version": manifest["version"]}
