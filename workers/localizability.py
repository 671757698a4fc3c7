"""The localizability step of a generation: measure every cell's cues (its stored vector against the region's
other cells through the store's search, the texture of its crop) and store the predicted error and p_unique."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from app.config import Settings
from app.localize.localizability import (
    LOOK_ALIKE_CELLS,
    MODEL,
    CellCues,
    LocalizabilityModel,
    far_distance,
    look_alike,
    look_alike_shrink,
    texture_cues,
)
from app.store import Stores
from app.store.models import CellScore, LocalizabilityReference
from workers.generation import CellPlan, CropSource, Progress

MODEL_NAME = "localizability/1"
MAX_K = 512  # hits asked of the store per cell: enough to pass the overlapping neighbours


def altitude_range(params: dict[str, Any], settings: Settings) -> tuple[float, float]:
    """The flight altitudes a region was laid out for: its own, else the service's defaults."""
    return (float(params.get("altitude_m_min") or settings.default_altitude_min_m),
            float(params.get("altitude_m_max") or settings.default_altitude_max_m))


def reference_of(params: dict[str, Any], settings: Settings) -> LocalizabilityReference:
    """The altitude (middle of the region's expected range) and HFOV the map predicts for."""
    low, high = altitude_range(params, settings)
    return LocalizabilityReference((low + high) / 2, float(settings.default_hfov_deg), MODEL_NAME)


def measure_cues(
    stores: Stores, region_id: str, generation: int, plan: CellPlan, stored: np.ndarray, crops: CropSource,
    progress: Progress,
) -> list[CellCues]:
    """The cues of every planned cell (progress 0..1); `stored` are the vectors written for `plan.positions`."""
    grid = plan.grid
    exclusion = grid.cell_px / grid.stride_px  # centres farther than one cell: frames that share nothing
    k = int(min(len(plan.positions), MAX_K, 4 * math.ceil(exclusion + 1) ** 2 + 16))
    cues = []
    n = grid.cell_px
    reach = LOOK_ALIKE_CELLS * n
    for i, (row, col) in enumerate(plan.positions):
        hits = stores.regions.search(region_id, generation, stored[i], k)
        d_far = far_distance(np.array([h.cell.row for h in hits]), np.array([h.cell.col for h in hits]),
                             np.array([h.distance for h in hits]), row, col, exclusion)
        x0, y0 = grid.cell_origin_px(row, col)
        edges, isotropy = texture_cues(crops.crop(x0, y0, n))
        wx, wy = max(0, x0 - reach), max(0, y0 - reach)
        shrink = look_alike_shrink(n)  # read shrunk: the surroundings are 5 x 5 cells
        window = crops.shrunk(wx, wy, n + 2 * reach, shrink)
        similar = look_alike(window, (x0 - wx) // shrink, (y0 - wy) // shrink, n // shrink)
        cues.append(CellCues(d_far, similar, edges, isotropy))
        if i % 200 == 0:
            progress(i / len(plan.positions), f"localizability {i}/{len(plan.positions)} cells")
    return cues


def score_cells(
    positions: Sequence[tuple[int, int]], cues: Sequence[CellCues], gsd_m: float,
    model: LocalizabilityModel = MODEL,
) -> list[CellScore]:
    """Each cell's predicted error and p_unique from its cues."""
    scores = []
    for (row, col), cue in zip(positions, cues, strict=True):
        p = model.p_unique(cue)
        scores.append(CellScore(row, col, model.predicted_error_m(cue, p, gsd_m), p))
    return scores


def store_localizability(
    stores: Stores, region_id: str, generation: int, plan: CellPlan, stored: np.ndarray, crops: CropSource,
    reference: LocalizabilityReference, progress: Progress,
) -> list[CellScore]:
    """Measure, score and store one generation's localizability map (progress 0..1)."""
    cues = measure_cues(stores, region_id, generation, plan, stored, crops, progress)
    scores = score_cells(plan.positions, cues, plan.grid.gsd_m)
    stores.regions.save_localizability(region_id, generation, reference, scores)
    progress(1.0, "localizability stored")
    return scores
