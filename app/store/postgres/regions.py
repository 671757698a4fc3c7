"""The PostgreSQL + pgvector implementation of the region store.

Cells and their vectors live in one table partitioned by region (`cells_<region id>`). A generation becomes
visible when `publish_generation` switches the region to it; the other generations' rows are deleted in that
transaction, so a reader's snapshot sees one whole generation and a superseded one finds nothing.

Search ranks by cosine distance, as the SQLite store does: exactly for a generation without IVF centroids
(small regions, see app.store.ivf) and for any row/col box; through a partial HNSW index of its partition for
a large generation (one with centroids), built when it is published, instead of probing inverted lists.
"""

from __future__ import annotations

import json
import logging
import uuid
from collections.abc import Sequence
from typing import Any

import numpy as np
import psycopg
from psycopg import sql
from psycopg.rows import dict_row

from app.errors import Conflict, NotFound, NotReady
from app.store.database import utcnow
from app.store.interfaces import LeaseLost
from app.store.models import (
    VECTOR_DIM,
    Bounds,
    Cell,
    CellScore,
    LocalizabilityMap,
    LocalizabilityReference,
    Neighbour,
    Pca,
    Region,
)
from app.store.postgres.database import Conn, PgDatabase
from app.store.postgres.vectors import decode
from app.store.rows import CELL_COLUMNS, cell_from, region_from
from app.store.sql_localizability import read_localizability

log = logging.getLogger("vnps.store")

LOCALIZABILITY_TABLES = ("cell_localizability", "region_localizability")
VECTOR_BATCH = 30_000  # cell ids per query
HNSW_M = 16
HNSW_EF_CONSTRUCTION = 64
HNSW_EF_SEARCH = 100  # candidates an index scan keeps (at least k)
INDEX_MEMORY = "512MB"  # maintenance_work_mem of an index build
DROP_LOCK_TIMEOUT = "5s"  # a superseded index a reader still holds is left for the next publish or clear


def partition(region_id: str) -> sql.Identifier:
    """The cells partition of a region."""
    return sql.Identifier(f"cells_{region_id}")


def index_name(region_id: str, generation: int) -> str:
    """The HNSW index of one large generation."""
    return f"cells_{region_id}_g{generation}_hnsw"


def hnsw_expressions(has_halfvec: bool) -> tuple[str, str]:
    """(indexed expression with its operator class, the ORDER BY that walks it) for `%(q)b` the query.

    With halfvec (pgvector >= 0.7) the index holds half-precision copies; distances reported stay exact."""
    if has_halfvec:
        cast = f"::halfvec({VECTOR_DIM})"
        return f"(embedding{cast}) halfvec_cosine_ops", f"embedding{cast} <=> %(q)b{cast}"
    return "embedding vector_cosine_ops", "embedding <=> %(q)b"


def knn_query(
    region_id: str, generation: int, query: np.ndarray, k: int, rows: tuple[int, int] | None,
    cols: tuple[int, int] | None, indexed: bool, has_halfvec: bool,
) -> tuple[str, dict[str, Any]]:
    """The k-NN statement and its arguments: rows of CELL_COLUMNS and the exact cosine distance.

    `indexed`: ordered as the generation's HNSW index walks (approximate, fast); else by an expression no
    index orders by, so the rows selected (one generation, or a box of it through the grid index) are
    ranked exactly."""
    args: dict[str, Any] = {"q": np.asarray(query, dtype=np.float32), "r": region_id, "g": int(generation),
                            "k": int(k)}
    where = "region_id = %(r)s AND generation = %(g)s"
    if rows is not None:
        where += " AND cell_row >= %(r0)s AND cell_row <= %(r1)s"
        args |= {"r0": int(rows[0]), "r1": int(rows[1])}
    if cols is not None:
        where += " AND cell_col >= %(c0)s AND cell_col <= %(c1)s"
        args |= {"c0": int(cols[0]), "c1": int(cols[1])}
    order = hnsw_expressions(has_halfvec)[1] if indexed else "(embedding <=> %(q)b) + 0"
    return f"SELECT {CELL_COLUMNS}, embedding <=> %(q)b FROM cells WHERE {where} ORDER BY {order} LIMIT %(k)s", args


