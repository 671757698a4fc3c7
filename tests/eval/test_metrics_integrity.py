"""The integrity columns: misleading, exceed_3u and coverage, from errors and stated uncertainties."""

from __future__ import annotations

import math

import pytest

from app.eval.metrics import compute_metrics


def test_integrity_counts_wrong_fixes_reported_as_good() -> None:
    errors = [1.0, 4.0, 60.0, 30.0, math.nan, 2.0, 100.0, 0.5]
    radius = [2.0, 2.0, 25.0, 5.0, None, None, 40.0, 1.0]
    m = compute_metrics(errors, None, radius)
    assert m.misleading == 0.0  # none beyond max(50, 3 x its radius): 60 < 75, 100 < 120, 30 < 50
    assert m.exceed_3u == pytest.approx(2 / 7)  # 30 m on a 5 m radius; 2 m on none
    assert m.coverage == pytest.approx(2 / 7)  # 1 m within 2 m, 0.5 m within 1 m


def test_a_confident_wrong_fix_is_misleading_over_all_frames() -> None:
    m = compute_metrics([1.0, 200.0, math.nan, math.nan], None, [3.0, 20.0, None, None])
    assert m.misleading == pytest.approx(1 / 4)  # 200 m off with 20 m claimed, over the 4 frames
    assert m.exceed_3u == pytest.approx(1 / 2) and m.coverage == pytest.approx(1 / 2)


def test_no_uncertainties_no_integrity_figures() -> None:
    m = compute_metrics([1.0, 2.0], None, None)
    assert (m.misleading, m.exceed_3u, m.coverage) == (None, None, None)
