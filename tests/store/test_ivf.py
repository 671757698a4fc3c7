"""The inverted-file index of large regions: it finds what the exhaustive search finds, scanning less."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from app.store.database import Database
from app.store.ivf import assign, list_count, probe, train_centroids
from app.store.models import VECTOR_DIM, Cell
from app.store.regions import SqliteRegionStore

REPO = Path(__file__).resolve().parents[2]


def clustered(n: int, rng: np.random.Generator) -> np.ndarray:
    """Vectors around 200 centres, as neighbouring map cells resemble each other."""
    centres = rng.normal(size=(200, VECTOR_DIM))
    return (centres[rng.integers(0, 200, n)] + 0.5 * rng.normal(size=(n, VECTOR_DIM))).astype(np.float32)


def test_list_count_grows_with_the_square_root() -> None:
    assert list_count(19_999) == 0
    assert list_count(40_000) == 200
    assert list_count(1_000_000) == 1000


def test_kmeans_assigns_each_vector_to_its_nearest_centroid() -> None:
    rng = np.random.default_rng(1)
    vec = clustered(5000, rng)
    centroids = train_centroids(vec, 50)
    assert centroids.shape == (50, VECTOR_DIM)
    np.testing.assert_allclose(np.linalg.norm(centroids, axis=1), 1.0, atol=1e-5)
    labels = assign(vec, centroids)
    unit = vec / np.linalg.norm(vec, axis=1, keepdims=True)
    np.testing.assert_array_equal(labels, np.argmax(unit @ centroids.T, axis=1))
    assert probe(vec[0], centroids, 1) == [int(labels[0])]


def test_ivf_search_matches_the_exhaustive_search(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    n = 6000
    vec = clustered(n, rng)
    cells = [Cell(0, i // 100, i % 100, float(i), 0.0, 0.0, 0.0) for i in range(n)]
    stores = {}
    for mode in ("exhaustive", "ivf"):
        store = SqliteRegionStore(Database(tmp_path / f"{mode}.db", REPO / "migrations"))
        region = store.create_region(mode, {})
        lists = None
        if mode == "ivf":
            centroids = train_centroids(vec, 60)
            lists = assign(vec, centroids)
            store.save_ivf(region.id, 1, centroids)
        store.write_cells(region.id, 1, cells, vec, lists)
        store.publish_generation(region.id, 1, "")
        stores[mode] = (store, region.id)
    queries = vec[rng.choice(n, 25, replace=False)] + 0.1 * rng.normal(size=(25, VECTOR_DIM)).astype(np.float32)
    recalls = []
    for q in queries:
        got = {nb.cell.x for nb in stores["ivf"][0].search(stores["ivf"][1], 1, q, 10)}
        want = {nb.cell.x for nb in stores["exhaustive"][0].search(stores["exhaustive"][1], 1, q, 10)}
        recalls.append(len(got & want) / 10)
    print(f"IVF recall@10 against exhaustive: {np.mean(recalls):.3f}")
    assert np.mean(recalls) >= 0.9
    # the nearest cell of a stored vector is itself, through the index too
    assert stores["ivf"][0].search(stores["ivf"][1], 1, vec[123], 1)[0].cell.x == 123.0
