"""Reading a published generation's localizability map: one statement for both backends (written with `?`,
passed through the database's dialect)."""

from __future__ import annotations

from typing import Any

from app.errors import NotReady
from app.store.dialect import Connection, Dialect
from app.store.models import Bounds, LocalizabilityMap, LocalizabilityReference, ScoredCell
from app.store.rows import CELL_COLUMNS, cell_from


def read_localizability(
    c: Connection, dialect: Dialect, region_id: str, generation: int, bbox: Bounds | None, limit: int | None,
) -> LocalizabilityMap:
    """The generation's localizability, of the cells whose centre lies in `bbox` (WGS84), row-major; at most
    `limit` + 1 cells; NotReady when the generation has none (ingested before the map existed). Run it inside
    one snapshot with the read of `generation`."""
    ref = dialect.run(c, "SELECT altitude_m, hfov_deg, model FROM region_localizability"
                      " WHERE region_id = ? AND generation = ?", (region_id, generation)).fetchone()
    if ref is None:
        raise NotReady(f"region {region_id!r} has no localizability map; re-ingest it to compute one")
    query = (f"SELECT {', '.join('c.' + k for k in CELL_COLUMNS.split(', '))}, l.predicted_error_m, l.p_unique"
             " FROM cells c JOIN cell_localizability l ON l.region_id = c.region_id"
             " AND l.generation = c.generation AND l.cell_row = c.cell_row AND l.cell_col = c.cell_col"
             " WHERE c.region_id = ? AND c.generation = ?")
    args: list[Any] = [region_id, generation]
    if bbox is not None:
        query += " AND c.lon >= ? AND c.lon <= ? AND c.lat >= ? AND c.lat <= ?"
        args += [bbox.west, bbox.east, bbox.south, bbox.north]
    query += " ORDER BY c.cell_row, c.cell_col"
    if limit is not None:
        query += " LIMIT ?"
        args.append(int(limit) + 1)
    rows = dialect.run(c, query, args).fetchall()
    cells = [ScoredCell(cell_from(r), float(r[8]), float(r[9])) for r in rows]
    return LocalizabilityMap(generation, LocalizabilityReference(float(ref[0]), float(ref[1]), str(ref[2])), cells)
