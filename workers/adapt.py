"""The adaptation job: fine-tune the encoders on a region's map, re-encode its cells, switch atomically.

The region keeps serving its published generation throughout. The new generation (same working
raster, new vectors, new PCA) and the adapted encoder pair become visible in one transaction, and only
when the adapted pair does better than the current one on the region's held-out strip (or `force`).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

from app.config import Settings
from app.datafiles import features_path
from app.errors import NotReady, VNPSError
from app.geo.raster import inspect_source
from app.geo.raster_store import RasterStore
from app.localize.context import region_raster
from app.runtime.encoder import Encoders
from app.store import Stores
from app.store.models import Job, Region
from workers.generation import (
    ArrayCrops,
    Progress,
    after_publish,
    discard_generation,
    encode_cells,
    plan_cells,
    read_other_date,
    within,
    write_generation,
)
from workers.localizability import reference_of, store_localizability

TORCH_MISSING = "adaptation needs torch, which this worker lacks: pip install 'vnps[train]' (torch==2.13.0)"
ADAPT_FIELDS = ("steps", "batch", "seed", "lr", "val_fraction", "keep")
SAME_DATE_CAVEAT = ("validated on frames of the map's own date: it does not show whether flights in another "
                    "season or year gain; give other dates of the region (`sources`) for a cross-date figure")


def queue_adaptation(stores: Stores, region_id: str, params: dict[str, Any]) -> Job:
    """Queue an adaptation of a ready region with nothing else queued or running on it.

    `params["sources"]` may name other maps (dates) of the region; each is checked here like an upload.
    """
    region = stores.regions.get_region(region_id)
    for source in params.get("sources") or []:
        inspect_source(Path(source))
    if region.generation == 0:
        raise NotReady(f"region {region_id!r} is {region.state}: only a ready region can be adapted")
    return stores.jobs.enqueue_generation("adapt", region_id, params)  # one transaction: no two at once


def _link_raster(src: Path, dst: Path) -> None:
    """The new generation shares the working raster: a hard link where possible, else a copy."""
    if src.resolve() == dst.resolve():
        raise VNPSError(f"the new generation's raster {dst} is the published one")
    dst.unlink(missing_ok=True)
    try:
        os.link(src, dst)
    except OSError:
        tmp = dst.with_suffix(".tmp")
        shutil.copyfile(src, tmp)
        tmp.replace(dst)


def run_adapt(job: Job, settings: Settings, stores: Stores, encoders: Encoders, progress: Progress) -> dict[str, Any]:
    """Run one adaptation job; safe to re-run after a crash (training resumes from its checkpoint)."""
    try:
        from app.nn.adapt import AdaptConfig, RegionImagery, adapt_model
    except ImportError as exc:
        raise VNPSError(TORCH_MISSING) from exc
    if job.region_id is None:
        raise VNPSError("an adaptation job needs a region")
    region = stores.regions.get_region(job.region_id)
    generation = int(job.params["generation"])
    out_dir = settings.files.model(region.id, job.id)
    if region.generation >= generation:  # this job ran before and published, or a newer job did
        if region.model_dir is not None and Path(region.model_dir) == out_dir:
            _after_publish(settings, stores, encoders, job, Path(str(region.raster_path)))
            return _published_result(out_dir, region)
        raise VNPSError(f"superseded: the region already serves generation {region.generation}")
    if region.generation == 0 or region.raster_path is None:
        raise NotReady(f"region {region.id!r} is {region.state}: only a ready region can be adapted")
    ac = AdaptConfig(**{k: job.params[k] for k in ADAPT_FIELDS if k in job.params}, threads=settings.train_threads)
    progress(0.01, "reading the region's map")
    working = Path(region.raster_path)
    grid, rgb, region_valid = region_raster(region)
    valid = region_valid
    base = encoders.for_model(region.model_dir)
    scratch = settings.files.scratch(job.id)
    dates = []
    for i, date_path in enumerate(Path(p) for p in job.params.get("sources") or []):
        progress(0.01, f"resampling date {i + 1} onto the region's grid")
        other, other_valid = read_other_date(date_path, grid, valid)
        dates.append(other)
        valid = valid & other_valid
    imagery = RegionImagery(rgb, valid, grid.cell_px, grid.stride_px, grid.gsd_m)
    try:
        outcome = adapt_model(imagery, base.model_dir, out_dir, scratch / "train", ac, within(progress, 0.02, 0.8),
                              dates=dates, tag=job.id[:6])
    except (ValueError, FileNotFoundError) as exc:
        raise VNPSError(f"cannot adapt region {region.id!r}: {exc}") from exc
    result: dict[str, Any] = {**outcome, "applied": False, "generation": region.generation}
    if not dates:
        result["caveat"] = SAME_DATE_CAVEAT
    if not (outcome["improved"] or job.params.get("force")):
        shutil.rmtree(out_dir, ignore_errors=True)
        shutil.rmtree(scratch, ignore_errors=True)
        before, after = outcome["before"]["recall_at_1"], outcome["after"]["recall_at_1"]
        progress(1.0, f"kept the current encoders: {outcome['validation']} recall@1 {before:.3f} -> {after:.3f} "
                      "on the held-out strip")
        return result
    adapted = encoders.for_model(out_dir)
    plan = plan_cells(grid, region_valid)
    raw = encode_cells(plan, rgb, adapted, scratch / "cells", settings.encode_batch, within(progress, 0.8, 0.95))
    stored = write_generation(stores, region.id, generation, grid, plan, raw, within(progress, 0.95, 0.97))
    count = len(stored)
    store_localizability(stores, region.id, generation, plan, stored, ArrayCrops(rgb),
                         reference_of(region.params, settings), within(progress, 0.97, 0.99))
    progress(0.99, "publishing")  # raises if another worker took the job over meanwhile
    if stores.regions.get_region(region.id).generation >= generation:
        raise VNPSError("superseded: a newer generation was published while this job ran")
    new_raster = settings.files.raster(region.id, generation)
    _link_raster(working, new_raster)
    if features_path(working).exists():  # same raster, same map features
        _link_raster(features_path(working), features_path(new_raster))
    RasterStore.of(settings).upload(new_raster, region.id, generation)
    stores.regions.publish_generation(region.id, generation, str(new_raster), None, str(out_dir), outcome["version"],
                                      lease=(job.id, job.worker_id))
    _after_publish(settings, stores, encoders, job, new_raster)
    result.update(applied=True, generation=generation, cells=count)
    gain = outcome["gain_recall_at_1"]
    progress(1.0, f"adapted: {outcome['validation']} recall@1 {outcome['before']['recall_at_1']:.3f} -> "
                  f"{outcome['after']['recall_at_1']:.3f} ({gain:+.3f}), {count} cells re-encoded")
    return result


def _after_publish(settings: Settings, stores: Stores, encoders: Encoders, job: Job, raster: Path) -> None:
    """What follows a publish (also when a re-run finds the job already published)."""
    after_publish(settings, job, raster)
    prune_models(settings, stores, encoders, str(job.region_id), job.id)


def _published_result(out_dir: Path, region: Region) -> dict[str, Any]:
    """What a job that published before its worker died reports when it is run again."""
    manifest = json.loads((out_dir / "manifest.json").read_text())
    figures = {k: v for k, v in manifest["adaptation"].items() if k not in ("config", "parity_max_abs_diff")}
    result = {**figures, "version": manifest["version"], "applied": True, "generation": region.generation,
              "cells": region.cells}
    if manifest["adaptation"].get("validation") == "same-date":
        result["caveat"] = SAME_DATE_CAVEAT
    return result


def prune_models(settings: Settings, stores: Stores, encoders: Encoders, region_id: str, job_id: str) -> None:
    """Remove the region's adapted pairs that nothing uses any more (none while other jobs run on it)."""
    if any(j.id != job_id for j in stores.jobs.active(region_id)):
        return
    keep = stores.regions.get_region(region_id).model_dir
    root = settings.files.region_models(region_id)
    for path in root.glob("*") if root.is_dir() else []:
        if keep is None or path != Path(keep):
            encoders.forget(path)
            shutil.rmtree(path, ignore_errors=True)


def discard_partial_adapt(settings: Settings, stores: Stores, job: Job, published: int) -> None:
    """After a failed adaptation: remove its generation, raster link, encoder pair and scratch."""
    if job.region_id is None:
        return
    discard_generation(settings, stores, job, published)
    out_dir = settings.files.model(job.region_id, job.id)
    region_model = stores.regions.get_region(job.region_id).model_dir
    if region_model is None or Path(region_model) != out_dir:
        shutil.rmtree(out_dir, ignore_errors=True)
