"""`vnps eval`: stream flights through the real service and through each baseline; collect the metrics.

Each scenario is a map GeoTIFF (ingested through POST /v1/regions) plus flights (flight.json dirs).
Streaming scenarios send every frame over /v1/stream and wait for its fix; one-shot scenarios post each
frame to /v1/localize. "ours" counts a frame as fixed when the stream reports status "tracking" (what a
ground station would use); one-shot counts a fix when its status is "ok" (an "ambiguous" one is a position the
service does not vouch for).

Errors are against the truth's x/y, the camera's nadir. Beside them each record has the image-centre
error: the fix's `image_center` (its position when it has none: a fix that treats the frame as nadir)
against the truth's `image_center` (the truth x/y in older flight files, whose truth is the image centre).
Baselines give one point per frame, which is both.
"""

from __future__ import annotations

import math
import time
import tracemalloc
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import rasterio
from affine import Affine
from tqdm import tqdm

from app.baselines import get_baseline
from app.eval.metrics import compute_metrics, errors_m
from app.eval.service import Service
from app.geo.attitude import tilt_deg
from app.localize.config import PRESETS
from app.localize.frame import decode_image
from app.sim.recording import Flight, from_lonlat, read_flight
from app.sim.replay import fix_center_lonlat, frame_telemetry


@dataclass
class Scenario:
    """A map and the flights over it."""

    name: str
    map_tif: Path
    altitude_m: tuple[float, float]  # the region's expected altitude range (ingestion layout)
    flights: list[Path]
    mode: str = "stream"  # or "oneshot"
    telemetry: tuple[bool, ...] = (True, False)
    methods: tuple[str, ...] = ("ours", "ncc", "sift", "vo")
    notes: str = ""
    attitude: bool = True  # telemetry runs send the flights' roll / pitch too (False: altitude + heading only)
    region: str = ""  # the region's name (scenarios over one map can share it); "" = eval-<name>
    tilt_sigma_deg: float | None = None  # what the station declares of its camera's tilt (None: the service default)


@dataclass
class MethodRun:
    """One method on one flight: per-frame estimates in the flight CRS and times."""

    method: str
    xy: np.ndarray
    ms: list[float]
    memory_mb: float
    model_mb: float
    extra: dict[str, Any] = field(default_factory=dict)
    center_xy: np.ndarray | None = None  # per-frame image centres in the flight CRS (None: the same as xy)


