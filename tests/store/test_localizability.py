"""The localizability map in the region store, on both backends: per generation, switched in with it,
filtered by bbox, bounded, removed with its region."""

from __future__ import annotations

import pytest

from app.errors import Conflict, NotReady
from app.store import Stores
from app.store.models import Bounds, Cell, CellScore, LocalizabilityReference
from store.backends import run_sql
from store.test_regions import pca, unit_vectors

REFERENCE = LocalizabilityReference(altitude_m=430.0, hfov_deg=60.0, model="localizability/1")


def cells(rows: int, cols: int) -> list[Cell]:
    """Cells 0.01 degrees apart: row r at latitude 47 + 0.01 r, column c at longitude -99 + 0.01 c."""
    return [Cell(0, r, c, 10.0 * c, -10.0 * r, 47.0 + 0.01 * r, -99.0 + 0.01 * c) for r in range(rows)
            for c in range(cols)]


def scores(rows: int, cols: int, base: float) -> list[CellScore]:
    return [CellScore(r, c, base + 10 * r + c, (r * cols + c) / (rows * cols)) for r in range(rows)
            for c in range(cols)]


def write(stores: Stores, region: str, generation: int, rows: int, cols: int, base: float, publish: bool) -> None:
    stores.regions.write_cells(region, generation, cells(rows, cols), unit_vectors(rows * cols, generation))
    stores.regions.save_pca(region, generation, pca())
    stores.regions.save_localizability(region, generation, REFERENCE, scores(rows, cols, base))
    if publish:
        stores.regions.publish_generation(region, generation, f"/r/{region}/g{generation}.tif")


def test_the_map_goes_with_its_generation_and_filters_by_bbox(stores: Stores) -> None:
    region = stores.regions.create_region("a", {}).id
    with pytest.raises(NotReady):
        stores.regions.localizability(region)
    write(stores, region, 1, 3, 4, base=100.0, publish=True)
    write(stores, region, 2, 2, 2, base=500.0, publish=False)  # being ingested: readers still see generation 1
    first = stores.regions.localizability(region)
    assert first.generation == 1 and first.reference == REFERENCE
    assert [(s.cell.row, s.cell.col) for s in first.cells] == [(r, c) for r in range(3) for c in range(4)]
    assert first.cells[5].predicted_error_m == pytest.approx(111.0) and first.cells[5].p_unique == pytest.approx(5 / 12)
    assert first.cells[5].cell.lat == pytest.approx(47.01) and first.cells[5].cell.lon == pytest.approx(-98.99)
    box = stores.regions.localizability(region, Bounds(-98.995, 47.005, -98.975, 47.025))
    assert [(s.cell.row, s.cell.col) for s in box.cells] == [(1, 1), (1, 2), (2, 1), (2, 2)]
    assert len(stores.regions.localizability(region, limit=5).cells) == 6  # limit + 1: the caller sees more
    stores.regions.publish_generation(region, 2, f"/r/{region}/g2.tif")
    second = stores.regions.localizability(region)
    assert second.generation == 2 and [s.predicted_error_m for s in second.cells] == [500.0, 501.0, 510.0, 511.0]
    for table in ("cell_localizability", "region_localizability"):
        assert run_sql(stores, f"SELECT DISTINCT generation FROM {table} WHERE region_id = ?", region) == [(2,)]


def test_a_generation_without_a_map_is_not_ready_and_clearing_or_deleting_removes_it(stores: Stores) -> None:
    old = stores.regions.create_region("old", {}).id
    stores.regions.write_cells(old, 1, cells(2, 2), unit_vectors(4, 1))
    stores.regions.save_pca(old, 1, pca())
    stores.regions.publish_generation(old, 1, "/r/old.tif")  # ingested before the map existed
    with pytest.raises(NotReady, match="no localizability map"):
        stores.regions.localizability(old)
    region = stores.regions.create_region("b", {}).id
    write(stores, region, 1, 2, 2, base=10.0, publish=True)
    write(stores, region, 2, 2, 2, base=20.0, publish=False)
    stores.regions.save_localizability(region, 2, REFERENCE, scores(2, 2, 30.0))  # a rerun replaces, not adds
    assert run_sql(stores, "SELECT COUNT(*) FROM cell_localizability WHERE region_id = ? AND generation = 2",
                   region) == [(4,)]
    stores.regions.clear_generation(region, 2)
    assert run_sql(stores, "SELECT COUNT(*) FROM cell_localizability WHERE region_id = ? AND generation = 2",
                   region) == [(0,)]
    assert len(stores.regions.localizability(region).cells) == 4
    stores.regions.delete_region(region)
    for table in ("cell_localizability", "region_localizability"):
        assert run_sql(stores, f"SELECT COUNT(*) FROM {table} WHERE region_id = ?", region) == [(0,)]


def test_a_measurement_replaces_the_published_map_only_while_its_generation_is_published(stores: Stores) -> None:
    region = stores.regions.create_region("c", {}).id
    write(stores, region, 1, 2, 2, base=10.0, publish=True)
    measured = LocalizabilityReference(430.0, 60.0, "localizability/dates-1+abc")
    stores.regions.save_localizability(region, 1, measured, scores(2, 2, 40.0), published_only=True)
    assert stores.regions.localizability(region).reference == measured
    write(stores, region, 2, 2, 2, base=20.0, publish=True)  # a re-ingest published meanwhile
    with pytest.raises(Conflict, match="no longer serves generation 1"):
        stores.regions.save_localizability(region, 1, measured, scores(2, 2, 50.0), published_only=True)
    assert run_sql(stores, "SELECT DISTINCT generation FROM cell_localizability WHERE region_id = ?", region) == [(2,)]
    with pytest.raises(Conflict):  # nor for a region deleted meanwhile
        stores.regions.save_localizability("gone", 1, measured, scores(2, 2, 50.0), published_only=True)
