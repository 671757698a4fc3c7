"""Where an idle server's memory goes: the RSS after each step of bringing the engine up on the sample region.

Ingests the bundled 2012 NAIP map into a temporary data directory in a child process (ingestion's own memory
stays there), then in this process: the runtime libraries, the app's modules, the stores, the real-time
encoder, the region context (printing the sizes of what it holds), 40 frames of the benchmark's circuit
streamed with telemetry, and the heap trim the server runs. Prints VmRSS (anonymous + file-backed) after each
step, MB. A measurement script, not a test.

Usage: python scripts/memory_steps.py [--frames 40]
"""

from __future__ import annotations

import argparse
import gc
import importlib
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RUNTIME = ("numpy", "cv2", "onnxruntime", "rasterio", "fastapi", "uvicorn", "pydantic_settings", "prometheus_client",
           "websockets", "sqlite_vec", "pysqlite3")  # what `scripts/bench_streams.py` counts as the floor
INGEST = """
import sys
from pathlib import Path
from app.config import Settings
from app.eval.streamload import SAMPLE_MAP
from app.services import open_services
with open_services(Settings(data_dir=Path(sys.argv[1]), auth=False), ort_threads=1) as s:
    print(s.ingest_here(SAMPLE_MAP, "sample", {})[0].id)
"""
FRAMES = """
import pickle, sys
from app.eval.streamload import sample_circuits
pickle.dump(sample_circuits(1, 10.0)[0][: int(sys.argv[2])], open(sys.argv[1], "wb"))
"""


def rss() -> str:
    """VmRSS, RssAnon and RssFile of this process, MB."""
    fields = {line.split(":")[0]: int(line.split()[1]) / 1024 for line in
              Path("/proc/self/status").read_text().splitlines() if line.startswith(("VmRSS", "RssAnon", "RssFile"))}
    return f"{fields['VmRSS']:.1f} MB (anonymous {fields['RssAnon']:.1f}, files {fields['RssFile']:.1f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=40)
    args = parser.parse_args()
    if not 1 <= args.frames <= 1000:
        raise SystemExit("--frames 1..1000")
    env = {"PYTHONPATH": str(REPO)}
    with tempfile.TemporaryDirectory(prefix="vnps-memory-") as tmp:
        data, frames_file = Path(tmp) / "data", Path(tmp) / "frames.pkl"
        region_id = subprocess.run([sys.executable, "-c", INGEST, str(data)], capture_output=True, text=True,
                                   check=True, cwd=REPO, env=env).stdout.split()[-1]
        subprocess.run([sys.executable, "-c", FRAMES, str(frames_file), str(args.frames)], check=True, cwd=REPO,
                       env=env)
        print(f"start: {rss()}")
        for name in RUNTIME:
            importlib.import_module(name)
        print(f"runtime libraries (the floor): {rss()}")
        import pickle

        import app.api.app  # noqa: F401
        import app.cli  # noqa: F401
        from app.config import Settings
        from app.localize.frame import Telemetry, decode_image
        from app.runtime import heap
        from app.services import open_services
        print(f"the app's modules: {rss()}")
        with open_services(Settings(data_dir=data, auth=False), ort_threads=1) as services:
            print(f"stores and services: {rss()}")
            services.engine.cache.encoders.realtime  # noqa: B018  # loaded on first use
            print(f"real-time encoder: {rss()}")
            ctx = services.engine.cache.get(region_id)
            field_mb = ctx.global_field.nbytes / 2**20 if ctx.global_field is not None else 0.0
            cells_mb = ctx.cells.vectors.nbytes / 2**20 if ctx.cells is not None else 0.0
            print(f"region context: {rss()}; holds the orientation field {field_mb:.1f} MB, cell vectors "
                  f"{cells_mb:.1f} MB, raster blocks {ctx.raster.cached_bytes / 2**20:.1f} MB")
            frames = pickle.loads(frames_file.read_bytes())
            session_id, session = services.engine.open_session(region_id)
            for i, (telemetry, jpeg) in enumerate(frames):
                session.process(decode_image(jpeg), Telemetry(telemetry["altitude_m"], telemetry["heading_deg"],
                                                              telemetry["hfov_deg"]), i * 0.1)
                if i in (0, len(frames) - 1):
                    gc.collect()
                    print(f"after frame {i + 1} ({session.state}): {rss()}")
            services.engine.close_session(session_id)
            if heap.trimmable():
                heap.trim()
                print(f"freed heap handed back (what the server does once idle for VNPS_HEAP_TRIM_S): {rss()}")


if __name__ == "__main__":
    main()
