"""Benchmark the shipped encoders with onnxruntime on this machine.

Prints the real-time encoder latency (p50/p95 per frame, batch 1, one thread) at the manifest input
size, the baseline encoder throughput (cells/s, batch 32, two threads) and the ratio between them.

usage: python scripts/bench_encoders.py [--models app/assets/models] [--frames 200] [--batches 10]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort

DEFAULT_MODELS = Path(__file__).resolve().parents[1] / "app" / "assets" / "models"


def session(path: Path, threads: int) -> ort.InferenceSession:
    """A CPU session with a fixed number of intra-op threads."""
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def main() -> None:
    """Run the benchmark and print the figures."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", type=Path, default=DEFAULT_MODELS)
    ap.add_argument("--frames", type=int, default=200, help="timed real-time frames")
    ap.add_argument("--batches", type=int, default=10, help="timed baseline batches of 32")
    ap.add_argument("--encoder", default="realtime", help="real-time encoder key (e.g. realtime_int8)")
    args = ap.parse_args()
    manifest = json.loads((args.models / "manifest.json").read_text())
    rng = np.random.default_rng(0)

    rt = manifest["encoders"][args.encoder]
    s = rt["input_size"]
    sess = session(args.models / rt["file"], threads=1)
    frame = rng.normal(size=(1, 3, s, s)).astype(np.float32)
    for _ in range(20):
        sess.run(None, {"image": frame})
    times, cpu = [], []
    for _ in range(args.frames):
        t, c = time.perf_counter(), time.process_time()
        sess.run(None, {"image": frame})
        times.append((time.perf_counter() - t) * 1000)
        cpu.append((time.process_time() - c) * 1000)
    p50, p95 = np.percentile(times, [50, 95])
    cpu50 = float(np.percentile(cpu, 50))

    base = manifest["encoders"]["baseline"]
    sb = base["input_size"]
    sess_b = session(args.models / base["file"], threads=2)
    cells = rng.normal(size=(32, 3, sb, sb)).astype(np.float32)
    for _ in range(2):
        sess_b.run(None, {"image": cells})
    t, c = time.perf_counter(), time.process_time()
    for _ in range(args.batches):
        sess_b.run(None, {"image": cells})
    cells_per_s = 32 * args.batches / (time.perf_counter() - t)
    cpu_per_cell = (time.process_time() - c) * 1000 / (32 * args.batches)

    fps_1thread = 1000.0 / p50
    print(f"models: {args.models} (version {manifest['version']})")
    print(f"{args.encoder}: {rt['file']} {rt['size_bytes'] / 1e6:.2f} MB, input {s}x{s}, 1 thread, batch 1: "
          f"p50 {p50:.2f} ms, p95 {p95:.2f} ms per frame ({fps_1thread:.0f} frames/s); CPU time p50 {cpu50:.2f} ms")
    print(f"baseline: {base['file']} {base['size_bytes'] / 1e6:.2f} MB, input {sb}x{sb}, 2 threads, batch 32: "
          f"{cells_per_s:.0f} cells/s ({1000.0 / cells_per_s:.2f} ms per cell); CPU time {cpu_per_cell:.2f} ms per cell")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (wall-clock figures assume an idle machine)")
    print(f"ratio: real-time frames/s (1 thread) / baseline cells/s (2 threads, batch 32) = "
          f"{fps_1thread / cells_per_s:.2f}")


if __name__ == "__main__":
    main()
