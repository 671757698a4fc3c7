"""Checking the localizability map against measurement: one-shots of frames simulated from another date over
a sample of a region's cells, the cells' cues and predictions beside them, and the rank statistics.

Shared by `scripts/calibrate_localizability.py` (fits the predictor's constants on trainable NAIP dates) and
`scripts/validate_localizability.py` (measures the shipped constants on another pair of dates).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from app.geo.blocks import CellWindows
from app.localize.context import region_raster
from app.localize.frame import Telemetry, decode_image
from app.localize.localizability import CellCues
from app.services import Services
from app.sim.flight import Camera, load_rgb, render_frame
from app.sim.route import Pose
from app.store.models import Cell, Region
from workers.generation import CellPlan
from workers.localizability import measure_cues

CORRECT_M = 50.0  # a one-shot "locks correctly": claimed (`ok`) and within this of the truth
NO_FIX_ERROR_M = 5000.0  # the error counted for a frame that gives no position at all


@dataclass(frozen=True)
class Trial:
    """What the frames over one sampled cell measured."""

    row: int
    col: int
    errors_m: list[float]  # per frame (NO_FIX_ERROR_M without a position)
    correct: list[bool]  # per frame: claimed and within CORRECT_M
    claimed: list[bool]  # per frame: the one-shot vouched for its position (`ok`)

    @property
    def error_m(self) -> float:
        """The cell's measured position error: the median over its frames, claimed or not."""
        return float(np.median(self.errors_m))

    @property
    def claimed_error_m(self) -> float:
        """The cell's measured error of what the service claims: the median over its frames, a frame without
        a claimed position counting as NO_FIX_ERROR_M (it gives nothing to fly on)."""
        return float(np.median([e if c else NO_FIX_ERROR_M for e, c in zip(self.errors_m, self.claimed, strict=True)]))


@dataclass(frozen=True)
class CellTrial:
    """A trial with the cell's cues and its stored prediction beside it."""

    trial: Trial
    cues: CellCues
    predicted_error_m: float
    p_unique: float


def region_cues(services: Services, region: Region, cells: list[Cell]) -> list[CellCues]:
    """The cues of the given cells of a published region, measured as the ingestion job measures them."""
    grid, _, _ = region_raster(region)
    stored = services.stores.regions.cell_vectors(region.id, [c.id for c in cells])
    plan = CellPlan(grid, [(c.row, c.col) for c in cells])
    with CellWindows(str(region.raster_path)) as crops:
        return measure_cues(services.stores, region.id, region.generation, plan, stored, crops, lambda f, m: None)


def sample_cells(cells: list[Cell], count: int, rng: np.random.Generator, keep_out_m: float,
                 box: tuple[float, float, float, float]) -> list[Cell]:
    """`count` cells drawn without replacement among those whose centre is `keep_out_m` inside `box`."""
    x0, y0, x1, y1 = box
    inside = [c for c in cells if x0 + keep_out_m <= c.x <= x1 - keep_out_m and y0 + keep_out_m <= c.y <= y1 - keep_out_m]
    picks = rng.choice(len(inside), size=min(count, len(inside)), replace=False)
    return [inside[int(i)] for i in sorted(picks)]


def run_trials(
    services: Services, region: Region, frames_tif: Path, cells: int, frames_per_cell: int, altitude_m: float,
    hfov_deg: float, seed: int, telemetry: bool = True, progress: bool = True,
) -> list[Trial]:
    """One-shots of frames rendered from `frames_tif` over a sample of the region's cells (near the centre of
    each, random heading, at `altitude_m`), with heading and altitude telemetry unless `telemetry` is False."""
    rng = np.random.default_rng(seed)
    image, transform = load_rgb(frames_tif)
    box = (transform.c, transform.f + image.shape[0] * transform.e, transform.c + image.shape[1] * transform.a,
           transform.f)
    footprint = 2 * altitude_m * math.tan(math.radians(hfov_deg) / 2)
    chosen = sample_cells(services.stores.regions.cells(region.id), cells, rng, footprint * 0.75, box)
    camera = Camera(width_px=256, hfov_deg=hfov_deg)
    jitter = float(region.stride_m or 0) / 2
    trials = []
    for i, cell in enumerate(chosen):
        errors, correct, claimed = [], [], []
        for _ in range(frames_per_cell):
            pose = Pose(0.0, cell.x + float(rng.uniform(-jitter, jitter)), cell.y + float(rng.uniform(-jitter, jitter)),
                        altitude_m, float(rng.uniform(0, 360)))
            rgb = render_frame(image, transform, pose, camera, rng)
            tel = (Telemetry(altitude_m=altitude_m, heading_deg=pose.heading_deg, hfov_deg=hfov_deg) if telemetry
                   else Telemetry(hfov_deg=hfov_deg))
            fix = services.engine.localize(region.id, decode_image(_jpeg(rgb)), tel)
            err = NO_FIX_ERROR_M if fix.x is None or fix.y is None else math.hypot(fix.x - pose.x, fix.y - pose.y)
            errors.append(round(min(err, NO_FIX_ERROR_M), 2))
            correct.append(fix.status == "ok" and err <= CORRECT_M)
            claimed.append(fix.status == "ok")
        trials.append(Trial(cell.row, cell.col, errors, correct, claimed))
        if progress and (i + 1) % 20 == 0:
            print(f"  {i + 1}/{len(chosen)} cells", flush=True)
    return trials


