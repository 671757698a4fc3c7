"""Which of our fixes an autopilot's GPS checks would accept, per evaluation data set, from a `vnps eval` report.

For every streamed frame of our method in REPORT.json (its per-frame `states`, `uncertainty_m`,
`speed_accuracy_mps` and `errors_m`), a *claimed* fix is one `vnps bridge` sends as a 3-D fix: the stream is
`tracking` and the 95 % radius `uncertainty_m` is within the bridge's gate (--max-uncertainty-m, 50 m). Each
claimed fix gets the values GPS_INPUT carries: eph = horiz_accuracy = uncertainty_m / 2.45 (1-sigma), hdop =
eph / 1 m, speed accuracy = the fix's speed_accuracy_mps (unknown: the gate fails). The table gives, per
scenario and telemetry setting, the share of frames claimed and, of the claimed fixes, the share passing:
ArduPilot GPS_HDOP_GOOD (default 140: hdop <= 1.4), PX4 EKF2_REQ_EPH (default 3 m: eph <= 3), PX4
EKF2_REQ_SACC (default 0.5 m/s), both PX4 gates at once, and the share whose true error lies within their
claimed 95 % radius (whether the accuracy an autopilot is told can be believed). EKF2_REQ_NSATS (6) always
passes (satellites_visible is the 255 sentinel); PX4's PDOP check cannot pass (vdop is unknown) and must be
turned off (EKF2_GPS_CHECK).

Usage: python scripts/autopilot_gates.py REPORT.json [--gate-m 50] [--format markdown|json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

SIGMA_95 = 2.4477
UERE_M = 1.0
HDOP_GOOD = 1.4  # ArduPilot GPS_HDOP_GOOD 140 (hdop x 100)
REQ_EPH_M = 3.0  # PX4 EKF2_REQ_EPH
REQ_SACC_MPS = 0.5  # PX4 EKF2_REQ_SACC


def _share(count: int, total: int) -> float:
    return count / total if total else math.nan


def gates(records: list[dict[str, Any]], gate_m: float) -> list[dict[str, Any]]:
    """One row per (scenario, telemetry): frames, claimed fixes and the share of them passing each gate."""
    groups: dict[tuple[str, bool], defaultdict[str, int]] = defaultdict(lambda: defaultdict(int))
    ephs: dict[tuple[str, bool], list[float]] = defaultdict(list)
    for r in records:
        if r.get("method") != "ours" or r.get("mode") != "stream":
            continue
        if "uncertainty_m" not in r:
            raise SystemExit(f"{r['scenario']} {r['flight']}: the report has no per-frame uncertainty_m "
                             "(made before `vnps eval` recorded it); run the evaluation again")
        key = (r["scenario"], bool(r["telemetry"]))
        g = groups[key]
        speed = r.get("speed_accuracy_mps") or [None] * len(r["states"])
        for state, radius, sacc, error in zip(r["states"], r["uncertainty_m"], speed, r["errors_m"], strict=True):
            g["frames"] += 1
            if state != "tracking" or radius is None or not 0 < radius <= gate_m:
                continue
            eph = radius / SIGMA_95
            g["claimed"] += 1
            ephs[key].append(eph)
            g["hdop"] += eph / UERE_M <= HDOP_GOOD
            g["req_eph"] += eph <= REQ_EPH_M
            g["req_sacc"] += sacc is not None and sacc <= REQ_SACC_MPS
            g["px4"] += eph <= REQ_EPH_M and sacc is not None and sacc <= REQ_SACC_MPS
            g["honest"] += error is not None and error <= radius
    rows = []
    for (scenario, telemetry), g in sorted(groups.items()):
        eph = sorted(ephs[(scenario, telemetry)])
        rows.append({
            "scenario": scenario, "telemetry": telemetry, "frames": g["frames"], "claimed": g["claimed"],
            "claimed_share": _share(g["claimed"], g["frames"]),
            "median_eph_m": eph[len(eph) // 2] if eph else math.nan,
            **{k: _share(g[k], g["claimed"]) for k in ("hdop", "req_eph", "req_sacc", "px4", "honest")},
        })
    return rows


def _pct(value: float) -> str:
    return "-" if math.isnan(value) else f"{100 * value:.0f}%"


def markdown(rows: list[dict[str, Any]]) -> str:
    """The rows as the README's table."""
    out = ["| data set | telemetry | claimed fixes (of frames) | median eph | ArduPilot hdop <= 1.4 | "
           "PX4 eph <= 3 m | PX4 sacc <= 0.5 m/s | PX4 both | error within claim |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        eph = "-" if math.isnan(r["median_eph_m"]) else f"{r['median_eph_m']:.1f} m"
        out.append(f"| {r['scenario']} | {'yes' if r['telemetry'] else 'no'} | {r['claimed']}/{r['frames']} "
                   f"({_pct(r['claimed_share'])}) | {eph} | {_pct(r['hdop'])} | {_pct(r['req_eph'])} | "
                   f"{_pct(r['req_sacc'])} | {_pct(r['px4'])} | {_pct(r['honest'])} |")
    return "\n".join(out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("report", type=Path)
    parser.add_argument("--gate-m", type=float, default=50.0, help="the bridge's --max-uncertainty-m (default 50)")
    parser.add_argument("--format", choices=["markdown", "json"], default="markdown")
    args = parser.parse_args()
    rows = gates(json.loads(args.report.read_text())["records"], args.gate_m)
    print(markdown(rows) if args.format == "markdown" else json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
