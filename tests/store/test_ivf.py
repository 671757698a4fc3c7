"""The inverted-file index of large regions: it finds what the exhaustive search finds, scanning less."""

from __future__ import annotations

import numpy as np

from app.store import Stores
from app.store.ivf import PROBE_MAX, PROBE_MIN, assign, list_count, probe, probe_count, train_centroids
from app.store.models import VECTOR_DIM, Cell


def clustered(n: int, rng: np.random.Generator) -> np.ndarray:
    """Vectors around 200 centres, as neighbouring map cells resemble each other."""
    centres = rng.normal(size=(200, VECTOR_DIM))
    return (centres[rng.integers(0, 200, n)] + 0.5 * rng.normal(size=(n, VECTOR_DIM))).astype(np.float32)


def test_list_count_grows_with_the_square_root() -> None:
    assert list_count(19_999) == 0
    assert list_count(40_000) == 200
    assert list_count(1_000_000) == 1000


def test_probes_scan_about_the_same_number_of_cells_at_every_size() -> None:
    """Short lists are probed more, long ones fewer, so the cells scanned stay near 8192 from 1e5 to 5e6."""
    counts = {cells: probe_count(list_count(cells)) for cells in (20_000, 100_000, 1_000_000, 5_000_000)}
    assert counts == {20_000: 59, 100_000: 26, 1_000_000: 9, 5_000_000: PROBE_MIN}
    assert probe_count(10) == 10  # never more lists than there are
    assert probe_count(1) == 1
    assert probe_count(2) == 2 and probe_count(100) == PROBE_MAX
    rng = np.random.default_rng(3)
    centroids = train_centroids(clustered(5000, rng), 300)
    assert len(probe(centroids[0], centroids)) == probe_count(300) == 28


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


def test_ivf_search_matches_the_exhaustive_search(stores: Stores) -> None:
    """A region with centroids is searched through its index (sqlite-vec: probed lists; pgvector: HNSW)."""
    rng = np.random.default_rng(2)
    n = 6000
    vec = clustered(n, rng)
    cells = [Cell(0, i // 100, i % 100, float(i), 0.0, 0.0, 0.0) for i in range(n)]
    regions = {}
    for mode in ("exhaustive", "ivf"):
        region = stores.regions.create_region(mode, {})
        lists = None
        if mode == "ivf":
            centroids = train_centroids(vec, 60)
            lists = assign(vec, centroids)
            stores.regions.save_ivf(region.id, 1, centroids)
        stores.regions.write_cells(region.id, 1, cells, vec, lists)
        stores.regions.publish_generation(region.id, 1, "")
        regions[mode] = region.id
    queries = vec[rng.choice(n, 25, replace=False)] + 0.1 * rng.normal(size=(25, VECTOR_DIM)).astype(np.float32)
    recalls = []
    unit = vec / np.linalg.norm(vec, axis=1, keepdims=True)
    for q in queries:
        got = {nb.cell.x for nb in stores.regions.search(regions["ivf"], 1, q, 10)}
        exhaustive = stores.regions.search(regions["exhaustive"], 1, q, 10)
        want = {nb.cell.x for nb in exhaustive}
        assert want == {float(i) for i in np.argsort(-(unit @ (q / np.linalg.norm(q))))[:10]}  # exact
        recalls.append(len(got & want) / 10)
    print(f"{stores.db.backend} index recall@10 against exhaustive: {np.mean(recalls):.3f}")
    assert np.mean(recalls) >= 0.9
    # the nearest cell of a stored vector is itself, through the index too
    assert stores.regions.search(regions["ivf"], 1, vec[123], 1)[0].cell.x == 123.0
