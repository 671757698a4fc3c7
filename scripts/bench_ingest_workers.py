"""Ingestion throughput with 1 and with N `vnps worker` processes on the same region, in one run: each pass
starts the workers on a fresh data directory (its SQLite file shared by the workers), queues one ingestion of
the map and times it from the moment a worker claims it. Reports cells/s of the encoding stage (from the split
into chunks to the last chunk's finish, read from the chunk rows) and of the whole job, and the ratio N : 1 of
both. A measurement script, not a test.

Usage: python scripts/bench_ingest_workers.py [--map MAP.tif] [--workers 2] [--chunk-cells 256]
           [--cell-size-m 320 --stride-m 160] [--ort-threads 1]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from app.config import Settings  # noqa: E402
from app.processes import stop_process  # noqa: E402
from app.services import open_services  # noqa: E402

MAP = REPO / "data" / "naip" / "m_4709963_se_14_1_20120731.tif"
TIMEOUT_S = 3600.0  # one pass at most


@dataclass(frozen=True)
class Pass:
    """What one pass measured."""

    workers: int
    cells: int
    encode_s: float  # progress 0.1 -> 0.9: the chunks
    total_s: float  # claimed -> succeeded
    prepare_s: float  # claimed -> encoding (working raster, grid, map features: one worker)
    finish_s: float  # encoding done -> succeeded (PCA, writing the cells, publishing: one worker)
    chunk_workers: int  # distinct workers that finished chunks

    @property
    def encode_rate(self) -> float:
        return self.cells / self.encode_s

    @property
    def total_rate(self) -> float:
        return self.cells / self.total_s


def worker_env(data_dir: Path, args: argparse.Namespace) -> dict[str, str]:
    """The environment of a benchmark worker."""
    env = os.environ | {"PYTHONPATH": str(REPO), "VNPS_DATA_DIR": str(data_dir), "VNPS_ORT_THREADS": str(args.ort_threads),
                        "VNPS_INGEST_CHUNK_CELLS": str(args.chunk_cells), "VNPS_WORKER_POLL_S": "0.1",
                        "VNPS_JOB_HEARTBEAT_S": "0.5"}
    if args.model_dir:
        env["VNPS_MODEL_DIR"] = str(args.model_dir)
    return env


def one_pass(n_workers: int, args: argparse.Namespace, root: Path) -> Pass:
    """Ingest the map once with `n_workers` worker processes on a fresh data directory."""
    data_dir = root / f"data-{n_workers}"
    data_dir.mkdir()
    settings = Settings(data_dir=data_dir, auth=False,
                        **({"model_dir": args.model_dir} if args.model_dir else {}))
    with ExitStack() as stack:
        stores = stack.enter_context(open_services(settings)).stores
        env = worker_env(data_dir, args)
        procs = []
        for i in range(n_workers):
            log = stack.enter_context((root / f"worker-{n_workers}-{i}.log").open("wb"))
            proc = subprocess.Popen([sys.executable, "-m", "app.cli", "worker"], cwd=REPO, env=env, stdout=log,
                                    stderr=subprocess.STDOUT)
            procs.append(proc)
            stack.callback(stop_process, proc)
        time.sleep(3.0)  # let them import onnxruntime and start polling
        params: dict[str, object] = {"source": str(args.map.resolve()), "keep_source": True}
        if args.cell_size_m:
            params |= {"cell_size_m": args.cell_size_m, "stride_m": args.stride_m or args.cell_size_m / 2}
        region = stores.regions.create_region(f"bench-{n_workers}", {})
        job = stores.jobs.enqueue_generation("ingest", region.id, params)
        claimed = encode_from = None
        deadline = time.monotonic() + TIMEOUT_S
        while (job := stores.jobs.get_job(job.id)).state in ("queued", "running"):
            now = time.time()  # wall clock: compared with the chunks' heartbeat times
            if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
                raise SystemExit(f"pass with {n_workers} worker(s) did not finish: {job}")
            if claimed is None and job.state == "running":
                claimed = now
            if encode_from is None and stores.chunks.chunks(job.id):  # split: the chunks are being claimed
                encode_from = now
            time.sleep(0.05)
        end = time.time()
        if job.state != "succeeded":
            raise SystemExit(f"pass with {n_workers} worker(s) failed: {job.error}")
        cells = stores.regions.get_region(region.id).cells
        chunks = stores.chunks.chunks(job.id)
        holders = {c.worker_id for c in chunks}
        encode_to = max(c.heartbeat_at or end for c in chunks)  # the last chunk's finish
    assert claimed is not None and encode_from is not None
    encode_end = encode_to
    return Pass(n_workers, cells, encode_end - encode_from, end - claimed, encode_from - claimed, end - encode_end,
                len(holders))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--map", type=Path, default=MAP)
    parser.add_argument("--workers", type=int, default=2, help="workers of the second pass (the first has one)")
    parser.add_argument("--chunk-cells", type=int, default=256)
    parser.add_argument("--cell-size-m", type=float, default=None, help="default: the layout rule's")
    parser.add_argument("--stride-m", type=float, default=None)
    parser.add_argument("--ort-threads", type=int, default=1, help="onnxruntime threads per worker")
    parser.add_argument("--model-dir", type=Path, default=None)
    args = parser.parse_args()
    print(f"cpus: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        passes = [one_pass(n, args, Path(tmp)) for n in (1, args.workers)]
    print("workers | cells | workers on chunks | prepare s | encoding s | encoding cells/s | finish s | job s |"
          " job cells/s")
    for p in passes:
        print(f"{p.workers} | {p.cells} | {p.chunk_workers} | {p.prepare_s:.1f} | {p.encode_s:.1f} | "
              f"{p.encode_rate:.1f} | {p.finish_s:.1f} | {p.total_s:.1f} | {p.total_rate:.1f}")
    one, many = passes
    assert one.cells == many.cells, "the passes planned different cells"
    print(f"ratio {many.workers}:1  encoding {many.encode_rate / one.encode_rate:.2f}x, whole job "
          f"{many.total_rate / one.total_rate:.2f}x (load average now {os.getloadavg()[0]:.2f})")


if __name__ == "__main__":
    main()
