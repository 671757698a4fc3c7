"""Validation on the held-out area: recall@k of frames to cells and metric error of the top-1 cell."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from app.nn.config import ModelConfig
from app.nn.data import FrameJitter, normalise, render_cell, render_frame
from app.nn.networks import VNPSNet

Encoder = Callable[[np.ndarray], np.ndarray]


@dataclass
class ValidationSet:
    """Map cells of one date on a grid, frames of other dates at random places, all held out."""

    cells: np.ndarray  # (M, S, S, 3) uint8
    cell_xy: np.ndarray  # (M, 2) source px
    frames: np.ndarray  # (F, S, S, 3) uint8
    frame_xy: np.ndarray  # (F, 2)
    cell_px: float
    gsd_m: float


def build_validation_set(
    map_raster: np.ndarray,
    frame_rasters: list[np.ndarray],
    x_range: tuple[float, float],
    size: int,
    n_frames: int = 200,
    cell_px: float = 64.0,
    stride_px: float = 32.0,
    gsd_m: float = 5.0,
    seed: int = 1234,
) -> ValidationSet:
    """Grid of ``cell_px`` cells with ``stride_px`` inside ``x_range`` and frames centred inside it."""
    h = map_raster.shape[0]
    half = cell_px / 2
    xs = np.arange(x_range[0] + half, x_range[1] - half + 1e-6, stride_px)
    ys = np.arange(half, h - half + 1e-6, stride_px)
    cell_xy = np.array([(x, y) for y in ys for x in xs], np.float64)
    cells = np.stack([render_cell(map_raster, (float(x), float(y)), cell_px, size) for x, y in cell_xy])
    rng = np.random.default_rng(seed)
    jitter = FrameJitter(photometric=(0.3, 0.7))
    frame_xy = np.stack(
        [rng.uniform(x_range[0] + half, x_range[1] - half, n_frames), rng.uniform(half, h - half, n_frames)], 1
    )
    frames = np.stack(
        [
            render_frame(frame_rasters[i % len(frame_rasters)], (float(x), float(y)), cell_px, size, rng, jitter)
            for i, (x, y) in enumerate(frame_xy)
        ]
    )
    return ValidationSet(cells, cell_xy, frames, frame_xy, cell_px, gsd_m)


def evaluate(vs: ValidationSet, encode_frames: Encoder, encode_cells: Encoder) -> dict[str, float]:
    """recall@1/@5 (a hit is a cell whose centre lies within half a cell of the true frame centre)
    and the median / mean error in metres of the top-1 cell centre."""
    f = encode_frames(vs.frames)
    c = encode_cells(vs.cells)
    f = f / np.linalg.norm(f, axis=1, keepdims=True)
    c = c / np.linalg.norm(c, axis=1, keepdims=True)
    order = np.argsort(-(f @ c.T), axis=1)
    dist = np.linalg.norm(vs.frame_xy[:, None, :] - vs.cell_xy[None, :, :], axis=-1)  # (F, M)
    hit = dist <= vs.cell_px / 2
    ranked_hit = np.take_along_axis(hit, order, axis=1)
    err = np.take_along_axis(dist, order[:, :1], axis=1)[:, 0] * vs.gsd_m
    return {
        "recall_at_1": float(ranked_hit[:, :1].any(1).mean()),
        "recall_at_5": float(ranked_hit[:, :5].any(1).mean()),
        "median_error_m": float(np.median(err)),
        "mean_error_m": float(err.mean()),
        "cell_cos_mean": float(((c @ c.T).sum() - len(c)) / (len(c) * (len(c) - 1))),
        "frames": int(len(vs.frames)),
        "cells": int(len(vs.cells)),
    }


def torch_encoder(net: VNPSNet, cfg: ModelConfig, realtime: bool, batch: int = 64) -> Encoder:
    """Wrap the torch network as a uint8 (N,S,S,3) -> (N,D) encoder, runtime preprocessing included."""

    def encode(images: np.ndarray) -> np.ndarray:
        was_training = net.training
        net.eval()
        out = []
        with torch.no_grad():
            for i in range(0, len(images), batch):
                x = torch.from_numpy(normalise(images[i : i + batch], cfg.mean, cfg.std))
                out.append(net.embed(x, realtime=realtime).numpy())
        net.train(was_training)
        return np.concatenate(out)

    return encode


def evaluate_net(vs: ValidationSet, net: VNPSNet) -> dict[str, float]:
    """Frames through the real-time path, cells through the baseline path (as in the service)."""
    return evaluate(vs, torch_encoder(net, net.cfg, True), torch_encoder(net, net.cfg, False))
