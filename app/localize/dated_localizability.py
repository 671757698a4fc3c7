"""Localizability from other dates of a region: what the engine's own one-shots of frames from those dates
measured over each cell, pooled with its neighbours' and with the map-only prediction.

A cell's p_unique from the map alone carries badly across dates (see the README, "The localizability map"):
what decides a cross-year lock is how the ground changed, which one image does not show. Other dates of the
region do show it. A job (`workers/dated_localizability.py`) renders frames from each other date over the
cells and localizes them as one-shots against the published generation; a frame "locks" when the one-shot
is claimed and within LOCK_M of where it was rendered. Frames over neighbouring cells see most of the same
ground (the stride is half a cell), so a cell's count pools its own frames with its 8 neighbours' at
NEIGHBOUR_WEIGHT, and the map-only p_unique stands for PRIOR_FRAMES frames (a Beta prior): a cell measured
by a handful of frames is pulled towards what the map alone predicted, not decided by one frame.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

MODEL_NAME = "localizability/dates-1"
LOCK_M = 50.0  # a frame locks: claimed (`ok`) and within this of its true position
NEIGHBOUR_WEIGHT = 0.5  # a neighbouring cell's frames count this much towards a cell
PRIOR_FRAMES = 0.25  # the map-only p_unique weighs like this many frames (it carried no skill across dates)


@dataclass(frozen=True)
class LockCount:
    """Frames rendered over a cell and how many of them locked."""

    locked: int
    frames: int


Position = tuple[int, int]  # (row, col) of a cell


def pooled_p_unique(
    counts: Mapping[Position, LockCount], prior: Mapping[Position, float],
    neighbour_weight: float = NEIGHBOUR_WEIGHT, prior_frames: float = PRIOR_FRAMES,
) -> dict[Position, float]:
    """p_unique of every cell of `prior` (row, col -> the map-only p_unique): its own and its neighbours'
    frames (`counts`, of the cells measured) pooled, with the prior standing for `prior_frames` frames.
    A cell with no measured frame near it keeps its prior."""
    out = {}
    for (row, col), p0 in prior.items():
        locked, frames = prior_frames * p0, prior_frames
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                count = counts.get((row + dr, col + dc))
                if count is None:
                    continue
                w = 1.0 if dr == dc == 0 else neighbour_weight
                locked += w * count.locked
                frames += w * count.frames
        out[(row, col)] = min(1.0, max(0.0, locked / frames))
    return out
