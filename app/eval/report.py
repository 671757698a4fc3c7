"""The evaluation report: report.md (tables), report.json (every number, per-frame errors) and PNG plots."""

from __future__ import annotations

import json
import math
import os
import platform
import re
import socket
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from app.eval.evaluate import Scenario, map_for_baselines
from app.eval.integrity import integrity_table
from app.eval.plots import cdf_png, error_along_route_png, trajectory_png
from app.sim.recording import read_flight
from app.sim.simulate import describe_scaling

PAPER_TABLE1 = {"R1": (6.23, 9.58, 2.15), "R2": (7.14, 10.23, 2.94), "R3": (7.76, 12.67, 3.65)}
COLUMNS = ("RMSE m", "max m", "std m", "median m", "<=5 m", "<=10 m", "<=25 m", "fixed", "p50 ms", "p95 ms", "mem MB",
           "model MB", "center RMSE m", "misleading", "exceed 3u", "coverage")


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    return (f"{socket.gethostname()}: {cpu}, {os.cpu_count()} cores visible, Python {platform.python_version()}, "
            f"load average at the start {load} (other jobs share these cores: timings are upper bounds)")


def _f(v: Any, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}f}"


def _pct(v: Any) -> str:
    return "-" if v is None else f"{100 * v:.0f}%"


def row(rec: dict) -> list[str]:
    m = rec["metrics"]
    return [_f(m["rmse_m"]), _f(m["max_m"]), _f(m["std_m"]), _f(m["median_m"]), _pct(m["within_5m"]), _pct(m["within_10m"]),
            _pct(m["within_25m"]), f"{m['fixes']}/{m['frames']}", _f(m["p50_ms"], 1), _f(m["p95_ms"], 1),
            _f(rec["memory_mb"], 0), _f(rec["model_mb"], 2), _f((rec.get("center_metrics") or {}).get("rmse_m")),
            _pct1(m.get("misleading")), _pct1(m.get("exceed_3u")), _pct1(m.get("coverage"))]


def _pct1(v: Any) -> str:
    return "-" if v is None else f"{100 * v:.1f}%"


def telemetry_label(rec: dict) -> str:
    """"yes", "no", or "yes, no attitude" for a telemetry run that withheld the roll / pitch."""
    if not rec["telemetry"]:
        return "no"
    return "yes" if rec.get("attitude", True) else "yes, no attitude"


def tilt_table(records: list[dict]) -> list[str]:
    """Nadir against image-centre RMSE of our method on the flights whose truth has the camera's attitude."""
    recs = [r for r in records if r["method"] == "ours" and r.get("tilt_deg")]
    if not recs:
        return []
    out = ["## Nadir and image centre (ours)", "",
           "Errors of the fix's position against the truth's nadir (the point below the camera) and of the "
           "fix's image centre against the truth's image centre; a tilted camera puts the two apart.", "",
           "| scenario | flight | telemetry | tilt median / max deg | nadir RMSE m | center RMSE m | fixed |",
           "|---|---|---|---|---|---|---|"]
    for r in recs:
        m, c, t = r["metrics"], r.get("center_metrics") or {}, r["tilt_deg"]
        out.append(f"| {r['scenario']} | {r['flight']} | {telemetry_label(r)} | {_f(t['median'], 1)} / {_f(t['max'], 1)} "
                   f"| {_f(m['rmse_m'])} | {_f(c.get('rmse_m'))} | {_pct(m['fix_rate'])} |")
    return [*out, ""]


