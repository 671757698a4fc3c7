"""Ingestion scaled out: a prepared job's cells, split into chunk leases (`app.store.sql_chunks`) that several
workers encode in parallel into one vectors file in the job's scratch (the processes share VNPS_DATA_DIR).

The worker that prepares a job (working raster, grid, map features) writes what every chunk needs beside the
vectors: the plan of cells (`plan.npy`) and `ingest.json` (raster, grid, encode batch, encoder pair). A chunk
covers a whole number of encode batches, so the encoder sees the same batches whoever runs them and the
vectors are the ones a single worker writes; the last chunk's worker fits the PCA once on all of them and
publishes (`workers.ingest.finalize_ingest`).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from app.errors import VNPSError
from app.geo.blocks import CellWindows
from app.geo.grid import Grid
from app.geo.raster import raster_georeferencing
from app.runtime.encoder import Encoders
from app.store import Stores
from app.store.models import Chunk
from workers.generation import VECTOR_WIDTH, CellPlan, encode_batch_into, reserve

ENCODE_SPAN = (0.1, 0.9)  # the share of an ingestion job's progress its encoding takes
PREPARED = "ingest.json"
PLAN = "plan.npy"
VECTORS = "vectors.f32"

Report = Callable[[float, str], None]


class HandedOver(Exception):  # noqa: N818  (not an error: a control-flow signal to the runner)
    """This worker has no chunk of the job left to encode while others still encode theirs: the job goes on
    under their leases, and the one that finishes the last chunk publishes."""


@dataclass(frozen=True)
class PreparedIngest:
    """What a prepared ingestion job's chunks and its publish need, saved in its scratch."""

    raster: str  # the working raster of the generation
    width: int
    height: int
    cell_px: int
    stride_px: int
    total: int  # planned cells
    batch: int  # cells per encoder batch (every chunk is a whole number of them)
    model_dir: str | None  # the encoder pair (None: the service default)
    layout: dict[str, Any]  # crs, bounds (west, south, east, north), gsd_m, cell_size_m, stride_m

    def grid(self) -> Grid:
        """The generation's grid on its working raster."""
        transform, crs = raster_georeferencing(Path(self.raster))
        return Grid(transform, crs, self.width, self.height, self.cell_px, self.stride_px)


def chunk_cells(requested: int, batch: int) -> int:
    """Cells per chunk: `requested` rounded up to a whole number of encoder batches."""
    return max(1, -(-max(1, requested) // batch)) * batch


def save_prepared(scratch: Path, prepared: PreparedIngest, plan: CellPlan) -> None:
    """Write the plan, reserve the vectors file, then (last, atomically) the description: a job whose
    description exists is prepared."""
    scratch.mkdir(parents=True, exist_ok=True)
    np.save(scratch / PLAN, np.asarray(plan.positions, dtype=np.int32).reshape(-1, 2))
    with (scratch / VECTORS).open("wb") as fh:
        reserve(fh.fileno(), prepared.total * VECTOR_WIDTH * 4)
    tmp = scratch / (PREPARED + ".tmp")
    tmp.write_text(json.dumps(asdict(prepared)))
    os.replace(tmp, scratch / PREPARED)


def load_prepared(scratch: Path) -> PreparedIngest | None:
    """The job's prepared description, or None when it was not prepared (or its files are incomplete)."""
    path = scratch / PREPARED
    if not path.exists():
        return None
    prepared = PreparedIngest(**json.loads(path.read_text()))
    vectors = scratch / VECTORS
    if not (scratch / PLAN).exists() or not vectors.exists() or \
            vectors.stat().st_size != prepared.total * VECTOR_WIDTH * 4:
        return None
    return prepared


def load_plan(scratch: Path, prepared: PreparedIngest) -> CellPlan:
    """The job's plan of cells, as the preparing worker made it."""
    positions = np.load(scratch / PLAN)
    if positions.shape != (prepared.total, 2):
        raise VNPSError("the job's plan of cells does not match its description; ingest the region again")
    return CellPlan(prepared.grid(), [(int(r), int(c)) for r, c in positions])


def load_vectors(scratch: Path, prepared: PreparedIngest) -> np.ndarray:
    """Every cell's encoder vector (read-only mapped), once all chunks are done."""
    if prepared.total == 0:
        return np.zeros((0, VECTOR_WIDTH), np.float32)
    return np.memmap(scratch / VECTORS, dtype=np.float32, mode="r", shape=(prepared.total, VECTOR_WIDTH))


def work_chunks(
    stores: Stores, encoders: Encoders, scratch: Path, job_id: str, worker_id: str, beat_s: float, report: Report,
    first: Chunk | None = None,
) -> bool:
    """Encode chunks of one job here (`first`, then any still queued) until none is left to claim; True when
    this worker finished the job's last chunk (it now holds the job and publishes). LeaseLost when a chunk
    was reclaimed or the job ended meanwhile."""
    prepared = load_prepared(scratch)
    if prepared is None:
        raise VNPSError("this worker cannot see the job's prepared files: every worker must share VNPS_DATA_DIR")
    plan = load_plan(scratch, prepared)
    model = encoders.for_model(prepared.model_dir)
    chunk = first or stores.chunks.claim(worker_id, job_id)
    with CellWindows(prepared.raster) as crops, (scratch / VECTORS).open("r+b") as fh:
        while chunk is not None:
            if encode_chunk(stores, chunk, worker_id, plan, crops, model, fh, prepared.batch, beat_s, report):
                return True
            chunk = stores.chunks.claim(worker_id, job_id)
    return False


def encode_chunk(
    stores: Stores, chunk: Chunk, worker_id: str, plan: CellPlan, crops: CellWindows, model: Encoders,
    fh: BinaryIO, batch: int, beat_s: float, report: Report,
) -> bool:
    """Encode one chunk from where its last holder stopped, heartbeating at most every `beat_s` (and after its
    first batch); finish it. Reports the job's cells done after every batch. True when it was the job's last."""
    total = len(plan.positions)
    lo, hi = ENCODE_SPAN
    done = chunk.done - chunk.done % batch  # whole batches only (the last one of a reclaimed chunk is redone)
    last_beat: float | None = None
    others = 0  # cells of the job's other chunks, as of the last heartbeat
    for start in range(chunk.start + done, chunk.stop, batch):
        stop = encode_batch_into(fh, plan, crops, model, start, min(start + batch, chunk.stop))
        if last_beat is None or time.monotonic() - last_beat >= beat_s:
            others = stores.chunks.beat(chunk, worker_id, stop - chunk.start, ENCODE_SPAN) - (stop - chunk.start)
            last_beat = time.monotonic()
        cells = min(total, others + stop - chunk.start)
        report(lo + (hi - lo) * cells / total, f"encoded {cells}/{total} cells")
    last = stores.chunks.finish(chunk, worker_id)
    if last:
        report(hi, f"encoded {total}/{total} cells")
    return last
