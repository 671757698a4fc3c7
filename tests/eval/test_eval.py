"""`vnps eval --quick`: the metrics against a hand-computed case, and the quick report's files and numbers."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli import main
from app.eval.metrics import compute_metrics


def test_metrics_match_a_hand_computed_case(tmp_path: Path) -> None:
    # five frames, one without a fix (NaN); errors 3, 4, -, 12, 0 m; times 10..50 ms
    m = compute_metrics([3.0, 4.0, math.nan, 12.0, 0.0], [10.0, 20.0, 30.0, 40.0, 50.0])
    assert (m.frames, m.fixes, m.fix_rate) == (5, 4, 0.8)
    assert m.rmse_m == pytest.approx(6.5, abs=1e-12)  # sqrt((9 + 16 + 144 + 0) / 4)
    assert m.max_m == 12.0
    assert m.mean_m == pytest.approx(4.75, abs=1e-12)
    assert m.std_m == pytest.approx(math.sqrt(169 / 4 - 4.75**2), abs=1e-12)  # population std: 4.4371
    assert m.median_m == pytest.approx(3.5, abs=1e-12)
    # shares are over ALL frames: the frame without a fix is a miss
    assert (m.within_5m, m.within_10m, m.within_25m) == (0.6, 0.6, 0.8)
    assert m.p50_ms == 30.0 and m.p95_ms == pytest.approx(48.0, abs=1e-12)
    empty = compute_metrics([math.nan, math.nan])
    assert empty.fixes == 0 and empty.fix_rate == 0.0 and math.isnan(empty.rmse_m) and empty.within_5m == 0.0

    # the quick run: real server, real ingestion, ours + NCC + VO over a NAIP crop
    out = tmp_path / "report"
    assert main(["eval", "--quick", "--out", str(out), "--cache", str(tmp_path / "cache")]) == 0
    for name in ("report.md", "report.json"):
        assert (out / name).stat().st_size > 0
    pngs = sorted(out.glob("*.png"))
    assert {p.name.rsplit("_", 1)[1] for p in pngs} == {"trajectory.png", "error.png", "cdf.png"}
    assert all(cv2.imread(str(p)) is not None for p in pngs)
    doc = json.loads((out / "report.json").read_text())
    assert doc["header"]["quick"] is True and doc["header"]["command"].startswith("vnps eval --quick")
    records = {r["method"]: r for r in doc["records"]}
    assert set(records) == {"ours", "ncc", "vo"}
    md = (out / "report.md").read_text()
    for method, r in records.items():
        errors = np.array([np.nan if e is None else e for e in r["errors_m"]], float)
        again = compute_metrics(errors).to_dict()
        for key in ("frames", "fixes", "rmse_m", "max_m", "std_m", "within_5m", "within_10m", "within_25m"):
            assert r["metrics"][key] == pytest.approx(again[key], abs=0.01), (method, key)  # errors stored at 1 cm
        ok = [e for e in r["errors_m"] if e is not None]
        if ok:
            rmse = math.sqrt(sum(e * e for e in ok) / len(ok))
            assert r["metrics"]["rmse_m"] == pytest.approx(rmse, abs=0.01)
            assert f"| {method} | yes | {r['metrics']['rmse_m']:.2f} | {r['metrics']['max_m']:.2f} |" in md
        assert r["metrics"]["frames"] == len(r["xy"]) == 40
    assert records["vo"]["metrics"]["fixes"] == 40  # dead reckoning answers every frame
    # the service tracks most of this short cross-year flight within 25 m
    assert records["ours"]["metrics"]["within_25m"] >= 0.5
