"""The hypothesis bank: a place locks only when it keeps matching and clearly beats every rival."""

from __future__ import annotations

import math

import numpy as np

from app.localize.config import LockConfig
from app.localize.hypotheses import HypothesisBank, Sighting

STRIDE_M = 10.0
STEP = np.array([0.0, 10.0])  # 10 m north per frame


def _frame(bank: HypothesisBank, k: int, places: list[tuple[float, float, float]], clutter: int = 0,
           seed: int = 0) -> None:
    """Frame k: every place (x0, y0, score) is matched where the flight puts it now; random clutter besides."""
    bank.advance(STEP, 0.0, 1.0)
    rng = np.random.default_rng(seed * 1000 + k)
    sightings = [Sighting(x, y + float(STEP[1]) * k, s) for x, y, s in places]
    sightings += [Sighting(*map(float, rng.uniform(-3000, 3000, 2)), 0.18) for _ in range(clutter)]
    bank.observe(sightings)


def test_a_place_that_keeps_matching_locks_after_the_support_it_needs() -> None:
    cfg = LockConfig()
    bank = HypothesisBank(cfg, STRIDE_M)
    verdicts = []
    for k in range(8):
        _frame(bank, k, [(100.0, 200.0, 0.3)], clutter=8, seed=1)
        verdicts.append(bank.verdict())
    locked = [k for k, v in enumerate(verdicts) if v is not None and v.locked]
    assert locked and locked[0] == cfg.min_support - 1  # the first frame with min_support matches on it
    v = verdicts[-1]
    assert v is not None
    assert math.hypot(v.x - 100.0, v.y - (200.0 + 70.0)) < 1e-6


def test_two_identical_places_never_lock() -> None:
    bank = HypothesisBank(LockConfig(), STRIDE_M)
    for k in range(20):
        _frame(bank, k, [(0.0, 0.0, 0.3), (1500.0, 0.0, 0.3)], clutter=4, seed=2)
        v = bank.verdict()
        assert v is not None and not v.locked
        assert 0.9 < v.ratio < 1.1


def test_the_true_place_wins_once_the_lookalike_stops_matching() -> None:
    bank = HypothesisBank(LockConfig(), STRIDE_M)
    for k in range(6):
        _frame(bank, k, [(0.0, 0.0, 0.3), (1500.0, 0.0, 0.3)])
    locks = []
    for k in range(6, 16):
        _frame(bank, k, [(0.0, 0.0, 0.3)])
        v = bank.verdict()
        if v is not None and v.locked:
            locks.append((k, v.x))
    assert locks and all(abs(x) < 1e-6 for _, x in locks)  # never the look-alike
    assert locks[0][0] >= 6 + 1  # it took more than one frame of lead


def test_a_sighting_off_the_odometry_prediction_does_not_support() -> None:
    bank = HypothesisBank(LockConfig(), STRIDE_M)
    for _ in range(10):  # the match stays put while odometry says the aircraft flies 40 m north a frame
        bank.advance(4 * STEP, 0.0, 1.0)
        bank.observe([Sighting(0.0, 0.0, 0.3)])
        v = bank.verdict()
        assert v is None or not v.locked


def test_odometry_is_turned_to_each_hypothesis_heading() -> None:
    """A step measured with the frame turned to heading 0 moves a hypothesis that matched at heading 90
    (the image top facing east) eastwards: what the frame saw as 'up' is east there."""
    bank = HypothesisBank(LockConfig(), STRIDE_M)
    bank.observe([Sighting(0.0, 0.0, 0.3, heading_deg=90.0, scale=1.0)])
    bank.advance(np.array([0.0, 10.0]), 0.0, 1.0)
    hyp = bank.hypotheses[0]
    assert np.allclose(hyp.predicted(), [10.0, 0.0], atol=1e-9)
    bank.advance(np.array([0.0, 10.0]), 0.0, 2.0)  # measured at twice its scale: half the metres
    assert np.allclose(hyp.predicted(), [15.0, 0.0], atol=1e-9)


def test_a_lookalike_that_stays_put_while_the_aircraft_moves_never_locks() -> None:
    """Consecutive frames overlap almost wholly, so one spot of the map that resembles the view keeps matching
    frame after frame, where it is, not where odometry carries the aircraft; NAIP stride 100 m, 10 m per frame."""
    stride_m = 100.0
    bank = HypothesisBank(LockConfig(), stride_m)
    for k in range(20):
        bank.advance(STEP, 0.0, 1.0)
        bank.observe([Sighting(2500.0, 800.0, 0.3)])  # the same map spot on every frame
        v = bank.verdict()
        assert v is not None and not v.locked, k


def test_copies_of_one_place_merge_into_the_strongest() -> None:
    """A second match beside a followed place starts a copy of it; once both take the same match they are one
    hypothesis, so copies never crowd distinct rivals out of the bank."""
    bank = HypothesisBank(LockConfig(), STRIDE_M)
    _frame(bank, 0, [(100.0, 200.0, 0.3)])
    _frame(bank, 1, [(100.0, 200.0, 0.3), (105.0, 200.0, 0.2)])  # the second one lands on no hypothesis: a copy
    assert len(bank.hypotheses) == 2
    _frame(bank, 2, [(100.0, 200.0, 0.3)])
    assert len(bank.hypotheses) == 1
    (kept,) = bank.hypotheses
    assert kept.support == 3 and math.isclose(kept.weight, 0.9)