class PgRegionStore:
    """Regions, cells, PCA and vectors in PostgreSQL with pgvector."""

    def __init__(self, db: PgDatabase, index_memory: str = INDEX_MEMORY) -> None:
        self.db = db
        self.index_memory = index_memory  # maintenance_work_mem of its index builds
        self._indexed: dict[tuple[str, int], bool] = {}

    def create_region(self, name: str, params: dict[str, Any], ground_elevation_m: float | None = None) -> Region:
        """Insert a new region in state `pending`, with its (empty) cells partition."""
        now = utcnow()
        region_id = uuid.uuid4().hex[:12]
        with self.db.tx() as c:
            c.execute(
                "INSERT INTO regions (id, name, state, params, created_at, updated_at, ground_elevation_m)"
                " VALUES (%s, %s, 'pending', %s, %s, %s, %s)",
                (region_id, name, json.dumps(params), now, now, ground_elevation_m),
            )
            c.execute(sql.SQL("CREATE TABLE {} (LIKE cells INCLUDING DEFAULTS)").format(partition(region_id)))
            c.execute(sql.SQL("ALTER TABLE cells ATTACH PARTITION {} FOR VALUES IN ({})").format(
                partition(region_id), sql.Literal(region_id)))  # takes no lock that readers or writers wait on
        return self.get_region(region_id)

    def set_ground_elevation(self, region_id: str, ground_elevation_m: float | None) -> Region:
        """Set (or with None, forget) the elevation of the region's ground above mean sea level."""
        with self.db.tx() as c:
            if c.execute("UPDATE regions SET ground_elevation_m = %s, updated_at = %s WHERE id = %s",
                         (ground_elevation_m, utcnow(), region_id)).rowcount == 0:
                raise NotFound(f"region {region_id!r} does not exist")
        return self.get_region(region_id)

    def get_region(self, region_id: str) -> Region:
        """The region, or NotFound."""
        with self.db.read() as c:
            row = c.cursor(row_factory=dict_row).execute("SELECT * FROM regions WHERE id = %s", (region_id,)).fetchone()
        if row is None:
            raise NotFound(f"region {region_id!r} does not exist")
        return region_from(row)

    def list_regions(self) -> list[Region]:
        """All regions, newest first."""
        with self.db.read() as c:
            rows = c.cursor(row_factory=dict_row).execute(
                "SELECT * FROM regions ORDER BY created_at DESC, seq DESC").fetchall()
        return [region_from(r) for r in rows]

    def counts(self) -> dict[str, int]:
        """Regions by state."""
        with self.db.read() as c:
            rows = c.execute("SELECT state, COUNT(*) FROM regions GROUP BY state").fetchall()
        return {r[0]: int(r[1]) for r in rows}

    def delete_region(self, region_id: str) -> None:
        """Remove the region with its PCA and jobs, then its cells partition."""
        self.get_region(region_id)
        with self.db.tx() as c:
            c.execute("DELETE FROM region_pca WHERE region_id = %s", (region_id,))
            c.execute("DELETE FROM region_ivf WHERE region_id = %s", (region_id,))
            for table in LOCALIZABILITY_TABLES:
                c.execute(sql.SQL("DELETE FROM {} WHERE region_id = %s").format(sql.Identifier(table)), (region_id,))
            c.execute("DELETE FROM jobs WHERE region_id = %s", (region_id,))
            c.execute("DELETE FROM regions WHERE id = %s", (region_id,))
        for key in [k for k in self._indexed if k[0] == region_id]:
            self._indexed.pop(key, None)
        self._drop_orphan_partitions()

    def _drop_orphan_partitions(self) -> None:
        """Detach and drop every cells partition whose region is gone (this one's, and any a crash left).

        DETACH ... CONCURRENTLY waits for the transactions that may still read the partition without making
        anyone wait (a plain DROP would lock the whole cells table meanwhile); FINALIZE completes one that
        was interrupted."""
        with self.db.read() as c:
            orphans = c.execute(
                "SELECT t.relname, t.relispartition, COALESCE(i.inhdetachpending, false) FROM pg_class t"
                " LEFT JOIN pg_inherits i ON i.inhrelid = t.oid"
                " WHERE t.relkind = 'r' AND t.relnamespace = current_schema()::regnamespace"
                " AND t.relname LIKE 'cells\\_%%'"
                " AND NOT EXISTS (SELECT 1 FROM regions r WHERE 'cells_' || r.id = t.relname)", ()
            ).fetchall()
            for name, attached, pending in orphans:
                if attached:
                    how = "FINALIZE" if pending else "CONCURRENTLY"
                    c.execute(sql.SQL("ALTER TABLE cells DETACH PARTITION {} " + how).format(sql.Identifier(name)))
                c.execute(sql.SQL("DROP TABLE IF EXISTS {}").format(sql.Identifier(name)))

    def set_region_state(self, region_id: str, state: str, error: str | None = None) -> None:
        """Move the region to `state` (the published generation, if any, stays readable)."""
        with self.db.tx() as c:
            c.execute("UPDATE regions SET state = %s, error = %s, updated_at = %s WHERE id = %s",
                      (state, error, utcnow(), region_id))

    def set_region_layout(
        self, region_id: str, *, crs: str, bounds: Bounds, gsd_m: float, cell_size_m: float, stride_m: float
    ) -> None:
        """Record the working CRS, footprint and grid of the generation being ingested."""
        with self.db.tx() as c:
            self._update_layout(
                c, region_id, crs=crs, bounds=bounds, gsd_m=gsd_m, cell_size_m=cell_size_m, stride_m=stride_m
            )

    @staticmethod
    def _update_layout(
        c: Conn, region_id: str, *, crs: str, bounds: Bounds, gsd_m: float, cell_size_m: float, stride_m: float,
    ) -> None:
        c.execute(
            "UPDATE regions SET crs = %s, west = %s, south = %s, east = %s, north = %s, gsd_m = %s,"
            " cell_size_m = %s, stride_m = %s, updated_at = %s WHERE id = %s",
            (crs, bounds.west, bounds.south, bounds.east, bounds.north, gsd_m, cell_size_m, stride_m,
             utcnow(), region_id),
        )

    def clear_generation(self, region_id: str, generation: int) -> None:
        """Delete every cell, vector, PCA and index of one (unpublished or superseded) generation."""
        with self.db.tx() as c:
            c.execute("DELETE FROM cells WHERE region_id = %s AND generation = %s", (region_id, generation))
            c.execute("DELETE FROM region_pca WHERE region_id = %s AND generation = %s", (region_id, generation))
            c.execute("DELETE FROM region_ivf WHERE region_id = %s AND generation = %s", (region_id, generation))
            for table in LOCALIZABILITY_TABLES:
                c.execute(sql.SQL("DELETE FROM {} WHERE region_id = %s AND generation = %s").format(
                    sql.Identifier(table)), (region_id, generation))
        self._indexed.pop((region_id, generation), None)
        self._drop_indexes(region_id, keep=None, only=generation)

    def save_ivf(self, region_id: str, generation: int, centroids: np.ndarray) -> None:
        """Mark one generation as large (its k-means centroids are kept): it is indexed with HNSW at publish."""
        cents = np.ascontiguousarray(centroids, dtype=np.float32)
        with self.db.tx() as c:
            c.execute(
                "INSERT INTO region_ivf VALUES (%s, %s, %s, %s) ON CONFLICT (region_id, generation)"
                " DO UPDATE SET lists = EXCLUDED.lists, centroids = EXCLUDED.centroids",
                (region_id, generation, len(cents), cents.tobytes()),
            )

    def write_cells(
        self, region_id: str, generation: int, cells: Sequence[Cell], vectors: np.ndarray,
        lists: Sequence[int] | np.ndarray | None = None,
    ) -> None:
        """Insert cells and their stored vectors (N x VECTOR_DIM) in one transaction (COPY, binary).

        `lists` (the cells' inverted lists) is accepted for the interface; HNSW needs no lists."""
        vectors = np.ascontiguousarray(vectors, dtype=np.float32)
        if vectors.shape != (len(cells), VECTOR_DIM):
            raise ValueError(f"vectors must be {len(cells)} x {VECTOR_DIM}, got {vectors.shape}")
        with self.db.tx() as c, c.cursor().copy(
            "COPY cells (region_id, generation, cell_row, cell_col, x, y, lat, lon, norm, embedding)"
            " FROM STDIN (FORMAT BINARY)"
        ) as copy:
            copy.set_types(["text", "int4", "int4", "int4", "float8", "float8", "float8", "float8", "float8",
                            self.db.vector_oid])
            for cell, vec in zip(cells, vectors, strict=True):
                copy.write_row((region_id, generation, cell.row, cell.col, cell.x, cell.y, cell.lat, cell.lon,
                                cell.norm, vec))

    def save_pca(self, region_id: str, generation: int, pca: Pca) -> None:
        """Store the PCA fitted for one generation."""
        mean = np.asarray(pca.mean, dtype=np.float32)
        comps = np.asarray(pca.components, dtype=np.float32)
        with self.db.tx() as c:
            c.execute(
                "INSERT INTO region_pca VALUES (%s, %s, %s, %s, %s, %s, %s) ON CONFLICT (region_id, generation)"
                " DO UPDATE SET input_dim = EXCLUDED.input_dim, output_dim = EXCLUDED.output_dim,"
                " mean = EXCLUDED.mean, components = EXCLUDED.components, explained = EXCLUDED.explained",
                (region_id, generation, comps.shape[1], comps.shape[0], mean.tobytes(), comps.tobytes(),
                 float(pca.explained)),
            )

    def publish_generation(
        self, region_id: str, generation: int, raster_path: str, layout: dict[str, Any] | None = None,
        model_dir: str | None = None, model_version: str | None = None, params: dict[str, Any] | None = None,
        lease: tuple[str, str | None] | None = None,
    ) -> Region:
        """Atomically make `generation` the one readers see, mark the region ready, drop the others.

        A large generation's HNSW index is built first, outside the switch (readers keep the published one
        meanwhile). `params`, `lease`, `layout`, `model_dir` and `model_version` as in the SQLite store."""
        served = self.get_region(region_id).generation
        if served >= generation:  # checked again in the switch; this spares building an index for nothing
            raise Conflict(f"region {region_id!r} already serves generation {served}; {generation} is superseded")
        self._build_index(region_id, generation)
        with self.db.tx() as c:
            if lease is not None and c.execute(
                "UPDATE jobs SET updated_at = %s WHERE id = %s AND worker_id = %s AND state = 'running'",
                (utcnow(), lease[0], lease[1]),
            ).rowcount == 0:
                raise LeaseLost(f"job {lease[0]} is no longer held by {lease[1]}; not publishing")
            old = c.execute("SELECT generation FROM regions WHERE id = %s FOR UPDATE", (region_id,)).fetchone()
            if old is None:
                raise NotFound(f"region {region_id!r} does not exist")
            if old[0] >= generation:  # a newer job published first: never go back
                raise Conflict(f"region {region_id!r} already serves generation {old[0]}; {generation} is superseded")
            if layout is not None:
                self._update_layout(c, region_id, **layout)
            count = c.execute("SELECT COUNT(*) FROM cells WHERE region_id = %s AND generation = %s",
                              (region_id, generation)).fetchone()
            c.execute(
                "UPDATE regions SET generation = %s, cells = %s, raster_path = %s, model_dir = %s, model_version = %s,"
                " state = 'ready', error = NULL, updated_at = %s WHERE id = %s",
                (generation, int(count[0]) if count else 0, raster_path, model_dir, model_version, utcnow(), region_id),
            )
            if params is not None:
                c.execute("UPDATE regions SET params = %s WHERE id = %s", (json.dumps(params), region_id))
            for table in ("cells", "region_pca", "region_ivf", *LOCALIZABILITY_TABLES):
                c.execute(sql.SQL("DELETE FROM {} WHERE region_id = %s AND generation != %s").format(
                    sql.Identifier(table)), (region_id, generation))
        self._drop_indexes(region_id, keep=generation)
        return self.get_region(region_id)

    def _build_index(self, region_id: str, generation: int) -> None:
        """HNSW-index a large generation's partition rows (idempotent); refresh the partition's statistics."""
        with self.db.read() as c:
            large = c.execute("SELECT 1 FROM region_ivf WHERE region_id = %s AND generation = %s",
                              (region_id, generation)).fetchone() is not None
        with self.db.tx() as c:
            if large:
                indexed, _ = hnsw_expressions(self.db.has_halfvec)
                c.execute(sql.SQL("SET LOCAL maintenance_work_mem = {}").format(sql.Literal(self.index_memory)))
                c.execute(sql.SQL(
                    "CREATE INDEX IF NOT EXISTS {} ON {} USING hnsw (" + indexed + ")"
                    " WITH (m = {}, ef_construction = {}) WHERE generation = {}"
                ).format(sql.Identifier(index_name(region_id, generation)), partition(region_id),
                         sql.Literal(HNSW_M), sql.Literal(HNSW_EF_CONSTRUCTION), sql.Literal(generation)))
            c.execute(sql.SQL("ANALYZE {}").format(partition(region_id)))

    def _drop_indexes(self, region_id: str, keep: int | None, only: int | None = None) -> None:
        """Drop the region's HNSW indexes but `keep`'s (or just `only`'s); one a reader holds is left for later."""
        with self.db.read() as c:
            names = [r[0] for r in c.execute(
                "SELECT indexname FROM pg_indexes WHERE tablename = %s AND indexname LIKE %s",
                (f"cells_{region_id}", f"cells\\_{region_id}\\_g%\\_hnsw"),
            ).fetchall()]
        wanted = {index_name(region_id, only)} if only is not None else set(names) - {index_name(region_id, keep or 0)}
        for name in sorted(set(names) & wanted):
            with self.db.read() as c:  # autocommit: CONCURRENTLY waits for readers without blocking anyone
                try:
                    c.execute(sql.SQL("SET lock_timeout = {}").format(sql.Literal(DROP_LOCK_TIMEOUT)))
                    c.execute(sql.SQL("DROP INDEX CONCURRENTLY IF EXISTS {}").format(sql.Identifier(name)))
                except psycopg.errors.LockNotAvailable:
                    log.warning("index %s is in use; it is dropped at the region's next publish", name)
                finally:
                    c.execute("RESET lock_timeout")

    def _published(self, region_id: str) -> Region:
        region = self.get_region(region_id)
        if region.generation == 0:
            raise NotReady(f"region {region_id!r} is {region.state}, not ready yet")
        return region

    def load_pca(self, region_id: str) -> Pca:
        """The PCA of the published generation."""
        with self.db.snapshot() as c:  # one snapshot: a publish cannot slip in between
            region = self._published(region_id)
            row = c.execute(
                "SELECT input_dim, output_dim, mean, components, explained FROM region_pca"
                " WHERE region_id = %s AND generation = %s",
                (region_id, region.generation),
            ).fetchone()
        if row is None:
            raise NotReady(f"region {region_id!r} has no PCA")
        mean = np.frombuffer(row[2], dtype=np.float32)
        comps = np.frombuffer(row[3], dtype=np.float32).reshape(row[1], row[0])
        return Pca(mean=mean, components=comps, explained=row[4])

    def _is_large(self, c: Conn, region_id: str, generation: int) -> bool:
        """Whether the generation has IVF centroids (so an HNSW index), cached by (region, generation)."""
        key = (region_id, generation)
        if key not in self._indexed:
            for old in [k for k in list(self._indexed) if k[0] == region_id and k[1] < generation]:
                self._indexed.pop(old, None)  # superseded generations are not searched again
            self._indexed[key] = c.execute("SELECT 1 FROM region_ivf WHERE region_id = %s AND generation = %s",
                                           key).fetchone() is not None
        return self._indexed[key]

    def search(
        self,
        region_id: str,
        generation: int,
        query: np.ndarray,
        k: int,
        rows: tuple[int, int] | None = None,
        cols: tuple[int, int] | None = None,
    ) -> list[Neighbour]:
        """The k nearest cells (cosine) of one generation, optionally inside a row/col box.

        The caller names the generation (the one its PCA and cells were loaded for); the regions table is
        not read, so a publish cannot switch generations under a caller. A superseded generation finds nothing.
        """
        if generation <= 0:
            raise NotReady(f"region {region_id!r} has no published generation to search")
        with self.db.read() as c:
            indexed = rows is None and cols is None and self._is_large(c, region_id, generation)
        statement = knn_query(region_id, generation, query, k, rows, cols, indexed, self.db.has_halfvec)
        with self.db.tx() if indexed else self.db.read() as c:  # one statement; the index's knob set for it
            if indexed:
                c.execute("SELECT set_config('hnsw.ef_search', %s, true)", (str(max(HNSW_EF_SEARCH, int(k))),))
            found = c.execute(*statement).fetchall()
        found.sort(key=lambda h: h[8])
        return [Neighbour(cell_from(h), float(h[8])) for h in found]

    def cells(self, region_id: str) -> list[Cell]:
        """Every cell of the published generation, in row-major order."""
        with self.db.snapshot() as c:  # one snapshot: a publish cannot slip in between
            region = self._published(region_id)
            rows = c.execute(
                f"SELECT {CELL_COLUMNS} FROM cells WHERE region_id = %s AND generation = %s ORDER BY cell_row, cell_col",
                (region_id, region.generation),
            ).fetchall()
        return [cell_from(r) for r in rows]

    def cell_vectors(self, region_id: str, cell_ids: Sequence[int]) -> np.ndarray:
        """Stored vectors of the region's given cells (in the given order), len(cell_ids) x VECTOR_DIM."""
        if not cell_ids:
            return np.zeros((0, VECTOR_DIM), np.float32)
        ids = [int(i) for i in cell_ids]
        out = np.empty((len(ids), VECTOR_DIM), np.float32)
        where = {cid: i for i, cid in enumerate(ids)}
        found = np.zeros(len(ids), bool)
        for start in range(0, len(ids), VECTOR_BATCH):
            batch = ids[start : start + VECTOR_BATCH]
            with self.db.read() as c:
                rows = c.cursor(binary=True).execute(
                    "SELECT id, embedding FROM cells WHERE region_id = %s AND id = ANY(%s)", (region_id, batch)
                ).fetchall()
            if rows:
                index = [where[r[0]] for r in rows]
                out[index] = decode([r[1] for r in rows], VECTOR_DIM)
                found[index] = True
        if not found.all():
            missing = [ids[i] for i in np.flatnonzero(~found)[:5]]
            raise NotFound(f"cells {missing} have no vectors")
        return out

    def save_localizability(
        self, region_id: str, generation: int, reference: LocalizabilityReference, scores: Sequence[CellScore],
        published_only: bool = False,
    ) -> None:
        """Store (replace) one generation's localizability map; it goes with its generation. `published_only`:
        only while that generation is the published one (Conflict otherwise, nothing written)."""
        with self.db.tx() as c:
            if published_only:
                row = c.execute("SELECT generation FROM regions WHERE id = %s FOR UPDATE", (region_id,)).fetchone()
                if row is None or int(row[0]) != generation:
                    raise Conflict(f"region {region_id!r} no longer serves generation {generation}")
            for table in LOCALIZABILITY_TABLES:
                c.execute(sql.SQL("DELETE FROM {} WHERE region_id = %s AND generation = %s").format(
                    sql.Identifier(table)), (region_id, generation))
            c.execute("INSERT INTO region_localizability VALUES (%s, %s, %s, %s, %s)",
                      (region_id, generation, reference.altitude_m, reference.hfov_deg, reference.model))
            with c.cursor().copy("COPY cell_localizability (region_id, generation, cell_row, cell_col,"
                                 " predicted_error_m, p_unique) FROM STDIN") as copy:
                for s in scores:
                    copy.write_row((region_id, generation, s.row, s.col, s.predicted_error_m, s.p_unique))

    def localizability(
        self, region_id: str, bbox: Bounds | None = None, limit: int | None = None,
    ) -> LocalizabilityMap:
        """The published generation's localizability, of the cells whose centre lies in `bbox` (WGS84), row-major;
        at most `limit` + 1 cells; NotReady when the generation has none (ingested before the map existed)."""
        with self.db.snapshot() as c:  # one snapshot: a publish cannot slip in between
            region = self._published(region_id)
            return read_localizability(c, self.db.dialect, region_id, region.generation, bbox, limit)
