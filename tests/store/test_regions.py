"""The region store on both backends: KNN per region, atomic generation switch, deletion."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from app.config import Settings
from app.errors import NotFound, NotReady
from app.store import Stores, open_stores
from app.store.models import VECTOR_DIM, Cell, Pca, Region
from store.backends import run_sql, stored_vectors

GEN_OFFSET = 100_000.0  # cell x of generation g lies in [g * GEN_OFFSET, (g + 1) * GEN_OFFSET)


def grid_cells(rows: int, cols: int, generation: int = 1) -> list[Cell]:
    """A rows x cols block of cells whose x tells their generation."""
    return [Cell(0, r, c, generation * GEN_OFFSET + 10.0 * c, -10.0 * r, 47.0, -99.0) for r in range(rows)
            for c in range(cols)]


def unit_vectors(n: int, seed: int) -> np.ndarray:
    """n random unit vectors of the stored width."""
    v = np.random.default_rng(seed).normal(size=(n, VECTOR_DIM)).astype(np.float32)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def pca() -> Pca:
    """An identity-like PCA of the right shapes."""
    return Pca(mean=np.zeros(1000, np.float32), components=np.eye(VECTOR_DIM, 1000, dtype=np.float32), explained=0.5)


def add_generation(stores: Stores, region_id: str, generation: int, rows: int, cols: int, seed: int) -> np.ndarray:
    """Write and publish one generation; returns its vectors."""
    vectors = unit_vectors(rows * cols, seed)
    stores.regions.write_cells(region_id, generation, grid_cells(rows, cols, generation), vectors)
    stores.regions.save_pca(region_id, generation, pca())
    stores.regions.publish_generation(region_id, generation, f"/r/{region_id}/g{generation}.tif")
    return vectors


def test_knn_returns_nearest_cells_of_one_region_only(stores: Stores) -> None:
    a = stores.regions.create_region("a", {}).id
    b = stores.regions.create_region("b", {}).id
    va = add_generation(stores, a, 1, 4, 5, seed=1)
    stores.regions.write_cells(b, 1, grid_cells(4, 5), va)  # identical vectors in another region
    stores.regions.publish_generation(b, 1, "/r/b.tif")
    query = va[7] + 0.05 * unit_vectors(1, 9)[0]
    hits = stores.regions.search(a, 1, query, k=5)
    assert len(hits) == 5
    assert (hits[0].cell.row, hits[0].cell.col) == (1, 2)  # cell 7 of a 4 x 5 grid
    distances = [h.distance for h in hits]
    assert distances == sorted(distances) and distances[0] < 0.01
    cos = va @ (query / np.linalg.norm(query))
    expected = [(int(i) // 5, int(i) % 5) for i in np.argsort(-cos)[:5]]
    assert [(h.cell.row, h.cell.col) for h in hits] == expected
    ids_a = {c.id for c in stores.regions.cells(a)}
    assert {h.cell.id for h in hits} <= ids_a
    np.testing.assert_allclose(1 - distances[0], cos.max(), atol=1e-5)


def test_knn_inside_a_row_col_box(stores: Stores) -> None:
    a = stores.regions.create_region("a", {}).id
    va = add_generation(stores, a, 1, 6, 6, seed=2)
    hits = stores.regions.search(a, 1, va[0], k=4, rows=(3, 5), cols=(2, 4))
    assert len(hits) == 4
    assert all(3 <= h.cell.row <= 5 and 2 <= h.cell.col <= 4 for h in hits)
    inside = [r * 6 + c for r in range(3, 6) for c in range(2, 5)]
    best = inside[int(np.argmax(va[inside] @ va[0]))]
    assert (hits[0].cell.row, hits[0].cell.col) == divmod(best, 6)


def test_unpublished_region_is_not_ready(stores: Stores) -> None:
    a = stores.regions.create_region("a", {}).id
    stores.regions.write_cells(a, 1, grid_cells(2, 2), unit_vectors(4, 3))
    with pytest.raises(NotReady):  # generation 0: nothing published
        stores.regions.search(a, stores.regions.get_region(a).generation, unit_vectors(1, 4)[0], k=2)
    with pytest.raises(NotReady):
        stores.regions.cells(a)
    with pytest.raises(NotFound):
        stores.regions.get_region("nope")


def test_publish_switches_generations_atomically(stores: Stores, settings: Settings) -> None:
    region = stores.regions.create_region("a", {}).id
    add_generation(stores, region, 1, 10, 10, seed=5)
    expected = {1: 100, 2: 120}
    snapshots: list[list[Cell]] = []
    searched: list[tuple[int, set[int]]] = []  # (generation asked for, generations of the cells found)
    stop = threading.Event()

    def read() -> None:
        reader = open_stores(settings)  # its own connection, as another process would have
        try:
            while not stop.is_set():
                snapshots.append(reader.regions.cells(region))
                generation = reader.regions.get_region(region).generation
                hits = reader.regions.search(region, generation, unit_vectors(1, 6)[0], k=3)
                searched.append((generation, {int(h.cell.x // GEN_OFFSET) for h in hits}))
        finally:
            reader.close()

    thread = threading.Thread(target=read)
    thread.start()
    cells2, vectors2 = grid_cells(12, 10, 2), unit_vectors(120, 7)
    for start in range(0, 120, 30):  # written in several transactions, as ingestion does
        stores.regions.write_cells(region, 2, cells2[start : start + 30], vectors2[start : start + 30])
        assert stores.regions.get_region(region).generation == 1
        assert len(stores.regions.cells(region)) == 100
    stores.regions.save_pca(region, 2, pca())
    published = stores.regions.publish_generation(region, 2, "/r/g2.tif")
    while len([s for s in snapshots if s and s[0].x >= 2 * GEN_OFFSET]) < 3:
        pass
    stop.set()
    thread.join()
    assert published.generation == 2 and published.cells == 120 and published.state == "ready"
    for snap in snapshots:
        generations = {int(c.x // GEN_OFFSET) for c in snap}
        assert len(generations) == 1, f"a reader saw a mix of generations {generations}"
        assert len(snap) == expected[generations.pop()]
    for generation, found in searched:  # a search names its generation: it never returns another one's cells
        assert found <= {generation}, f"a search of generation {generation} found cells of {found}"
    assert run_sql(stores, "SELECT DISTINCT generation FROM cells WHERE region_id = ?", region) == [(2,)]
    assert run_sql(stores, "SELECT COUNT(*) FROM cells WHERE region_id = ?", region) == [(120,)]
    assert stored_vectors(stores, region, 1) == 0 and stored_vectors(stores, region, 2) == 120
    assert run_sql(stores, "SELECT generation FROM region_pca WHERE region_id = ?", region) == [(2,)]


def test_delete_region_removes_cells_vectors_pca_and_jobs(stores: Stores) -> None:
    gone = stores.regions.create_region("gone", {}).id
    kept = stores.regions.create_region("kept", {}).id
    add_generation(stores, gone, 1, 3, 3, seed=8)
    add_generation(stores, kept, 1, 2, 2, seed=9)
    stores.jobs.enqueue("ingest", gone, {"generation": 1})
    stores.jobs.enqueue("ingest", kept, {"generation": 1})
    stores.regions.delete_region(gone)
    with pytest.raises(NotFound):
        stores.regions.get_region(gone)
    for table in ("cells", "region_pca", "jobs"):
        assert run_sql(stores, f"SELECT COUNT(*) FROM {table} WHERE region_id = ?", gone) == [(0,)], table
    assert stored_vectors(stores, gone) == 0 and stored_vectors(stores) == 4
    assert len(stores.regions.cells(kept)) == 4 and len(stores.jobs.list_jobs(kept)) == 1
    with pytest.raises(NotFound):
        stores.regions.delete_region(gone)


def test_a_read_racing_the_switch_still_sees_one_whole_generation(stores: Stores, settings: Settings,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """A reader that looked up the published generation just before a publish still gets its cells."""
    region = stores.regions.create_region("a", {}).id
    add_generation(stores, region, 1, 10, 10, seed=5)
    stores.regions.write_cells(region, 2, grid_cells(12, 10, 2), unit_vectors(120, 7))
    stores.regions.save_pca(region, 2, pca())
    reader = open_stores(settings)
    lookup = reader.regions.get_region
    switched: list[int] = []

    def lookup_then_publish(region_id: str) -> Region:
        found = lookup(region_id)
        if not switched:  # the writer (another connection) switches right after the reader's lookup
            switched.append(stores.regions.publish_generation(region, 2, "/r/g2.tif").generation)
        return found

    monkeypatch.setattr(reader.regions, "get_region", lookup_then_publish)
    cells = reader.regions.cells(region)
    assert switched == [2]
    assert len(cells) == 100 and {int(c.x // GEN_OFFSET) for c in cells} == {1}
    assert reader.regions.search(region, 1, unit_vectors(1, 6)[0], k=3) == []  # gen 1 is gone: nothing, no mix
    hits = reader.regions.search(region, 2, unit_vectors(1, 6)[0], k=3)
    assert len(hits) == 3 and all(h.cell.x >= 2 * GEN_OFFSET for h in hits)  # the new one, when asked for
    reader.close()


def test_an_older_generation_is_never_published_over_a_newer_one(stores: Stores) -> None:
    from app.errors import Conflict

    region = stores.regions.create_region("a", {}).id
    add_generation(stores, region, 3, 2, 2, seed=1)
    stores.regions.write_cells(region, 2, grid_cells(2, 2, 2), unit_vectors(4, 2))
    with pytest.raises(Conflict, match="superseded"):
        stores.regions.publish_generation(region, 2, "/r/g2.tif")
    with pytest.raises(Conflict):
        stores.regions.publish_generation(region, 3, "/r/g3.tif")
    assert stores.regions.get_region(region).generation == 3


def test_a_worker_that_lost_its_job_cannot_publish(stores: Stores) -> None:
    from app.store.jobs import LeaseLost

    region = stores.regions.create_region("a", {}).id
    job = stores.jobs.enqueue("ingest", region, {"generation": 1})
    claimed = stores.jobs.claim("w1")
    assert claimed is not None
    stores.regions.write_cells(region, 1, grid_cells(2, 2, 1), unit_vectors(4, 1))
    run_sql(stores, "UPDATE jobs SET worker_id = 'w2' WHERE id = ?", job.id)  # another worker took it over
    with pytest.raises(LeaseLost):
        stores.regions.publish_generation(region, 1, "/r/g1.tif", lease=(job.id, "w1"))
    assert stores.regions.get_region(region).generation == 0
    assert stores.regions.publish_generation(region, 1, "/r/g1.tif", lease=(job.id, "w2")).generation == 1