def summary(records: list[dict]) -> list[str]:
    """The main table (RMSE m / share of frames with a fix, per flight and method) and the ablation table."""
    methods = list(dict.fromkeys(r["method"] for r in records))
    keys = list(dict.fromkeys((r["scenario"], r["flight"], r["telemetry"]) for r in records))
    cell = {(r["scenario"], r["flight"], r["telemetry"], r["method"]): r for r in records}
    out = ["## Summary: RMSE (m) and share of frames with a fix", "",
           "| scenario | flight | telemetry | " + " | ".join(methods) + " |", "|---|---|---|" + "---|" * len(methods)]
    for sc, fl, tel in keys:
        vals = []
        for m in methods:
            r = cell.get((sc, fl, tel, m))
            vals.append("" if r is None else f"{_f(r['metrics']['rmse_m'], 1)} ({_pct(r['metrics']['fix_rate'])})")
        out.append(f"| {sc} | {fl} | {'yes' if tel else 'no'} | " + " | ".join(vals) + " |")
    out.append("")
    out += tilt_table(records)
    out += integrity_table(records)
    paper = [r for r in records if r["method"] == "ours" and r["flight"] in PAPER_TABLE1]
    if paper:
        out += ["## Against the paper's Table 1 (Mamba-VNPS: RMSE / max / std, m)", "",
                "| route | paper | scenario | telemetry | ours RMSE / max / std | ours median | <=10 m | fixed |",
                "|---|---|---|---|---|---|---|---|"]
        for r in paper:
            p, m = PAPER_TABLE1[r["flight"]], r["metrics"]
            out.append(f"| {r['flight']} | {p[0]} / {p[1]} / {p[2]} | {r['scenario']} | {'yes' if r['telemetry'] else 'no'} "
                       f"| {_f(m['rmse_m'])} / {_f(m['max_m'])} / {_f(m['std_m'])} | {_f(m['median_m'])} "
                       f"| {_pct(m['within_10m'])} | {_pct(m['fix_rate'])} |")
        out += ["", "The paper's numbers are on its own real Chengdu flights (map and frames from the same campaign); "
                "ours are simulated flights over other maps (see each scenario), so the comparison is of "
                "magnitude, not a reproduction.", ""]
    abl = [m for m in methods if m.startswith("ours -")]
    if abl:
        out += ["## Ablations (the paper's Tables 2-4: each switch of the matcher off), RMSE m / <=10 m", "",
                "| scenario | flight | telemetry | ours | " + " | ".join(abl) + " |",
                "|---|---|---|---|" + "---|" * len(abl)]
        for sc, fl, tel in keys:
            if (sc, fl, tel, abl[0]) not in cell:
                continue
            vals = []
            for m in ["ours", *abl]:
                r = cell.get((sc, fl, tel, m))
                vals.append("" if r is None else f"{_f(r['metrics']['rmse_m'], 1)} / {_pct(r['metrics']['within_10m'])}")
            out.append(f"| {sc} | {fl} | {'yes' if tel else 'no'} | " + " | ".join(vals) + " |")
        out += ["", "Paper (Route 3): full 7.76 m; without sparse matching up to 9.13 m; without the similarity "
                "matrix or the sliding window 'significant increases' (Table 4).", ""]
    return out


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_").lower()


