"""What the PostgreSQL region store does its own way: a partition per region, an HNSW index per large
generation (used by unboxed searches, never by boxed ones), superseded indexes dropped."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from app.config import Settings
from app.store import Stores, open_stores
from app.store.ivf import assign, train_centroids
from app.store.models import VECTOR_DIM, Cell
from app.store.postgres.regions import PgRegionStore, index_name, knn_query
from store.backends import run_sql


def vectors(n: int, seed: int) -> np.ndarray:
    """Clustered vectors, as neighbouring map cells are."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(40, VECTOR_DIM))
    return (centres[rng.integers(0, 40, n)] + 0.4 * rng.normal(size=(n, VECTOR_DIM))).astype(np.float32)


def grid(n: int, cols: int = 50) -> list[Cell]:
    """n cells in rows of `cols`."""
    return [Cell(0, i // cols, i % cols, float(i), 0.0, 0.0, 0.0) for i in range(n)]


def write_large(stores: Stores, region: str, generation: int, vec: np.ndarray) -> None:
    """Write a generation with IVF centroids (what the worker does for a large region) and publish it."""
    centroids = train_centroids(vec, 20)
    stores.regions.save_ivf(region, generation, centroids)
    stores.regions.write_cells(region, generation, grid(len(vec)), vec, assign(vec, centroids))
    stores.regions.publish_generation(region, generation, "")


def plan(stores: Stores, statement: tuple[str, dict[str, object]]) -> str:
    """EXPLAIN of one statement, as text."""
    with stores.db.tx() as c:
        return "\n".join(r[0] for r in c.execute("EXPLAIN " + statement[0], statement[1]).fetchall())


def test_a_large_generation_is_searched_through_its_hnsw_index_and_a_box_exactly(stores: Stores) -> None:
    region = stores.regions.create_region("big", {}).id
    vec = vectors(3000, 1)
    write_large(stores, region, 1, vec)
    hnsw = index_name(region, 1)
    unboxed = plan(stores, knn_query(region, 1, vec[0], 10, None, None, True, False))
    boxed = plan(stores, knn_query(region, 1, vec[0], 10, (10, 20), (5, 9), False, False))
    assert f"Index Scan using {hnsw}" in unboxed
    assert hnsw not in boxed and "Sort" in boxed
    # the box is ranked exactly: the k best cells inside it, whatever the index would have kept
    hits = stores.regions.search(region, 1, vec[0], 5, rows=(10, 20), cols=(5, 9))
    inside = [i for i in range(3000) if 10 <= i // 50 <= 20 and 5 <= i % 50 <= 9]
    unit = vec / np.linalg.norm(vec, axis=1, keepdims=True)
    best = sorted(inside, key=lambda i: -float(unit[i] @ unit[0]))[:5]
    assert [int(h.cell.x) for h in hits] == best
    np.testing.assert_allclose([h.distance for h in hits], [1 - unit[i] @ unit[0] for i in best], atol=1e-5)


def test_a_small_generation_has_no_index_and_is_ranked_exactly(stores: Stores) -> None:
    region = stores.regions.create_region("small", {}).id
    vec = vectors(500, 2)
    stores.regions.write_cells(region, 1, grid(500), vec)
    stores.regions.publish_generation(region, 1, "")
    assert run_sql(stores, "SELECT indexname FROM pg_indexes WHERE indexname LIKE ?", "%hnsw") == []
    q = vec[7] + 0.3
    hits = stores.regions.search(region, 1, q, 10)
    unit = vec / np.linalg.norm(vec, axis=1, keepdims=True)
    assert [int(h.cell.x) for h in hits] == [int(i) for i in np.argsort(-(unit @ (q / np.linalg.norm(q))))[:10]]


def test_publishing_drops_the_superseded_index_and_deleting_drops_the_partition(stores: Stores) -> None:
    region = stores.regions.create_region("r", {}).id
    other = stores.regions.create_region("other", {}).id
    write_large(stores, region, 1, vectors(1200, 3))
    write_large(stores, other, 1, vectors(1200, 4))
    write_large(stores, region, 2, vectors(1500, 5))

    def indexes() -> set[str]:
        return {r[0] for r in run_sql(stores, "SELECT indexname FROM pg_indexes WHERE indexname LIKE ?", "%hnsw")}

    assert indexes() == {index_name(region, 2), index_name(other, 1)}
    assert stores.regions.get_region(region).cells == 1500
    assert stores.regions.search(region, 1, vectors(1, 6)[0], 3) == []  # superseded: nothing
    assert len(stores.regions.search(region, 2, vectors(1, 6)[0], 3)) == 3
    stores.regions.delete_region(region)
    assert run_sql(stores, "SELECT to_regclass(?) IS NULL, to_regclass(?) IS NULL",
                   f"cells_{region}", f"cells_{other}") == [(True, False)]
    assert indexes() == {index_name(other, 1)}
    assert len(stores.regions.cells(other)) == 1200


def test_clearing_an_unpublished_generation_leaves_the_published_one(stores: Stores) -> None:
    region = stores.regions.create_region("r", {}).id
    write_large(stores, region, 1, vectors(800, 7))
    vec2 = vectors(900, 8)
    stores.regions.save_ivf(region, 2, train_centroids(vec2, 10))
    stores.regions.write_cells(region, 2, grid(900), vec2)
    stores.regions.clear_generation(region, 2)
    assert run_sql(stores, "SELECT generation, COUNT(*) FROM cells WHERE region_id = ? GROUP BY generation",
                   region) == [(1, 800)]
    assert run_sql(stores, "SELECT generation FROM region_ivf WHERE region_id = ?", region) == [(1,)]
    assert len(stores.regions.search(region, 1, vec2[0], 4)) == 4


def test_deleting_a_region_also_drops_partitions_a_crash_left_behind(stores: Stores) -> None:
    kept = stores.regions.create_region("kept", {}).id
    crashed = stores.regions.create_region("crashed", {}).id
    gone = stores.regions.create_region("gone", {}).id
    stores.regions.write_cells(crashed, 1, grid(10), vectors(10, 9))
    run_sql(stores, "DELETE FROM regions WHERE id = ?", crashed)  # its row went, its partition did not
    stores.regions.delete_region(gone)
    tables = {r[0] for r in run_sql(stores, "SELECT relname FROM pg_class WHERE relkind = 'r' AND relname LIKE ?",
                                     "cells\\_%")}
    assert tables == {f"cells_{kept}"}


def test_the_index_build_memory_comes_from_the_settings(settings: Settings) -> None:
    """`VNPS_PG_INDEX_MEMORY_MB` reaches the HNSW build (it decides whether a large index is built in memory); a
    value PostgreSQL would refuse is refused first."""
    opened = open_stores(settings.model_copy(update={"pg_index_memory_mb": 1536}))
    try:
        store = opened.regions
        assert isinstance(store, PgRegionStore) and store.index_memory == "1536MB"
        region = store.create_region("sized", {}).id
        write_large(opened, region, 1, vectors(3000, 3))  # the build runs with it
        assert opened.regions.search(region, 1, vectors(1, 4)[0], 5)
    finally:
        opened.close()
    with pytest.raises(ValidationError):
        Settings(pg_index_memory_mb=10)
