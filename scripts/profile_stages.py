"""Where a stream's time goes: per-stage time per frame over recorded flights, by tracking phase.

Streams each flight (vnps-flight/1 directories, e.g. those `vnps eval --full` caches) through the engine in one
process, with its telemetry, and prints per scenario and phase the median and p95 of every stage the fix reports
in `timing_ms` (normalise, odometry, encode, match, and inside match: a relocalization's retrieve / verify /
refine / metric, a tracked frame's keypoint features / metric fit / dense register; the rest of match is the
filter and the bookkeeping), beside what the server adds around it: decoding the JPEG and serialising the fix
(FixPublic JSON); then each stage's time summed over the phase's frames, per frame (where the mean goes).
CPU time per frame is process CPU seconds over frames (one onnxruntime thread). A measurement script, not a test.

Usage: python scripts/profile_stages.py [NAME=MAP.tif,FLIGHT_DIR,ALT_MIN,ALT_MAX ...] [--no-telemetry]
Without arguments: the NAIP R1 and Turku R1 flights of the eval cache (~/.cache/vnps-eval), if it has them.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from app.api.schemas import FixPublic
from app.config import Settings
from app.eval.scenarios import NAIP_MAP
from app.localize.frame import Telemetry, decode_image
from app.services import open_services
from app.sim.recording import FlightFrame, read_flight
from app.sim.replay import frame_telemetry

AROUND = ("decode", "serialise")  # what the server does around the engine, timed here
ORDER = ("decode", "normalise", "odometry", "encode", "retrieve", "verify", "refine", "features", "metric", "register",
         "match", "serialise")


def sent_telemetry(f: FlightFrame, telemetry_on: bool) -> Telemetry:
    """The telemetry a station streaming this recorded frame sends (`frame_telemetry`), as the engine takes it."""
    sent = frame_telemetry(f, telemetry_on)
    return Telemetry(sent.get("altitude_m"), sent.get("heading_deg"), sent.get("hfov_deg"),
                     roll_deg=sent.get("roll_deg"), pitch_deg=sent.get("pitch_deg"))


@dataclass(frozen=True)
class Spec:
    """One flight over its map."""

    name: str
    map_tif: Path
    flight: Path
    altitudes: tuple[float, float]


@dataclass
class Phase:
    """Per-stage wall milliseconds and CPU milliseconds of the frames of one phase."""

    stages: dict[str, list[float]] = field(default_factory=dict)
    cpu_ms: list[float] = field(default_factory=list)

    def add(self, timing: dict[str, float], cpu_ms: float) -> None:
        for key, ms in timing.items():
            self.stages.setdefault(key, []).append(float(ms))
        self.cpu_ms.append(cpu_ms)


def parse_spec(text: str) -> Spec:
    """NAME=MAP.tif,FLIGHT_DIR,ALT_MIN,ALT_MAX."""
    name, _, rest = text.partition("=")
    parts = rest.split(",")
    if not name or len(parts) != 4:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=MAP.tif,FLIGHT_DIR,ALT_MIN,ALT_MAX")
    return Spec(name, Path(parts[0]), Path(parts[1]), (float(parts[2]), float(parts[3])))


def default_specs(data: Path, cache: Path) -> list[Spec]:
    """The eval cache's NAIP R1 and Turku R1 flights, where present."""
    specs = [Spec("naip R1", data / "naip_multitemporal_nd" / NAIP_MAP, cache / "naip" / "flight_R1", (346.0, 693.0)),
             Spec("turku R1", cache / "turku" / "turku_mosaic.tif", cache / "turku" / "flight_R1", (60.0, 120.0))]
    return [s for s in specs if s.map_tif.exists() and (s.flight / "flight.json").exists()]


def profile(spec: Spec, telemetry_on: bool) -> dict[str, Phase]:
    """Stream one flight through a fresh engine over its map; per phase, the stages of every frame."""
    phases: dict[str, Phase] = {}
    with tempfile.TemporaryDirectory() as tmp, open_services(Settings(data_dir=Path(tmp), auth=False),
                                                             ort_threads=1) as services:
        region, _ = services.ingest_here(spec.map_tif, spec.name,
                                         {"altitude_m_min": spec.altitudes[0], "altitude_m_max": spec.altitudes[1]})
        engine = services.engine
        flight = read_flight(spec.flight)
        session_id, session = engine.open_session(region.id)
        try:
            for f in flight.frames:
                telemetry = sent_telemetry(f, telemetry_on)
                phase = session.state
                c0, w0 = time.process_time(), time.perf_counter()
                rgb = decode_image(flight.jpeg(f))
                w1 = time.perf_counter()
                result = session.process(rgb, telemetry, f.t)
                w2 = time.perf_counter()
                FixPublic.of(result.fix).model_dump_json()
                w3 = time.perf_counter()
                timing = {**result.fix.timing_ms, "decode": (w1 - w0) * 1e3, "serialise": (w3 - w2) * 1e3}
                phases.setdefault(phase, Phase()).add(timing, (time.process_time() - c0) * 1e3)
        finally:
            engine.close_session(session_id)
    return phases


def table(name: str, phases: dict[str, Phase]) -> str:
    """Markdown: one row per phase, median / p95 ms of each stage, and CPU ms per frame."""
    keys = [k for k in ORDER if any(k in p.stages for p in phases.values())]
    lines = [f"| {name} | frames | CPU ms/frame | " + " | ".join(keys) + " | total |",
             "|---|---|---|" + "---|" * (len(keys) + 1)]
    for phase, p in phases.items():
        cells = []
        for k in [*keys, "total"]:
            v = p.stages.get(k)
            cells.append("-" if not v else f"{np.median(v):.1f} / {np.percentile(v, 95):.1f}")
        lines.append(f"| {phase} | {len(p.cpu_ms)} | {np.mean(p.cpu_ms):.1f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def means_table(name: str, phases: dict[str, Phase]) -> str:
    """Markdown: one row per phase, each stage's wall ms summed over the phase's frames, per frame (what the
    mean CPU is spent on: a stage that runs on few frames but long shows here, not in the median)."""
    keys = [k for k in ORDER if any(k in p.stages for p in phases.values())]
    lines = [f"| {name} (mean ms per frame) | frames | " + " | ".join(keys) + " | total |",
             "|---|---|" + "---|" * (len(keys) + 1)]
    for phase, p in phases.items():
        n = len(p.cpu_ms)
        cells = [f"{sum(p.stages.get(k, [])) / n:.2f}" for k in [*keys, "total"]]
        lines.append(f"| {phase} | {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("specs", nargs="*", type=parse_spec)
    parser.add_argument("--no-telemetry", action="store_true", help="send no altitude, heading or attitude")
    parser.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "data")
    parser.add_argument("--cache", type=Path, default=Path.home() / ".cache" / "vnps-eval")
    args = parser.parse_args()
    specs = args.specs or default_specs(args.data, args.cache)
    if not specs:
        raise SystemExit("no flights: give NAME=MAP.tif,FLIGHT_DIR,ALT_MIN,ALT_MAX or run `vnps eval --full` first")
    print("median / p95 wall ms per stage over the frames that ran it (match holds retrieve, verify, refine, features, "
          "metric and register; decode and serialise are the server's, around the engine)\n")
    for spec in specs:
        phases = profile(spec, not args.no_telemetry)
        print(table(spec.name, phases) + "\n\n" + means_table(spec.name, phases) + "\n", flush=True)


if __name__ == "__main__":
    main()
