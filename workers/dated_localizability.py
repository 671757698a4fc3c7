"""The dated-localizability job: measure a ready region's localizability with other maps (dates) of it.

For every cell of the published generation (every `step`-th row and column), and for each other date, the job
renders `frames` frames from that date over the cell (near its centre, a random heading, at the map's
reference altitude and HFOV, the simulator's camera) and localizes each as a one-shot with heading and altitude,
through the engine as a client's frame would be. What locked is pooled per cell
(`app.localize.dated_localizability`) into p_unique and the predicted error, which replace the generation's
map-only predictions. The region serves throughout; nothing else of it changes.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.errors import BadRaster, InvalidInput, NotReady, VNPSError
from app.geo.grid import Grid
from app.geo.raster import inspect_source, read_onto_grid
from app.localize.context import region_raster
from app.localize.dated_localizability import LOCK_M, MODEL_NAME, LockCount, pooled_p_unique
from app.localize.engine import Engine
from app.localize.frame import Telemetry, decode_image
from app.localize.localizability import MODEL, texture_cues
from app.sim.flight import Camera, render_frame
from app.sim.route import Pose
from app.store import Stores
from app.store.models import Cell, CellScore, Job, LocalizabilityReference, Region
from workers.generation import Progress

MIN_DATE_OVERLAP = 0.5  # another date must cover at least this share of the region's valid pixels
FRAME_PX = 256  # width of a rendered frame (4:3), as the eval's one-shots
PHOTOMETRIC = 0.4  # the simulator's default exposure and colour perturbation of a frame
MAX_FRAMES = 8
MAX_STEP = 16


def queue_dated_localizability(stores: Stores, region_id: str, params: dict[str, Any]) -> Job:
    """Queue a measurement of a ready region's localizability with other maps of it (`params["sources"]`,
    each checked like an upload; at least one)."""
    region = stores.regions.get_region(region_id)
    sources = params.get("sources") or []
    if not sources:
        raise InvalidInput("name at least one other map (date) of the region in sources")
    for source in sources:
        inspect_source(Path(source))
    if region.generation == 0:
        raise NotReady(f"region {region_id!r} is {region.state}: only a ready region can be measured")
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
    frames = max(1, min(MAX_FRAMES, int(job.params.get("frames", 1))))
    step = max(1, min(MAX_STEP, int(job.params.get("step", 1))))
    progress(0.01, "reading the region's map")
    grid, rgb, valid = region_raster(region)
    dates = []
    for i, path in enumerate(Path(p) for p in job.params["sources"]):
        progress(0.02, f"resampling date {i + 1} onto the region's grid")
        other, other_valid = read_onto_grid(path, grid.crs, grid.transform, grid.width, grid.height)
        overlap = float((other_valid & valid).sum() / max(1, valid.sum()))
        if overlap < MIN_DATE_OVERLAP:
            raise BadRaster(f"{path.name} covers {overlap:.0%} of the region's map (at least {MIN_DATE_OVERLAP:.0%} needed)")
        dates.append((other, other_valid))
    current = stores.regions.localizability(region.id)
    reference = current.reference
    cells = [c.cell for c in current.cells]
    counts = _measure(engine, region, grid, cells, dates, reference, frames, step, int(job.params.get("seed", 0)),
                      progress)
    prior = {(c.cell.row, c.cell.col): c.p_unique for c in current.cells}
    pooled = pooled_p_unique(counts, prior)
    scores = []
    for cell in cells:
        x0, y0 = grid.cell_origin_px(cell.row, cell.col)
        _, isotropy = texture_cues(rgb[y0 : y0 + grid.cell_px, x0 : x0 + grid.cell_px])
        p = pooled[(cell.row, cell.col)]
        scores.append(CellScore(cell.row, cell.col, MODEL.error_for(p, isotropy, grid.gsd_m), p))
    if stores.regions.get_region(region.id).generation != generation:
        raise VNPSError("superseded: a new generation was published while this job ran")
    model = f"{MODEL_NAME}+{job.id[:8]}"  # the measurement, so that tiles and their ETags change with it
    stores.regions.save_localizability(region.id, generation, LocalizabilityReference(
        reference.altitude_m, reference.hfov_deg, model), scores)
    rendered = sum(c.frames for c in counts.values())
    locked = sum(c.locked for c in counts.values())
    progress(1.0, f"localizability measured: {locked} of {rendered} frames locked")
    return {"dates": len(dates), "cells": len(cells), "cells_measured": len(counts), "frames": rendered,
            "locked": locked, "model": model}


def _measure(
    engine: Engine, region: Region, grid: Grid, cells: list[Cell], dates: list[tuple[np.ndarray, np.ndarray]],
    reference: LocalizabilityReference, frames: int, step: int, seed: int, progress: Progress,
) -> dict[tuple[int, int], LockCount]:
    """Frames rendered from each date over the measured cells, localized; per cell, how many locked."""
    rng = np.random.default_rng(seed)
    camera = Camera(width_px=FRAME_PX, hfov_deg=reference.hfov_deg)
    jitter = grid.stride_px * grid.gsd_m / 2
    chosen = [c for c in cells if c.row % step == 0 and c.col % step == 0]
    counts = {}
    for i, cell in enumerate(chosen):
        px, py = ~grid.transform @ (cell.x, cell.y)
        locked = tried = 0
        for image, valid in dates:
            if not _inside(valid, px, py):
                continue
            for _ in range(frames):
                pose = Pose(0.0, cell.x + float(rng.uniform(-jitter, jitter)), cell.y + float(rng.uniform(-jitter, jitter)),
                            reference.altitude_m, float(rng.uniform(0.0, 360.0)))
                frame = render_frame(image, grid.transform, pose, camera, rng, photometric=PHOTOMETRIC)
                ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
                fix = engine.localize(region.id, decode_image(jpeg.tobytes()), Telemetry(
                    altitude_m=reference.altitude_m, heading_deg=pose.heading_deg, hfov_deg=reference.hfov_deg))
                tried += 1
                if (fix.status == "ok" and fix.x is not None and fix.y is not None
                        and math.hypot(fix.x - pose.x, fix.y - pose.y) <= LOCK_M):
                    locked += 1
        if tried:
            counts[(cell.row, cell.col)] = LockCount(locked, tried)
        if i % 20 == 0:
            progress(0.05 + 0.9 * i / len(chosen), f"localizability from other dates: {i}/{len(chosen)} cells")
    return counts


def _inside(valid: np.ndarray, px: float, py: float) -> bool:
    """Whether the pixel (px, py) lies on valid imagery of the date."""
    col, row = int(px), int(py)
    return 0 <= row < valid.shape[0] and 0 <= col < valid.shape[1] and bool(valid[row, col])
