"""The sliding-window vote (Algorithm 1): synthetic cells and frames with known odometry."""

from __future__ import annotations

import numpy as np
import pytest

from app.localize.window import SlidingWindow, WindowConfig, WindowEntry, weighted_cosine

DIM = 128
SPACING_M = 110.0  # the NAIP region's stride


@pytest.fixture(scope="module")
def cells() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 12 x 12 grid of cell centres (metres), random unit vectors and unit norms."""
    rng = np.random.default_rng(0)
    xy = np.array([[c * SPACING_M, -r * SPACING_M] for r in range(12) for c in range(12)], np.float64)
    vectors = rng.normal(size=(len(xy), DIM))
    vectors /= np.linalg.norm(vectors, axis=1, keepdims=True)
    return xy, vectors.astype(np.float32), np.ones(len(xy), np.float32)


def _frame_vector(vectors: np.ndarray, cell: int, rng: np.random.Generator) -> np.ndarray:
    """The cell's vector seen through a new date and a noisy camera (cosine ~0.9 to it)."""
    v = vectors[cell] + rng.normal(0, 0.45 / np.sqrt(DIM), DIM)
    return (v / np.linalg.norm(v)).astype(np.float32)


def _fly(window: SlidingWindow, cells: tuple[np.ndarray, np.ndarray, np.ndarray], frames: int,
         bad: int | None = None, seed: int = 1) -> np.ndarray:
    """Push `frames` frames flying east at 15 m/frame from (300, -500); frame `bad` looks like a far cell."""
    xy, vectors, _ = cells
    rng = np.random.default_rng(seed)
    start = np.array([300.0, -500.0])
    for i in range(frames):
        truth = start + np.array([15.0 * i, 0.0])
        nearest = int(np.argmin(np.hypot(*(xy - truth).T)))
        cell = int(np.argmin(np.hypot(*(xy - np.array([1200.0, -1200.0])).T))) if i == bad else nearest
        window.push(WindowEntry(_frame_vector(vectors, cell, rng), 1.0, (15.0 * i, 0.0), 90.0, 0.4))
    return truth