def map_for_baselines(tif: Path, gsd_m: float) -> tuple[np.ndarray, Affine]:
    """The map's RGB resampled to `gsd_m` (the region's working GSD) and its transform."""
    with rasterio.open(tif) as ds:
        rgb = ds.read([1, 2, 3] if ds.count >= 3 else [1, 1, 1]).transpose(1, 2, 0)
        t = ds.transform
    f = abs(t.a) / gsd_m
    if abs(f - 1.0) > 1e-3:
        rgb = cv2.resize(np.ascontiguousarray(rgb), None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
        t = t * Affine.scale(1 / f)
    return np.ascontiguousarray(rgb), t


def _model_mb(model_dir: Path) -> float:
    p = model_dir / "realtime.onnx"
    files = [p] if p.exists() else list(model_dir.glob("*realtime*.onnx"))
    return sum(f.stat().st_size for f in files) / 2**20


def run_ours(svc: Service, region: dict, flight: Flight, telemetry: bool, method: str, mode: str,
             attitude: bool = True, tilt_sigma_deg: float | None = None) -> MethodRun:
    """The service (as shipped, or the ablation its server runs) on one flight; `tilt_sigma_deg` goes with
    every frame when given."""
    nan = (math.nan, math.nan)
    declared: dict[str, float] = {"tilt_sigma_deg": tilt_sigma_deg} if tilt_sigma_deg is not None else {}
    if mode == "oneshot":
        lonlat, center, ms = [], [], []
        uncertainty: list[float | None] = []
        sources: list[str | None] = []
        for f in flight:
            sent: dict[str, float | None] = {**frame_telemetry(f, telemetry, attitude), **declared}
            fix, t = svc.localize(region["id"], flight.jpeg(f), sent)
            ok = fix["status"] == "ok" and fix["lat"] is not None  # what the service vouches for
            lonlat.append((fix["lon"], fix["lat"]) if ok else nan)
            center.append((fix_center_lonlat(fix) or nan) if ok else nan)
            uncertainty.append(fix.get("uncertainty_m") if ok else None)
            sources.append(str(fix.get("method") or "orientation") if ok else None)
            ms.append(t)
        extra: dict[str, Any] = {"uncertainty_m": uncertainty, "sources": sources}
    else:
        res, _ = svc.stream(region["id"], flight, telemetry, attitude, declared)
        lonlat, center, ms = res.xy, res.center, res.ms
        extra = {"states": res.states, "uncertainty_m": res.uncertainty_m, "speed_accuracy_mps": res.speed_accuracy_mps,
                 "sources": res.sources}
    xy = _to_crs(flight.crs, lonlat)
    return MethodRun(method, xy, ms, math.nan, _model_mb(svc.settings.model_dir), extra, _to_crs(flight.crs, center))


def _to_crs(crs: str, lonlat: list[tuple[float, float]]) -> np.ndarray:
    arr = np.array(lonlat, float).reshape(-1, 2)
    out = np.full_like(arr, np.nan)
    ok = np.isfinite(arr).all(1)
    if ok.any():
        x, y = from_lonlat(crs, list(arr[ok, 0]), list(arr[ok, 1]))
        out[ok] = np.stack([x, y], 1)
    return out


def run_baseline(name: str, map_rgb: np.ndarray, transform: Affine, flight: Flight, telemetry: bool,
                 mode: str, conf: dict[str, Any], attitude: bool = True) -> MethodRun:
    """One baseline on one flight; memory is its tracemalloc peak (numpy buffers included)."""
    cls = get_baseline(name)
    trains = getattr(cls, "trains", False)
    if trains:  # train outside tracemalloc (it would slow the timed training loop); torch memory is not traced anyway
        method = cls(map_rgb, transform, conf)
    tracemalloc.start()
    if not trains:
        method = cls(map_rgb, transform, conf)
    first = flight.frames[0]
    xy, ms = [], []
    for f in flight:
        if mode == "oneshot":
            method = cls(map_rgb, transform, conf)
        if f is first or mode == "oneshot":
            method.start(f.truth.get("x"), f.truth.get("y"), f.truth.get("heading_deg"))
        tel = frame_telemetry(f, telemetry, attitude)
        t0 = time.perf_counter()
        est = method.step(decode_image(flight.jpeg(f)), tel, f.t)
        ms.append((time.perf_counter() - t0) * 1e3)
        xy.append(est if est is not None else (math.nan, math.nan))
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    extra = {"train_steps": method.steps} if trains else {}
    return MethodRun(name, np.array(xy, float).reshape(-1, 2), ms, peak / 2**20, method.model_bytes / 2**20, extra)


def evaluate(scenarios: list[Scenario], data_dir: Path, model_dir: Path, progress: bool = True,
             code_dir: Path | None = None) -> list[dict]:
    """Run every scenario; returns one record per (scenario, flight, telemetry, method).

    Each "ours" variant gets its own server process (ablation switches are per server), so its memory is
    the server's peak RSS (VmHWM) over that scenario's flights; the region is ingested once, by a server
    of its own, and reused.
    """
    records: list[dict] = []
    for sc in scenarios:
        flights = {fd: read_flight(fd) for fd in sc.flights}
        ours = [m for m in sc.methods if m.startswith("ours") and (sc.mode == "stream" or m == "ours")]
        if unknown := [m for m in ours if m not in PRESETS]:
            raise ValueError(f"unknown method {unknown[0]!r}: the variants of ours are {', '.join(PRESETS)}")
        runs: dict[tuple[Path, bool, str], MethodRun] = {}
        region: dict | None = None
        ingest_s = 0.0
        jobs = [(fd, tel, m) for m in sc.methods for fd in sc.flights for tel in sc.telemetry
                if not m.startswith("ours") or m in ours]
        bar = tqdm(total=len(jobs), desc=f"eval {sc.name}", disable=not progress, unit="run")
        for m in [None, *ours]:  # None: a server that only ingests (its peak RSS is the worker's, not ours)
            with Service(data_dir, model_dir, m or "ours", code_dir=code_dir) as svc:
                t0 = time.perf_counter()
                region = svc.ingest(sc.map_tif, sc.region or f"eval-{sc.name}", sc.altitude_m)
                if m is None:
                    ingest_s = time.perf_counter() - t0
                    continue
                done = []
                for fd in sc.flights:
                    for tel in sc.telemetry:
                        bar.set_postfix_str(f"{flights[fd].name} {'tel' if tel else 'no-tel'} {m}")
                        runs[(fd, tel, m)] = run_ours(svc, region, flights[fd], tel, m, sc.mode, sc.attitude,
                                                              sc.tilt_sigma_deg)
                        done.append(runs[(fd, tel, m)])
                        bar.update()
                peak = svc.memory_mb()[1]
                for r in done:
                    r.memory_mb = peak
        assert region is not None
        map_rgb, transform = map_for_baselines(sc.map_tif, float(region["gsd_m"]))
        conf = {"altitude_m": sc.altitude_m}
        for m in sc.methods:
            if m.startswith("ours"):
                continue
            for fd in sc.flights:
                for tel in sc.telemetry:
                    bar.set_postfix_str(f"{flights[fd].name} {'tel' if tel else 'no-tel'} {m}")
                    runs[(fd, tel, m)] = run_baseline(m, map_rgb, transform, flights[fd], tel, sc.mode, conf,
                                                      sc.attitude)
                    bar.update()
        bar.close()
        for fd, tel, m in [(fd, tel, m) for fd in sc.flights for tel in sc.telemetry for m in sc.methods]:
            if (fd, tel, m) in runs:
                records.append(_record(sc, flights[fd], fd, tel, runs[(fd, tel, m)], region, ingest_s))
    return records


def _rounded_xy(xy: np.ndarray) -> list[list[float | None]]:
    return [[None, None] if not np.isfinite(p).all() else [round(float(p[0]), 2), round(float(p[1]), 2)] for p in xy]


def _rounded(errors: np.ndarray) -> list[float | None]:
    return [None if not math.isfinite(e) else round(float(e), 2) for e in errors]


def flight_tilt(flight: Flight) -> dict[str, float] | None:
    """Median and largest camera tilt (degrees) of the flight's truth; None when it has no attitude."""
    tilts = [tilt_deg(float(f.truth.get("roll_deg") or 0.0), float(f.truth.get("pitch_deg") or 0.0))
             for f in flight.frames if f.truth.get("roll_deg") is not None or f.truth.get("pitch_deg") is not None]
    if not tilts:
        return None
    return {"median": round(float(np.median(tilts)), 2), "max": round(float(max(tilts)), 2)}


def _record(sc: Scenario, flight: Flight, fd: Path, tel: bool, run: MethodRun, region: dict, ingest_s: float) -> dict:
    err = errors_m(flight.truth_xy(), run.xy)
    met = compute_metrics(err, run.ms, run.extra.get("uncertainty_m"))
    center_xy = run.xy if run.center_xy is None else run.center_xy
    center_err = errors_m(flight.image_center_xy(), center_xy)
    return {
        "scenario": sc.name, "map": str(sc.map_tif), "altitude_m": list(sc.altitude_m), "flight": flight.name,
        "flight_dir": str(fd), "telemetry": tel, "attitude": bool(tel and sc.attitude),
        "method": run.method, "mode": sc.mode, "metrics": met.to_dict(),
        "center_metrics": compute_metrics(center_err).to_dict(), "tilt_deg": flight_tilt(flight),
        "memory_mb": round(run.memory_mb, 1), "model_mb": round(run.model_mb, 2),
        "errors_m": _rounded(err), "center_errors_m": _rounded(center_err),
        "xy": _rounded_xy(run.xy), "center_xy": _rounded_xy(center_xy),
        "region": {"id": region["id"], "gsd_m": region["gsd_m"], "cell_size_m": region["cell_size_m"],
                   "cells": region["cells"], "ingest_s": round(ingest_s, 1)},
        "notes": sc.notes, **{k: v for k, v in run.extra.items()
                              if k in ("states", "train_steps", "uncertainty_m", "speed_accuracy_mps", "sources")},
    }
