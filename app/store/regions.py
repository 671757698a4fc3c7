"""The sqlite-vec implementation of the region store."""

from __future__ import annotations

import json
import sqlite3
import uuid
from collections.abc import Sequence
from typing import Any

import numpy as np

from app.errors import Conflict, NotFound, NotReady
from app.store.database import Database, utcnow
from app.store.interfaces import LeaseLost
from app.store.ivf import probe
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
from app.store.rows import CELL_COLUMNS, cell_from, region_from
from app.store.sql_localizability import read_localizability

LOCALIZABILITY_TABLES = ("cell_localizability", "region_localizability")
VECTOR_BATCH = 30_000  # cell ids per query: under SQLite's variable limit (32,766 by default since 3.32)


def _part(region_id: str, generation: int, ivf_list: int | None = None) -> str:
    """The cell_vectors partition of a generation (or of one inverted list of it)."""
    return f"{region_id}/{generation}" if ivf_list is None else f"{region_id}/{generation}/{ivf_list}"


class SqliteRegionStore:
    """Regions, cells, PCA and vectors in one SQLite file with sqlite-vec."""

    def __init__(self, db: Database) -> None:
        self.db = db
        self._ivf_cache: dict[tuple[str, int], np.ndarray | None] = {}

    def create_region(self, name: str, params: dict[str, Any], ground_elevation_m: float | None = None) -> Region:
        """Insert a new region in state `pending`."""
        now = utcnow()
        region_id = uuid.uuid4().hex[:12]
        with self.db.tx() as c:
            c.execute(
                "INSERT INTO regions (id, name, state, params, created_at, updated_at, ground_elevation_m)"
                " VALUES (?, ?, 'pending', ?, ?, ?, ?)",
                (region_id, name, json.dumps(params), now, now, ground_elevation_m),
            )
        return self.get_region(region_id)

    def set_ground_elevation(self, region_id: str, ground_elevation_m: float | None) -> Region:
        """Set (or with None, forget) the elevation of the region's ground above mean sea level."""
        with self.db.tx() as c:
            if c.execute("UPDATE regions SET ground_elevation_m = ?, updated_at = ? WHERE id = ?",
                         (ground_elevation_m, utcnow(), region_id)).rowcount == 0:
                raise NotFound(f"region {region_id!r} does not exist")
        return self.get_region(region_id)

    def get_region(self, region_id: str) -> Region:
        """The region, or NotFound."""
        with self.db.read() as c:
            row = c.execute("SELECT * FROM regions WHERE id = ?", (region_id,)).fetchone()
        if row is None:
            raise NotFound(f"region {region_id!r} does not exist")
        return region_from(row)

    def list_regions(self) -> list[Region]:
        """All regions, newest first."""
        with self.db.read() as c:
            rows = c.execute("SELECT * FROM regions ORDER BY created_at DESC, rowid DESC").fetchall()
        return [region_from(r) for r in rows]

    def counts(self) -> dict[str, int]:
        """Regions by state."""
        with self.db.read() as c:
            rows = c.execute("SELECT state, COUNT(*) FROM regions GROUP BY state").fetchall()
        return {r[0]: int(r[1]) for r in rows}

    def delete_region(self, region_id: str) -> None:
        """Remove the region with its cells, vectors, PCA and jobs."""
        self.get_region(region_id)
        with self.db.tx() as c:
            c.execute(
                "DELETE FROM cell_vectors WHERE cell_id IN (SELECT id FROM cells WHERE region_id = ?)", (region_id,)
            )
            c.execute("DELETE FROM cells WHERE region_id = ?", (region_id,))
            c.execute("DELETE FROM region_pca WHERE region_id = ?", (region_id,))
            for table in LOCALIZABILITY_TABLES:
                c.execute(f"DELETE FROM {table} WHERE region_id = ?", (region_id,))
            c.execute("DELETE FROM jobs WHERE region_id = ?", (region_id,))
            c.execute("DELETE FROM regions WHERE id = ?", (region_id,))

    def set_region_state(self, region_id: str, state: str, error: str | None = None) -> None:
        """Move the region to `state` (the published generation, if any, stays readable)."""
        with self.db.tx() as c:
            c.execute(
                "UPDATE regions SET state = ?, error = ?, updated_at = ? WHERE id = ?",
                (state, error, utcnow(), region_id),
            )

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
        c: sqlite3.Connection, region_id: str, *, crs: str, bounds: Bounds, gsd_m: float, cell_size_m: float,
        stride_m: float,
    ) -> None:
        c.execute(
            "UPDATE regions SET crs = ?, west = ?, south = ?, east = ?, north = ?, gsd_m = ?,"
            " cell_size_m = ?, stride_m = ?, updated_at = ? WHERE id = ?",
            (crs, bounds.west, bounds.south, bounds.east, bounds.north, gsd_m, cell_size_m, stride_m,
             utcnow(), region_id),
        )

    def clear_generation(self, region_id: str, generation: int) -> None:
        """Delete every cell, vector and PCA of one (unpublished or superseded) generation."""
        with self.db.tx() as c:
            c.execute(
                "DELETE FROM cell_vectors WHERE cell_id IN (SELECT id FROM cells WHERE region_id = ? AND generation = ?)",
                (region_id, generation),
            )
            c.execute("DELETE FROM cells WHERE region_id = ? AND generation = ?", (region_id, generation))
            c.execute("DELETE FROM region_pca WHERE region_id = ? AND generation = ?", (region_id, generation))
            c.execute("DELETE FROM region_ivf WHERE region_id = ? AND generation = ?", (region_id, generation))
            for table in LOCALIZABILITY_TABLES:
                c.execute(f"DELETE FROM {table} WHERE region_id = ? AND generation = ?", (region_id, generation))

    def save_ivf(self, region_id: str, generation: int, centroids: np.ndarray) -> None:
        """Store the inverted-file centroids of one generation (its cells were written with `lists`)."""
        cents = np.ascontiguousarray(centroids, dtype=np.float32)
        with self.db.tx() as c:
            c.execute("INSERT OR REPLACE INTO region_ivf VALUES (?, ?, ?, ?)",
                      (region_id, generation, len(cents), cents.tobytes()))

    def _centroids(self, c: sqlite3.Connection, region_id: str, generation: int) -> np.ndarray | None:
        """The IVF centroids of one generation (None: searched exhaustively), cached by (region, generation)."""
        key = (region_id, generation)
        if key not in self._ivf_cache:
            row = c.execute("SELECT lists, centroids FROM region_ivf WHERE region_id = ? AND generation = ?",
                            key).fetchone()
            for old in [k for k in list(self._ivf_cache) if k[0] == region_id and k[1] < generation]:
                self._ivf_cache.pop(old, None)  # superseded generations are not searched again
            self._ivf_cache[key] = None if row is None else np.frombuffer(row[1], np.float32).reshape(row[0], -1)
        return self._ivf_cache[key]

    def write_cells(
        self, region_id: str, generation: int, cells: Sequence[Cell], vectors: np.ndarray,
        lists: Sequence[int] | np.ndarray | None = None,
    ) -> None:
        """Insert cells and their stored vectors (N x VECTOR_DIM) in one transaction.

        `lists` gives each cell's inverted list when the region has an IVF index (see save_ivf).
        """
        vectors = np.ascontiguousarray(vectors, dtype=np.float32)
        if vectors.shape != (len(cells), VECTOR_DIM):
            raise ValueError(f"vectors must be {len(cells)} x {VECTOR_DIM}, got {vectors.shape}")
        parts = [_part(region_id, generation)] * len(cells) if lists is None else [
            _part(region_id, generation, int(i)) for i in lists]
        with self.db.tx() as c:
            for cell, vec, part in zip(cells, vectors, parts, strict=True):
                cur = c.execute(
                    "INSERT INTO cells (region_id, generation, cell_row, cell_col, x, y, lat, lon, norm)"
                    " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (region_id, generation, cell.row, cell.col, cell.x, cell.y, cell.lat, cell.lon, cell.norm),
                )
                c.execute(
                    "INSERT INTO cell_vectors (cell_id, part, embedding, cell_row, cell_col) VALUES (?, ?, ?, ?, ?)",
                    (cur.lastrowid, part, vec.tobytes(), cell.row, cell.col),
                )

    def save_pca(self, region_id: str, generation: int, pca: Pca) -> None:
        """Store the PCA fitted for one generation."""
        mean = np.asarray(pca.mean, dtype=np.float32)
        comps = np.asarray(pca.components, dtype=np.float32)
        with self.db.tx() as c:
            c.execute(
                "INSERT OR REPLACE INTO region_pca VALUES (?, ?, ?, ?, ?, ?, ?)",
                (region_id, generation, comps.shape[1], comps.shape[0], mean.tobytes(), comps.tobytes(),
                 float(pca.explained)),
            )

    def publish_generation(
        self, region_id: str, generation: int, raster_path: str, layout: dict[str, Any] | None = None,
        model_dir: str | None = None, model_version: str | None = None, params: dict[str, Any] | None = None,
        lease: tuple[str, str | None] | None = None,
    ) -> Region:
        """Atomically make `generation` the one readers see, mark the region ready, drop older ones.

        `params` (the requested grid fields and altitudes a re-ingest used) replace the region's.
        `lease` = (job id, worker id): publish only while that worker still holds that job (LeaseLost).

        `layout` (crs, bounds, gsd_m, cell_size_m, stride_m), `model_dir` (the encoder pair the
        generation's vectors were made with; None = the service default) and `model_version` (that
        pair's version) switch in the same transaction.
        """
        with self.db.tx() as c:
            if lease is not None and c.execute(
                "UPDATE jobs SET updated_at = ? WHERE id = ? AND worker_id = ? AND state = 'running'",
                (utcnow(), lease[0], lease[1]),
            ).rowcount == 0:
                raise LeaseLost(f"job {lease[0]} is no longer held by {lease[1]}; not publishing")
            if layout is not None:
                self._update_layout(c, region_id, **layout)
            count = c.execute(
                "SELECT COUNT(*) FROM cells WHERE region_id = ? AND generation = ?", (region_id, generation)
            ).fetchone()[0]
            old = c.execute("SELECT generation FROM regions WHERE id = ?", (region_id,)).fetchone()
            if old is None:
                raise NotFound(f"region {region_id!r} does not exist")
            if old[0] >= generation:  # a newer job published first: never go back
                raise Conflict(f"region {region_id!r} already serves generation {old[0]}; {generation} is superseded")
            c.execute(
                "UPDATE regions SET generation = ?, cells = ?, raster_path = ?, model_dir = ?, model_version = ?,"
                " state = 'ready', error = NULL, updated_at = ? WHERE id = ?",
                (generation, count, raster_path, model_dir, model_version, utcnow(), region_id),
            )
            if params is not None:
                c.execute("UPDATE regions SET params = ? WHERE id = ?", (json.dumps(params), region_id))
            c.execute(
                "DELETE FROM cell_vectors WHERE cell_id IN (SELECT id FROM cells WHERE region_id = ? AND generation != ?)",
                (region_id, generation),
            )
            c.execute("DELETE FROM cells WHERE region_id = ? AND generation != ?", (region_id, generation))
            c.execute("DELETE FROM region_pca WHERE region_id = ? AND generation != ?", (region_id, generation))
            c.execute("DELETE FROM region_ivf WHERE region_id = ? AND generation != ?", (region_id, generation))
            for table in LOCALIZABILITY_TABLES:
                c.execute(f"DELETE FROM {table} WHERE region_id = ? AND generation != ?", (region_id, generation))
        return self.get_region(region_id)

    def _published(self, region_id: str) -> Region:
        region = self.get_region(region_id)
        if region.generation == 0:
            raise NotReady(f"region {region_id!r} is {region.state}, not ready yet")
        return region

    def load_pca(self, region_id: str) -> Pca:
        """The PCA of the published generation."""
        with self.db.tx(immediate=False) as c:  # one snapshot: a publish cannot slip in between
            region = self._published(region_id)
            row = c.execute(
                "SELECT input_dim, output_dim, mean, components, explained FROM region_pca"
                " WHERE region_id = ? AND generation = ?",
                (region_id, region.generation),
            ).fetchone()
        if row is None:
            raise NotReady(f"region {region_id!r} has no PCA")
        mean = np.frombuffer(row[2], dtype=np.float32)
        comps = np.frombuffer(row[3], dtype=np.float32).reshape(row[1], row[0])
        return Pca(mean=mean, components=comps, explained=row[4])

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
        q = np.asarray(query, dtype=np.float32)
        with self.db.tx(immediate=False) as c:  # one snapshot: the vectors and their cells agree
            centroids = self._centroids(c, region_id, generation)
            parts = [_part(region_id, generation)] if centroids is None else [
                _part(region_id, generation, i) for i in probe(q, centroids)]
            sql = "SELECT cell_id, distance FROM cell_vectors WHERE embedding MATCH ? AND k = ? AND part = ?"
            filters: list[Any] = []
            if rows is not None:
                sql += " AND cell_row >= ? AND cell_row <= ?"
                filters += list(rows)
            if cols is not None:
                sql += " AND cell_col >= ? AND cell_col <= ?"
                filters += list(cols)
            hits = sorted(
                (hit for part in parts for hit in c.execute(sql, [q.tobytes(), int(k), part, *filters]).fetchall()),
                key=lambda h: h[1],
            )[:k]
            if not hits:
                return []
            ids = [h[0] for h in hits]
            marks = ",".join("?" * len(ids))
            by_id = {
                r[0]: cell_from(r)
                for r in c.execute(f"SELECT {CELL_COLUMNS} FROM cells WHERE id IN ({marks})", ids).fetchall()
            }
        return [Neighbour(by_id[cid], float(dist)) for cid, dist in hits if cid in by_id]

    def cells(self, region_id: str) -> list[Cell]:
        """Every cell of the published generation, in row-major order."""
        with self.db.tx(immediate=False) as c:  # one snapshot: a publish cannot slip in between
            region = self._published(region_id)
            rows = c.execute(
                f"SELECT {CELL_COLUMNS} FROM cells WHERE region_id = ? AND generation = ? ORDER BY cell_row, cell_col",
                (region_id, region.generation),
            ).fetchall()
        return [cell_from(r) for r in rows]

    def cell_vectors(self, region_id: str, cell_ids: Sequence[int]) -> np.ndarray:
        """Stored vectors of the given cells (in the given order), len(cell_ids) x VECTOR_DIM.

        Read in batches of `VECTOR_BATCH` ids: any number of cells, whatever SQLite's variable limit.
        """
        if not cell_ids:
            return np.zeros((0, VECTOR_DIM), np.float32)
        ids = list(cell_ids)
        out = np.empty((len(ids), VECTOR_DIM), np.float32)
        where = {cid: i for i, cid in enumerate(ids)}
        found = np.zeros(len(ids), bool)
        for start in range(0, len(ids), VECTOR_BATCH):
            batch = ids[start : start + VECTOR_BATCH]
            marks = ",".join("?" * len(batch))
            with self.db.read() as c:
                rows = c.execute(f"SELECT cell_id, embedding FROM cell_vectors WHERE cell_id IN ({marks})", batch).fetchall()
            for cid, blob in rows:
                i = where[cid]
                out[i] = np.frombuffer(blob, dtype=np.float32)
                found[i] = True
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
                row = c.execute("SELECT generation FROM regions WHERE id = ?", (region_id,)).fetchone()
                if row is None or int(row[0]) != generation:
                    raise Conflict(f"region {region_id!r} no longer serves generation {generation}")
            for table in LOCALIZABILITY_TABLES:
                c.execute(f"DELETE FROM {table} WHERE region_id = ? AND generation = ?", (region_id, generation))
            c.execute("INSERT INTO region_localizability VALUES (?, ?, ?, ?, ?)",
                      (region_id, generation, reference.altitude_m, reference.hfov_deg, reference.model))
            c.executemany(
                "INSERT INTO cell_localizability VALUES (?, ?, ?, ?, ?, ?)",
                [(region_id, generation, s.row, s.col, s.predicted_error_m, s.p_unique) for s in scores],
            )

    def localizability(
        self, region_id: str, bbox: Bounds | None = None, limit: int | None = None,
    ) -> LocalizabilityMap:
        """The published generation's localizability, of the cells whose centre lies in `bbox` (WGS84), row-major;
        at most `limit` + 1 cells; NotReady when the generation has none (ingested before the map existed)."""
        with self.db.tx(immediate=False) as c:  # one snapshot: a publish cannot slip in between
            region = self._published(region_id)
            return read_localizability(c, self.db.dialect, region_id, region.generation, bbox, limit)
