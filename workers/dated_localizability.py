"""The dated-localizability job: measure a ready region's localizability with other maps (dates) of it.

For every cell of the published generation (every `step`-th row and column), and for each other date, the job
renders `frames` frames from that date over the cell (near its centre, a random heading, at the map's
reference altitude and HFOV, the simulator's camera) and localizes each as a one-shot with heading and altitude,
through the engine as a client's frame would be. What locked is pooled per cell
(`app.localize.dated_localizability`) with the map-only prediction (measured again here, so that a second
measurement starts from the map, not from the first) into p_unique and the predicted error, which replace the
generation's predictions while it is still the published one. The region serves throughout; nothing else of
it changes. The dates are read one at a time, each whole (like an adaptation's): a region past
MAX_PIXELS, or a measurement past MAX_FRAMES one-shots, is refused when queued.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.errors import Conflict, InvalidInput, NotReady, TooLarge, VNPSError
from app.geo.grid import FastWgs84, Grid
from app.geo.raster import inspect_source
from app.localize.context import region_grid, region_raster
from app.localize.dated_localizability import LOCK_M, MODEL_NAME, LockCount, pooled_p_unique
from app.localize.engine import Engine
from app.localize.frame import Telemetry, decode_image
from app.localize.localizability import MODEL, texture_cues
from app.sim.flight import Camera, render_frame
from app.sim.route import Pose
from app.store import Stores
from app.store.models import Cell, CellScore, Job, LocalizabilityReference, Region
from workers.generation import ArrayCrops, CellPlan, Progress, read_other_date, within
from workers.localizability import measure_cues, score_cells

FRAME_PX = 256  # width of a rendered frame (4:3), as the eval's one-shots
PHOTOMETRIC = 0.4  # the simulator's default exposure and colour perturbation of a frame
MAX_FRAMES_PER_CELL = 8
MAX_STEP = 3  # every unmeasured cell keeps a measured neighbour (the pooling reaches one cell)
MAX_FRAMES = 100_000  # one-shots a job may run (about 3 hours on one core)
MAX_PIXELS = 250_000_000  # working-raster pixels: the map and one date in memory, 4 bytes a pixel each
GENERATION_JOBS = ("ingest", "adapt")


def queue_dated_localizability(stores: Stores, region_id: str, params: dict[str, Any]) -> Job:
    """Queue a measurement of a ready region's localizability with other maps of it (`params["sources"]`,
    each checked like an upload; at least one). Conflict while a job that writes a new generation, or another
    measurement, is queued or running on the region; TooLarge past the job's budgets."""
    region = stores.regions.get_region(region_id)
    sources = params.get("sources") or []
    if not sources:
        raise InvalidInput("name at least one other map (date) of the region in sources")
    for source in sources:
        inspect_source(Path(source))
    if region.generation == 0:
        raise NotReady(f"region {region_id!r} is {region.state}: only a ready region can be measured")
    stores.regions.localizability(region_id, None, 0)  # NotReady for a region ingested before the map existed
    active = [j for j in stores.jobs.list_jobs(region_id) if j.state in ("queued", "running")
              and j.kind in (*GENERATION_JOBS, "localizability")]
    if active:
        raise Conflict(f"region {region_id!r} has a {active[0].kind} job {active[0].state}; measure it afterwards")
    grid = region_grid(region)
    if grid.width * grid.height > MAX_PIXELS:
        raise TooLarge(f"the region's map has {grid.width * grid.height:,} pixels; at most {MAX_PIXELS:,} can be measured")
    step = _bounded(params, "step", 1, MAX_STEP)
    frames = len(sources) * _bounded(params, "frames", 1, MAX_FRAMES_PER_CELL) * math.ceil(region.cells / step**2)
    if frames > MAX_FRAMES:
        raise TooLarge(f"{frames:,} one-shots asked for; at most {MAX_FRAMES:,} (fewer dates or frames, or a larger step)")
    return stores.jobs.enqueue("localizability", region_id, {**params, "generation": region.generation})


