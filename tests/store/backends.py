"""Raw SQL for the store tests on either backend (the queries are written with `?` placeholders)."""

from __future__ import annotations

from typing import Any

from app.store import Stores


def run_sql(stores: Stores, query: str, *params: Any) -> list[tuple[Any, ...]]:
    """Run one statement in a transaction; its rows (none for a statement that returns none)."""
    if stores.db.backend == "postgresql":
        query = query.replace("?", "%s")
    with stores.db.tx() as c:
        cur = c.execute(query, params)
        return [tuple(r) for r in cur.fetchall()] if cur.description else []


def stored_vectors(stores: Stores, region_id: str | None = None, generation: int | None = None) -> int:
    """How many vectors are stored (of one region, of one generation of it)."""
    if stores.db.backend == "postgresql":  # the vectors are a column of the cells
        rows = run_sql(stores, "SELECT region_id, generation FROM cells")
    else:  # sqlite-vec rows, partitioned as '<region>/<generation>[/<inverted list>]'
        rows = [tuple(part.split("/")[:2]) for (part,) in run_sql(stores, "SELECT part FROM cell_vectors")]
    return sum(1 for region, gen in rows
               if region_id in (None, region) and (generation is None or int(gen) == generation))
