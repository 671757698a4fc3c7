"""Integrity pooled per data set: records of one data set pool their frames; each source has its coverage."""

from __future__ import annotations

import pytest

from app.eval.integrity import data_set, integrity_table, pools


def _record(scenario: str, errors: list[float | None], radii: list[float | None], sources: list[str | None],
            method: str = "ours") -> dict:
    return {"scenario": scenario, "mode": "stream", "method": method, "errors_m": errors, "uncertainty_m": radii,
            "sources": sources}


def test_records_pool_per_data_set_and_source() -> None:
    records = [
        _record("naip-cross-year", [1.0, 30.0, None], [2.0, 5.0, None], ["orientation", "coasting", None]),
        _record("naip-cross-year-notel", [200.0, 3.0], [10.0, 4.0], ["orientation", "keypoints"]),
        _record("turku-hires", [1.0], [2.0], ["keypoints"]),
        _record("naip-ablations", [999.0], [1.0], ["orientation"], method="ours -lock"),  # not the service as shipped
    ]
    table = pools(records)
    assert set(table) == {("NAIP", "stream"), ("Turku", "stream")}
    naip = table[("NAIP", "stream")]
    figures, fixes = naip.figures()
    assert naip.frames == 5 and fixes == 4
    assert figures["coverage"] == pytest.approx(2 / 4)  # 1 <= 2 and 3 <= 4; 30 > 5 and 200 > 10
    assert figures["exceed_3u"] == pytest.approx(2 / 4)
    assert figures["misleading"] == pytest.approx(1 / 5)  # only the 200 m one is beyond max(50 m, 3u)
    assert naip.figures("orientation")[0]["coverage"] == pytest.approx(1 / 2)
    assert naip.figures("coasting")[0]["coverage"] == 0.0 and naip.figures("coasting")[1] == 1
    rows = [line for line in integrity_table(records) if line.startswith("| NAIP")]
    assert rows == ["| NAIP | stream | 5 | 4 | 0.50 (small pool) | 0.500 | 0.200 | 0.00 (1) | 1.00 (1) | 0.50 (2) |"]


def test_a_scenario_names_its_data_set() -> None:
    assert [data_set(s) for s in ("naip-cross-year", "turku-tilt-noatt", "levir_cd_1024-test_5", "whu_cd_1024-000121",
                                  "odm-brighton-oneshot", "aero-vloc-oneshot")] == [
        "NAIP", "Turku", "LEVIR/WHU", "LEVIR/WHU", "ODM", "aero-vloc"]