def write_report(out: Path, records: list[dict], scenarios: list[Scenario], header: dict[str, Any],
                 plots: bool = True) -> dict[str, Any]:
    """Write report.md / report.json / PNGs into `out`; returns the JSON document."""
    out.mkdir(parents=True, exist_ok=True)
    doc = {"header": header, "paper_table1": PAPER_TABLE1, "records": records}
    (out / "report.json").write_text(json.dumps(doc, indent=1))
    lines = [f"# VNPS accuracy benchmark{' (quick mode)' if header.get('quick') else ''}", "",
             f"- command: `{header['command']}`", f"- date: {header['date']}", f"- machine: {header['machine']}",
             f"- models: {header['models']}", f"- code: {header.get('code', '?')}",
             f"- runtime: {header.get('runtime_s', 0):.0f} s", "",
             "Errors are horizontal distances to the ground truth (the camera's nadir) over the frames with a "
             "fix; `center RMSE m` is that of the fix's image centre against the truth's (older flights: the "
             "truth point); the <=X m shares "
             "are over ALL frames (a frame without a fix counts as a miss). `fixed`: frames with a fix. Times "
             "are per frame (ours: server-side latency from frame received to fix sent; baselines: decode + "
             "step). Memory: ours = peak RSS (VmHWM) of the server process (its own process; "
             "region loaded, flights streamed; ingestion ran in another server); baselines = tracemalloc peak of "
             "the run (Python/numpy allocations; OpenCV-internal and torch buffers are not seen). Model: ours = "
             "real-time ONNX encoder file; baselines = what they keep (map descriptors / templates / weights + "
             "cell latents). Integrity (ours, which states each fix's `uncertainty_m`, its 95 % radius): "
             "`misleading` = share of all frames with a fix more than max(50 m, 3 x uncertainty_m) off; "
             "`exceed 3u` = share of the fixes more than 3 x uncertainty_m off; `coverage` = share of the fixes "
             "within uncertainty_m (0.95 when calibrated); `-` for the baselines, which state none.", ""]
    lines += summary(records)
    by_sc = {sc.name: sc for sc in scenarios}
    for sc_name in dict.fromkeys(r["scenario"] for r in records):
        sc = by_sc[sc_name]
        recs = [r for r in records if r["scenario"] == sc_name]
        reg = recs[0]["region"]
        lines += [f"## {sc_name}", "", sc.notes, "",
                  f"Region: {reg['cells']} cells, working GSD {reg['gsd_m']:g} m/px, cell {reg['cell_size_m']:g} m, "
                  f"ingested in {reg['ingest_s']:g} s.", ""]
        for fd in dict.fromkeys(r["flight_dir"] for r in recs):
            flight = read_flight(Path(fd))
            lines += [f"### {flight.name}", "", describe_scaling(flight) + ".", ""]
            if flight.name in PAPER_TABLE1:
                p = PAPER_TABLE1[flight.name]
                lines += [f"Paper Table 1, Mamba-VNPS on {flight.name}: RMSE {p[0]} m, max {p[1]} m, std {p[2]} m.", ""]
            lines += ["| method | telemetry | " + " | ".join(COLUMNS) + " |", "|---|---|" + "---|" * len(COLUMNS)]
            frecs = [r for r in recs if r["flight_dir"] == fd]
            for r in frecs:
                lines.append(f"| {r['method']} | {telemetry_label(r)} | " + " | ".join(row(r)) + " |")
            lines.append("")
            trained = {r["method"]: r["train_steps"] for r in frecs if "train_steps" in r}
            if trained:
                lines += ["Learned retrieval baselines, trained on this map: " + ", ".join(
                    f"{m} {n} steps" for m, n in trained.items()) + ".", ""]
            if plots:
                lines += _plots(out, sc, flight, fd, frecs)
    (out / "report.md").write_text("\n".join(lines) + "\n")
    return doc


def _plots(out: Path, sc: Scenario, flight: Any, fd: str, recs: list[dict]) -> list[str]:
    tel = [r for r in recs if r["telemetry"]] or recs
    if len(flight.frames) < 2:
        return []
    base = _slug(f"{sc.name}_{flight.name}")
    gsd = float(tel[0]["region"]["gsd_m"])
    map_rgb, transform = map_for_baselines(sc.map_tif, gsd)
    main = [r for r in tel if not r["method"].startswith("ours -")]  # ablations: in the tables and the CDF only
    tracks = {r["method"]: np.array([[np.nan if v is None else v for v in p] for p in r["xy"]], float) for r in main}
    errors = {r["method"]: np.array([np.nan if e is None else e for e in r["errors_m"]], float) for r in tel}
    label = "with telemetry" if tel[0]["telemetry"] else "without telemetry"
    trajectory_png(out / f"{base}_trajectory.png", map_rgb, transform, flight.truth_xy(), tracks)
    error_along_route_png(out / f"{base}_error.png", {k: v for k, v in errors.items() if k in tracks},
                          f"{sc.name} {flight.name}, {label}")
    cdf_png(out / f"{base}_cdf.png", errors, f"{sc.name} {flight.name}, {label}")
    return [f"![trajectory]({base}_trajectory.png)", "", f"![error along the route]({base}_error.png) "
            f"![error CDF]({base}_cdf.png)", ""]


def header_for(command: str, models: str, quick: bool) -> dict[str, Any]:
    return {"command": command, "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"), "machine": machine(),
            "models": models, "quick": quick}


def rerender(out: Path, plots: bool = True) -> None:
    """Rewrite report.md (and the plots) from an existing report.json, without re-running anything."""
    doc = json.loads((out / "report.json").read_text())
    records = doc["records"]
    scenarios: dict[str, Scenario] = {}
    for r in records:
        sc = scenarios.setdefault(r["scenario"], Scenario(r["scenario"], Path(r["map"]), tuple(r["altitude_m"]), [],
                                                          mode=r["mode"], notes=r["notes"]))
        if Path(r["flight_dir"]) not in sc.flights:
            sc.flights.append(Path(r["flight_dir"]))
    write_report(out, records, list(scenarios.values()), doc["header"], plots=plots)
