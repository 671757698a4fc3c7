"""The k-NN benchmark's own parts: exact search, the synthetic cells, and recall through the SQLite store."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

from bench_knn import Result, exact_top_k, load, measure, sqlite_probes  # noqa: E402
from knn_vectors import NOISE_FRACTION, Perturber, unit  # noqa: E402

from app.config import REPO_DIR  # noqa: E402
from app.store.database import Database  # noqa: E402
from app.store.ivf import assign, list_count, train_centroids  # noqa: E402
from app.store.regions import SqliteRegionStore  # noqa: E402


def clustered(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Stand-in 'real' vectors: two sources, each a few anisotropic clusters (not i.i.d. around one mean)."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(12, 128)).astype(np.float32)
    label = rng.integers(0, 12, n)
    scale = np.linspace(1.0, 0.05, 128, dtype=np.float32)
    vectors = centres[label] + 0.3 * rng.normal(size=(n, 128)).astype(np.float32) * scale
    return vectors.astype(np.float32), (label % 2).astype(np.int32)


def test_exact_top_k_matches_a_full_sort_across_chunks() -> None:
    data, _ = clustered(2500)
    queries = data[:7] + 0.01
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("bench_knn.CHUNK", 300)  # several chunks, the last one short
        got = exact_top_k(data, queries, k=10)
    want = np.argsort(-(unit(queries) @ unit(data).T), axis=1)[:, :10]
    assert (got == want).all()


def test_synthetic_cells_are_reproducible_and_stay_near_their_real_cells() -> None:
    real, source = clustered(600)
    perturber = Perturber(real, source)
    a, b = perturber.chunk(1, 0, 400), perturber.chunk(1, 0, 400)
    assert (a == b).all()
    assert not np.allclose(a, perturber.chunk(1, 1, 400))
    gap = np.linalg.norm(a[:, None, :] - real[None, :, :], axis=2).min(axis=1)
    # at most half-way to a neighbour plus noise of about NOISE_FRACTION x the neighbour spacing
    assert np.median(gap) < (0.5 + 2 * NOISE_FRACTION) * perturber.spacing
    assert np.median(gap) > 0.05 * perturber.spacing  # not copies of the real cells
    # the noise follows the real vectors' spread: large along their first principal axis, small along the last
    noise = a - real[np.linalg.norm(a[:, None, :] - real[None, :, :], axis=2).argmin(axis=1)]
    _, _, vt = np.linalg.svd(real - real.mean(0), full_matrices=False)
    assert np.std(noise @ vt[0]) > 5 * np.std(noise @ vt[-1])


def test_recall_through_the_sqlite_store_is_one_when_every_list_is_probed(tmp_path: Path) -> None:
    real, source = clustered(800)
    perturber = Perturber(real, source)
    size = 21_000  # just above the IVF threshold
    assert list_count(size) > 0
    data = perturber.chunk(1, 0, size)
    queries = perturber.chunk(2, 0, 20)
    truth = exact_top_k(data, queries)
    centroids = train_centroids(data, list_count(size))
    store = SqliteRegionStore(Database(tmp_path / "knn.db", REPO_DIR / "migrations"))
    region_id, write_s, publish_s = load(store, data, centroids, assign(data, centroids))
    assert store.get_region(region_id).cells == size
    with sqlite_probes(len(centroids)):
        every = measure(store, region_id, queries, truth, Result("sqlite", "all", size, write_s, publish_s, 0))
    with sqlite_probes(1):
        one = measure(store, region_id, queries, truth, Result("sqlite", "one", size, write_s, publish_s, 0))
    store.db.close()
    assert every.recall == 1.0
    assert one.recall < 1.0  # a single list misses neighbours: the recall measure can fail
    assert len(every.latencies_ms) == 20 and every.p(95) >= every.p(50) > 0