def test_vote_lands_within_one_bin_of_the_truth(cells: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    window = SlidingWindow()
    truth = _fly(window, cells, 8)
    vote = window.vote(*cells, SPACING_M)
    assert vote is not None
    err = float(np.hypot(vote.x - truth[0], vote.y - truth[1]))
    print(f"vote {err:.1f} m from the truth, share {vote.share:.2f}, frames {vote.frames}")
    assert err < SPACING_M
    assert vote.frames == window.size == 3 and vote.share > 0.9


@pytest.mark.parametrize("bad", [5, 6, 7], ids=["oldest", "middle", "newest"])
def test_one_bad_frame_does_not_move_the_vote(cells: tuple[np.ndarray, np.ndarray, np.ndarray], bad: int) -> None:
    clean, spoiled = SlidingWindow(), SlidingWindow()
    truth = _fly(clean, cells, 8)  # the window holds frames 5, 6, 7
    _fly(spoiled, cells, 8, bad=bad)  # one of them matches a cell 1 km away
    a, b = clean.vote(*cells, SPACING_M), spoiled.vote(*cells, SPACING_M)
    assert a is not None and b is not None
    moved = float(np.hypot(a.x - b.x, a.y - b.y))
    print(f"bad frame {bad}: vote moved {moved:.1f} m (bin {SPACING_M:g} m), "
          f"{np.hypot(b.x - truth[0], b.y - truth[1]):.1f} m from the truth, share {a.share:.2f} -> {b.share:.2f}")
    assert moved < SPACING_M / 2  # the two good frames still outvote it: the vote stays in its bin
    assert np.hypot(b.x - truth[0], b.y - truth[1]) < SPACING_M
    assert b.frames == 2 and b.share == pytest.approx(2 / 3, abs=0.1)


def test_nothing_above_tau_gives_no_vote(cells: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    window = SlidingWindow()
    assert window.vote(*cells, SPACING_M) is None
    rng = np.random.default_rng(3)
    v = rng.normal(size=DIM).astype(np.float32)
    window.push(WindowEntry(v / np.linalg.norm(v), 1.0, (0.0, 0.0), 0.0, 0.4))
    assert window.vote(*cells, SPACING_M) is None


def _push(window: SlidingWindow, heading: float, scale: float = 0.4) -> None:
    """Push a frame that only carries a heading and a scale (the vector does not matter here)."""
    window.push(WindowEntry(np.ones(DIM, np.float32) / np.sqrt(DIM), 1.0, (0.0, 0.0), heading, scale))


def test_window_widens_after_a_sharp_turn_and_narrows_in_steady_flight() -> None:
    cfg = WindowConfig()
    window = SlidingWindow(cfg)
    for _ in range(5):
        _push(window, 350.0)
    assert window.size == cfg.w_min
    _push(window, 30.0)  # 40 degrees right, across north
    sizes = [window.size]
    for _ in range(cfg.w_max):
        _push(window, 30.0)
        sizes.append(window.size)
    print(f"window size after the turn: {sizes}")
    assert sizes[0] == cfg.w_max
    assert sizes[: cfg.w_min + 1] == [cfg.w_max] * (cfg.w_min + 1)
    assert sizes[-1] == cfg.w_min and sizes.index(cfg.w_min) < cfg.w_max


def test_window_widens_on_an_altitude_change() -> None:
    window = SlidingWindow()
    _push(window, 0.0, 0.40)
    _push(window, 0.0, 0.41)
    assert window.size == window.config.w_min
    _push(window, 0.0, 0.48)  # climbing 17 % in one frame
    assert window.size == window.config.w_max


def test_window_widens_after_a_gradual_40_degree_turn() -> None:
    window = SlidingWindow()
    for heading in (0.0, 0.0, 0.0, 10.0, 20.0, 30.0, 40.0):
        _push(window, heading)
    assert window.size == window.config.w_max


def test_weighted_cosine_is_cosine_for_equal_magnitudes_and_lower_otherwise() -> None:
    rng = np.random.default_rng(7)
    query = rng.normal(size=DIM)
    cells = rng.normal(size=(20, DIM)) + 0.5 * query
    plain = cells @ query / (np.linalg.norm(cells, axis=1) * np.linalg.norm(query))
    same = weighted_cosine(query, 3.0, cells, np.full(20, 3.0), 0.25)
    np.testing.assert_allclose(same, plain, rtol=1e-6)
    norms = np.linspace(1.0, 6.0, 20)
    weighted = weighted_cosine(query, 3.0, cells, norms, 0.25)
    ratio = np.minimum(norms, 3.0) / np.maximum(norms, 3.0)
    np.testing.assert_allclose(weighted, plain * ratio**0.25, rtol=1e-6)
    differ = norms != 3.0
    assert np.all(np.abs(weighted[differ]) < np.abs(plain[differ]))
    np.testing.assert_allclose(weighted_cosine(query, 3.0, cells, norms, 0.0), plain, rtol=1e-6)


def test_precomputed_cell_lengths_give_the_same_vote(cells: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    window = SlidingWindow()
    _fly(window, cells, 8)
    lengths = np.linalg.norm(cells[1], axis=1)  # what the region context computes once per generation
    assert window.vote(*cells, SPACING_M) == window.vote(*cells, SPACING_M, lengths)


def test_frames_pushed_unencoded_vote_as_encoded_ones_once_filled(
    cells: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    eager = SlidingWindow()
    truth = _fly(eager, cells, 8)
    lazy = SlidingWindow()
    for i, entry in enumerate(eager.entries):  # the same frames, each kept as its "crop" (here: its vector)
        lazy.push(WindowEntry(None, 0.0, entry.odometry, entry.heading_deg, entry.scale, crop=entry.unit) if i % 2
                  else entry)
    with pytest.raises(ValueError, match="fill it"):
        lazy.vote(*cells, SPACING_M)
    encoded: list[np.ndarray] = []

    def encode(crop: np.ndarray) -> tuple[np.ndarray, float]:
        encoded.append(crop)
        return crop, 1.0

    entries = list(lazy.entries)
    voting = range(len(entries) - lazy.size, len(entries))
    assert lazy.fill(encode) == sum(entries[i].vector is None for i in voting) == 2  # only the frames that vote
    assert lazy.fill(encode) == 0  # nothing is encoded twice
    assert [e.vector is None for e in lazy.entries] == [i % 2 == 1 and i not in voting for i in range(len(entries))]
    a, b = eager.vote(*cells, SPACING_M), lazy.vote(*cells, SPACING_M)
    assert a is not None and b is not None
    assert (b.x, b.y, b.share, b.frames) == (a.x, a.y, a.share, a.frames)
    assert np.hypot(b.x - truth[0], b.y - truth[1]) < SPACING_M
    assert all(e.crop is None for i, e in enumerate(lazy.entries) if i in voting)  # let go once encoded
    last = lazy.entries[-1]  # encoded by now
    lazy.push(WindowEntry(last.unit, 1.0, last.odometry, last.heading_deg + 90.0, last.scale))  # a turn
    assert lazy.size == lazy.config.w_max  # widens the window: its older frames vote too, once encoded
    assert lazy.fill(encode) == len(entries) // 2 - 2
    assert all(e.vector is not None and e.crop is None for e in lazy.entries)
    assert len(encoded) == len(entries) // 2  # each unencoded frame once
