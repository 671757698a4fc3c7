"""The real service for evaluation: an in-process uvicorn server, region ingestion, stream and one-shot clients."""

from __future__ import annotations

import asyncio
import math
import os
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import httpx

from app.client import JSON, Client
from app.client.http import OneShotFields
from app.config import Settings
from app.processes import stop_process
from app.sim.recording import Flight
from app.sim.replay import ATTITUDE, fix_center_lonlat, stream_flight


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def snapshot_code(out: Path) -> tuple[Path, str]:
    """Copy the service code (app/, workers/, migrations/) to `out` so every server of one eval run runs the
    same code while colleagues keep committing; returns the copy and a `git describe`-like label."""
    from app.config import REPO_DIR

    def git(*args: str) -> str:
        try:
            return subprocess.run(["git", *args], cwd=REPO_DIR, capture_output=True, text=True, timeout=20).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    shutil.rmtree(out, ignore_errors=True)
    for name in ("app", "workers", "migrations"):
        shutil.copytree(REPO_DIR / name, out / name, ignore=shutil.ignore_patterns("__pycache__", "assets"))
    head = git("rev-parse", "--short", "HEAD") or "unknown"
    dirty = git("status", "--porcelain", "--untracked-files=no", "--", "app", "workers", "migrations")
    return out, f"{head}{' + uncommitted changes' if dirty else ''}"


@dataclass
class StreamResult:
    """Per-frame answers of one method on one flight (x/y NaN where there is no fix)."""

    xy: list[tuple[float, float]] = field(default_factory=list)
    ms: list[float] = field(default_factory=list)
    states: list[str] = field(default_factory=list)
    confidence: list[float] = field(default_factory=list)
    uncertainty_m: list[float | None] = field(default_factory=list)  # the fix's 95 % radius (None: no position)
    speed_accuracy_mps: list[float | None] = field(default_factory=list)  # 1-sigma of its velocity (None: unknown)
    center: list[tuple[float, float]] = field(default_factory=list)  # (lon, lat) of the fix's image centre
    sources: list[str | None] = field(default_factory=list)  # what the claimed position rests on (see fix_source)


def fix_source(fix: dict) -> str:
    """What a tracked stream fix rests on: this frame's match ("keypoints" or "orientation", the registration
    that placed it) when the filter accepted it, else "coasting" (the filter's prediction alone)."""
    if not fix.get("accepted"):
        return "coasting"
    return str(fix.get("method") or "orientation")