def save_trials(path: Path, trials: list[Trial]) -> None:
    """Write trials as JSON (they do not depend on the predictor, so a refit reuses them)."""
    path.write_text(json.dumps([asdict(t) for t in trials]))


def load_trials(path: Path) -> list[Trial]:
    """Trials written by `save_trials`."""
    return [Trial(int(t["row"]), int(t["col"]), [float(e) for e in t["errors_m"]], [bool(c) for c in t["correct"]],
                  [bool(c) for c in t["claimed"]]) for t in json.loads(path.read_text())]


def describe(services: Services, region: Region, trials: list[Trial]) -> list[CellTrial]:
    """Each trial with its cell's cues (measured now) and stored prediction."""
    by_cell = {(c.row, c.col): c for c in services.stores.regions.cells(region.id)}
    scores = {(s.cell.row, s.cell.col): s for s in services.stores.regions.localizability(region.id).cells}
    cues = region_cues(services, region, [by_cell[(t.row, t.col)] for t in trials])
    return [CellTrial(t, cue, scores[(t.row, t.col)].predicted_error_m, scores[(t.row, t.col)].p_unique)
            for t, cue in zip(trials, cues, strict=True)]


def _jpeg(rgb: np.ndarray) -> bytes:
    return cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()


def ranks(values: np.ndarray) -> np.ndarray:
    """Ranks 1..n, ties given their mean rank."""
    values = np.asarray(values, np.float64)
    order = np.argsort(values, kind="mergesort")
    out = np.empty(len(values), np.float64)
    sorted_values = values[order]
    i = 0
    while i < len(values):
        j = i
        while j + 1 < len(values) and sorted_values[j + 1] == sorted_values[i]:
            j += 1
        out[order[i : j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return out


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation (ties averaged); NaN when either side is constant."""
    ra, rb = ranks(a), ranks(b)
    if ra.std() == 0 or rb.std() == 0:
        return math.nan
    return float(np.corrcoef(ra, rb)[0, 1])


def roc_auc(scores: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve of `scores` for the boolean labels (Mann-Whitney); NaN with one class only."""
    positive = np.asarray(positive, bool)
    n_pos, n_neg = int(positive.sum()), int((~positive).sum())
    if n_pos == 0 or n_neg == 0:
        return math.nan
    r = ranks(np.asarray(scores, np.float64))
    return float((r[positive].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def fit_logistic(x: np.ndarray, y: np.ndarray, l2: float = 1e-2, steps: int = 50) -> np.ndarray:
    """Weights (bias first) of an L2-regularised logistic regression by Newton's method (bounded steps)."""
    design = np.hstack([np.ones((len(x), 1)), np.asarray(x, np.float64)])
    w = np.zeros(design.shape[1])
    penalty = l2 * np.eye(design.shape[1])
    penalty[0, 0] = 0.0
    target = np.asarray(y, np.float64)
    for _ in range(steps):
        p = 1 / (1 + np.exp(-np.clip(design @ w, -50, 50)))
        grad = design.T @ (p - target) + penalty @ w
        hess = design.T @ (design * (p * (1 - p))[:, None]) + penalty
        step = np.linalg.solve(hess + 1e-9 * np.eye(len(w)), grad)
        w -= step
        if np.abs(step).max() < 1e-8:
            break
    return w