def run_dated_localizability(job: Job, stores: Stores, engine: Engine, progress: Progress) -> dict[str, Any]:
    """Run one dated-localizability job with `engine` (the one its worker was given); a re-run measures again
    (nothing is kept between runs)."""
    if job.region_id is None:
        raise VNPSError("a localizability job needs a region")
    region = stores.regions.get_region(job.region_id)
    generation = int(job.params["generation"])
    if region.generation != generation:
        raise VNPSError(f"superseded: the region serves generation {region.generation}, not {generation}")
    frames = _bounded(job.params, "frames", 1, MAX_FRAMES_PER_CELL)
    step = _bounded(job.params, "step", 1, MAX_STEP)
    sources = [Path(p) for p in job.params["sources"]]
    progress(0.01, "reading the region's map")
    grid, rgb, valid = region_raster(region)
    current = stores.regions.localizability(region.id)
    cells = [c.cell for c in current.cells]
    prior = _map_only_p(stores, region, grid, cells, rgb, within(progress, 0.01, 0.05))
    rng = np.random.default_rng(int(job.params.get("seed", 0)))
    counts: dict[tuple[int, int], LockCount] = {}
    for i, (path, other, other_valid) in enumerate(_dates(sources, grid, valid)):
        share = within(progress, 0.05 + 0.9 * i / len(sources), 0.05 + 0.9 * (i + 1) / len(sources))
        share(0.0, f"date {i + 1} of {len(sources)}: {path.name}")
        measured = _measure(engine, region, grid, cells, other, other_valid, current.reference, frames, step, rng, share)
        for key, count in measured.items():
            before = counts.get(key, LockCount(0, 0))
            counts[key] = LockCount(before.locked + count.locked, before.frames + count.frames)
        del other, other_valid
    pooled = pooled_p_unique(counts, prior)
    scores = []
    for cell in cells:
        x0, y0 = grid.cell_origin_px(cell.row, cell.col)
        _, isotropy = texture_cues(rgb[y0 : y0 + grid.cell_px, x0 : x0 + grid.cell_px])
        p = pooled[(cell.row, cell.col)]
        scores.append(CellScore(cell.row, cell.col, MODEL.error_for(p, isotropy, grid.gsd_m), p))
    model = f"{MODEL_NAME}+{job.id[:8]}"  # the measurement, so that tiles and their ETags change with it
    reference = LocalizabilityReference(current.reference.altitude_m, current.reference.hfov_deg, model)
    try:
        stores.regions.save_localizability(region.id, generation, reference, scores, published_only=True)
    except Conflict as exc:
        raise VNPSError("superseded: a new generation was published while this job ran") from exc
    rendered = sum(c.frames for c in counts.values())
    locked = sum(c.locked for c in counts.values())
    progress(1.0, f"localizability measured: {locked} of {rendered} frames locked")
    return {"dates": len(sources), "cells": len(cells), "cells_measured": len(counts), "frames": rendered,
            "locked": locked, "model": model}


def _bounded(params: dict[str, Any], name: str, low: int, high: int) -> int:
    return max(low, min(high, int(params.get(name, low))))


def _map_only_p(stores: Stores, region: Region, grid: Grid, cells: list[Cell], rgb: np.ndarray,
                progress: Progress) -> dict[tuple[int, int], float]:
    """The map-only p_unique of every cell, measured as the ingestion measures it."""
    plan = CellPlan(grid, [(c.row, c.col) for c in cells])
    stored = stores.regions.cell_vectors(region.id, [c.id for c in cells])
    cues = measure_cues(stores, region.id, region.generation, plan, stored, ArrayCrops(rgb), progress)
    return {(s.row, s.col): s.p_unique for s in score_cells(plan.positions, cues, grid.gsd_m)}


def _dates(sources: list[Path], grid: Grid, valid: np.ndarray) -> Iterator[tuple[Path, np.ndarray, np.ndarray]]:
    """Each other date resampled onto the region's grid, one at a time (BadRaster when it covers too little)."""
    for path in sources:
        yield path, *read_other_date(path, grid, valid)


def _measure(
    engine: Engine, region: Region, grid: Grid, cells: list[Cell], image: np.ndarray, valid: np.ndarray,
    reference: LocalizabilityReference, frames: int, step: int, rng: np.random.Generator, progress: Progress,
) -> dict[tuple[int, int], LockCount]:
    """Frames rendered from one date over the measured cells, localized; per cell, how many locked."""
    camera = Camera(width_px=FRAME_PX, hfov_deg=reference.hfov_deg)
    jitter = grid.stride_px * grid.gsd_m / 2
    x0, y0 = grid.transform @ (0, grid.height)
    x1, y1 = grid.transform @ (grid.width, 0)
    to_true = FastWgs84(grid.crs, (min(x0, x1), max(x0, x1)), (min(y0, y1), max(y0, y1)))
    chosen = [c for c in cells if c.row % step == 0 and c.col % step == 0]
    counts = {}
    for i, cell in enumerate(chosen):
        px, py = ~grid.transform @ (cell.x, cell.y)
        if not _inside(valid, px, py):
            continue
        locked = 0
        for _ in range(frames):
            pose = Pose(0.0, cell.x + float(rng.uniform(-jitter, jitter)), cell.y + float(rng.uniform(-jitter, jitter)),
                        reference.altitude_m, float(rng.uniform(0.0, 360.0)))  # heading from grid north
            frame = render_frame(image, grid.transform, pose, camera, rng, photometric=PHOTOMETRIC)
            _, jpeg = cv2.imencode(".jpg", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
            heading = (pose.heading_deg + to_true.convergence_deg(pose.x, pose.y)) % 360.0  # as a compass tells it
            fix = engine.localize(region.id, decode_image(jpeg.tobytes()), Telemetry(
                altitude_m=reference.altitude_m, heading_deg=heading, hfov_deg=reference.hfov_deg))
            if (fix.status == "ok" and fix.x is not None and fix.y is not None
                    and math.hypot(fix.x - pose.x, fix.y - pose.y) <= LOCK_M):
                locked += 1
        counts[(cell.row, cell.col)] = LockCount(locked, frames)
        if i % 20 == 0:
            progress(i / len(chosen), f"localizability from other dates: {i}/{len(chosen)} cells")
    return counts


def _inside(valid: np.ndarray, px: float, py: float) -> bool:
    """Whether the pixel (px, py) lies on valid imagery of the date."""
    col, row = int(px), int(py)
    return 0 <= row < valid.shape[0] and 0 <= col < valid.shape[1] and bool(valid[row, col])