class Service:
    """The service in a subprocess (`python -m app.eval.server`), talked to over HTTP/WebSocket.

    `preset` names the engine configuration the server runs (`app.localize.config.PRESETS`: "ours" or an
    ablation); the database in `data_dir` persists across servers, so a region ingested once is reused by
    the next server (ablations restart the server, not ingestion).
    """

    def __init__(self, data_dir: Path, model_dir: Path, preset: str = "ours",
                 ort_threads: int = 1, code_dir: Path | None = None) -> None:
        self.settings = Settings(data_dir=data_dir, model_dir=model_dir, auth=False, host="127.0.0.1",
                                 port=free_port(), run_worker=True, ort_threads=ort_threads, session_idle_s=600)
        self.preset = preset
        self.code_dir = code_dir  # a snapshot of the service code (see snapshot_code); None: this checkout
        self.base = f"http://127.0.0.1:{self.settings.port}"
        self.proc: subprocess.Popen | None = None

    def __enter__(self) -> Service:
        env = {**os.environ, "VNPS_DATA_DIR": str(self.settings.data_dir), "VNPS_MODEL_DIR": str(self.settings.model_dir),
               "VNPS_AUTH": "false", "VNPS_HOST": "127.0.0.1", "VNPS_PORT": str(self.settings.port),
               "VNPS_ORT_THREADS": str(self.settings.ort_threads), "VNPS_SESSION_IDLE_S": "600",
               "VNPS_EVAL_PRESET": self.preset}
        if self.code_dir is not None:
            env["PYTHONPATH"] = str(self.code_dir)
        self.proc = subprocess.Popen([sys.executable, "-m", "app.eval.server"], env=env,
                                     cwd=str(self.code_dir) if self.code_dir else None)
        self.client = Client(self.base, timeout=600)
        deadline = time.monotonic() + 120
        while True:
            try:
                self.client.regions()
                return self
            except httpx.TransportError:
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("the evaluation server did not start") from None
                time.sleep(0.2)

    def __exit__(self, *exc: object) -> None:
        self.client.close()
        if self.proc is not None:
            stop_process(self.proc)

    def memory_mb(self) -> tuple[float, float]:
        """(current RSS, peak RSS) of the server process in MiB."""
        vals = {"VmRSS": math.nan, "VmHWM": math.nan}
        if self.proc is not None:
            for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
                key = line.split(":")[0]
                if key in vals:
                    vals[key] = int(line.split()[1]) / 1024
        return vals["VmRSS"], vals["VmHWM"]

    def ingest(self, tif: Path, name: str, altitude_m: tuple[float, float], timeout_s: float = 3600) -> JSON:
        """Upload a GeoTIFF through POST /v1/regions and wait for its ingestion job (reused when present)."""
        if (region := self.client.find_region(name)) is not None:
            return region
        return self.client.add_region(tif, name, timeout_s=timeout_s, altitude_m_min=altitude_m[0],
                                      altitude_m_max=altitude_m[1])

    def stream(self, region_id: str, flight: Flight, telemetry: bool, attitude: bool = True,
               declared: dict[str, float] | None = None) -> tuple[StreamResult, list[dict]]:
        """Stream every frame over /v1/stream, one at a time (wait for each fix); raw fixes too. `attitude`
        False withholds the flight's roll / pitch telemetry (altitude and heading still go with `telemetry`)."""
        return asyncio.run(self._stream(region_id, flight, telemetry, attitude, declared))

    async def _stream(self, region_id: str, flight: Flight, telemetry: bool, attitude: bool,
                      declared: dict[str, float] | None) -> tuple[StreamResult, list[dict]]:
        raw = await stream_flight(self.base, region_id, flight, telemetry, attitude=attitude, declared=declared)
        out = StreamResult()
        nan = (float("nan"), float("nan"))
        for fix in raw:
            ok = fix.get("type") == "fix" and fix.get("status") == "tracking" and fix.get("lat") is not None
            out.xy.append((fix["lon"], fix["lat"]) if ok else nan)
            out.center.append((fix_center_lonlat(fix) or nan) if ok else nan)
            out.ms.append(float(fix.get("latency_ms", float("nan"))))
            out.states.append(str(fix.get("status", fix.get("type", "?"))))
            out.confidence.append(float(fix.get("confidence") or 0.0))
            out.uncertainty_m.append(fix.get("uncertainty_m") if ok else None)
            out.speed_accuracy_mps.append(fix.get("speed_accuracy_mps") if ok else None)
            out.sources.append(fix_source(fix) if ok else None)
        return out, [{k: v for k, v in f.items() if k != "candidates"} for f in raw]

    def localize(self, region_id: str, jpeg: bytes, telemetry: dict[str, float | None]) -> tuple[dict, float]:
        """One-shot POST /v1/localize; returns the fix and the round-trip milliseconds. Roll and pitch in
        `telemetry` go along as the form's `roll_deg` / `pitch_deg`."""
        extra = cast(OneShotFields, {k: v for k in (*ATTITUDE, "tilt_sigma_deg") if (v := telemetry.get(k)) is not None})
        t0 = time.perf_counter()
        fix = self.client.localize(region_id, jpeg, telemetry.get("altitude_m"), telemetry.get("heading_deg"),
                                   telemetry.get("hfov_deg"), **extra)
        return fix, (time.perf_counter() - t0) * 1e3
