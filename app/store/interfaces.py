"""What the rest of the service may ask of a store backend: one protocol per store, and the database under them.

Two backends implement them: SQLite + sqlite-vec (`app.store.regions`, `.jobs`, `.keys`) and PostgreSQL +
pgvector (`app.store.postgres`). The shared contract tests in tests/store run against both.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import AbstractContextManager
from typing import Any, Literal, Protocol

import numpy as np

from app.events import EventChannel
from app.store.models import (
    ApiKey,
    Bounds,
    Cell,
    CellScore,
    Chunk,
    Job,
    LocalizabilityMap,
    LocalizabilityReference,
    Neighbour,
    Pca,
    Region,
    Role,
    SessionRecord,
)

Backend = Literal["sqlite", "postgresql"]


class LeaseLost(Exception):
    """The job was reclaimed by another worker; the current holder must stop."""


class StoreDatabase(Protocol):
    """The connection(s) the stores share: transactions, the migration state, closing."""

    backend: Backend

    def tx(self) -> AbstractContextManager[Any]:
        """A read-write transaction; yields the backend's connection."""
        ...

    def read(self) -> AbstractContextManager[Any]:
        """A connection for reads outside a transaction (autocommit)."""
        ...

    def pending_migrations(self) -> list[int]:
        """Versions of the shipped migrations not applied to the database (asks the database)."""
        ...

    def close(self) -> None:
        """Close every connection."""
        ...


class SharedEvents(EventChannel, Protocol):
    """The event channel of a database that several processes share (PostgreSQL's LISTEN/NOTIFY)."""

    def close(self) -> None:
        """Stop sending and listening."""
        ...


class RegionStore(Protocol):
    """Regions, their grid cells, PCA and vectors, one published generation per region."""

    def create_region(self, name: str, params: dict[str, Any], ground_elevation_m: float | None = None) -> Region:
        """Insert a new region in state `pending`."""
        ...

    def set_ground_elevation(self, region_id: str, ground_elevation_m: float | None) -> Region:
        """Set (or with None, forget) the elevation of the region's ground above mean sea level."""
        ...

    def get_region(self, region_id: str) -> Region:
        """The region, or NotFound."""
        ...

    def list_regions(self) -> list[Region]:
        """All regions, newest first."""
        ...

    def counts(self) -> dict[str, int]:
        """Regions by state."""
        ...

    def delete_region(self, region_id: str) -> None:
        """Remove the region with its cells, vectors, PCA and jobs."""
        ...

    def set_region_state(self, region_id: str, state: str, error: str | None = None) -> None:
        """Move the region to `state` (the published generation, if any, stays readable)."""
        ...

    def set_region_layout(
        self, region_id: str, *, crs: str, bounds: Bounds, gsd_m: float, cell_size_m: float, stride_m: float
    ) -> None:
        """Record the working CRS, footprint and grid of the generation being ingested."""
        ...

    def clear_generation(self, region_id: str, generation: int) -> None:
        """Delete every cell, vector and PCA of one (unpublished or superseded) generation."""
        ...

    def save_ivf(self, region_id: str, generation: int, centroids: np.ndarray) -> None:
        """Mark one generation as large: store its inverted-file centroids (its cells come with `lists`)."""
        ...

    def write_cells(
        self, region_id: str, generation: int, cells: Sequence[Cell], vectors: np.ndarray,
        lists: Sequence[int] | np.ndarray | None = None,
    ) -> None:
        """Insert cells and their stored vectors (N x VECTOR_DIM) in one transaction."""
        ...

    def save_pca(self, region_id: str, generation: int, pca: Pca) -> None:
        """Store the PCA fitted for one generation."""
        ...

    def publish_generation(
        self, region_id: str, generation: int, raster_path: str, layout: dict[str, Any] | None = None,
        model_dir: str | None = None, model_version: str | None = None, params: dict[str, Any] | None = None,
        lease: tuple[str, str | None] | None = None,
    ) -> Region:
        """Atomically make `generation` the one readers see, mark the region ready, drop the others.

        Conflict when the region serves this or a newer generation; LeaseLost when `lease` (job id, worker
        id) no longer holds its job."""
        ...

    def load_pca(self, region_id: str) -> Pca:
        """The PCA of the published generation."""
        ...

    def search(
        self, region_id: str, generation: int, query: np.ndarray, k: int,
        rows: tuple[int, int] | None = None, cols: tuple[int, int] | None = None,
    ) -> list[Neighbour]:
        """The k nearest cells (cosine distance, nearest first) of one generation, optionally inside a row/col
        box; a superseded generation finds nothing, generation 0 is NotReady."""
        ...

    def cells(self, region_id: str) -> list[Cell]:
        """Every cell of the published generation, in row-major order."""
        ...

    def cell_vectors(self, region_id: str, cell_ids: Sequence[int]) -> np.ndarray:
        """Stored vectors of the given cells (in the given order), len(cell_ids) x VECTOR_DIM."""
        ...

    def save_localizability(
        self, region_id: str, generation: int, reference: LocalizabilityReference, scores: Sequence[CellScore],
        published_only: bool = False,
    ) -> None:
        """Store (replace) one generation's localizability map; it goes with its generation. `published_only`:
        only while that generation is the published one (Conflict otherwise, nothing written)."""
        ...

    def localizability(
        self, region_id: str, bbox: Bounds | None = None, limit: int | None = None,
    ) -> LocalizabilityMap:
        """The published generation's localizability, of the cells whose centre lies in `bbox` (WGS84), row-major;
        at most `limit` + 1 cells (so a caller sees that there are more); NotReady when there is none."""
        ...


class JobQueue(Protocol):
    """The durable job queue: claims with a lease, heartbeats, reclaim of jobs whose worker died."""

    timeout_s: float
    max_attempts: int

    def enqueue(self, kind: str, region_id: str | None, params: dict[str, Any]) -> Job:
        """Add a queued job."""
        ...

    def enqueue_generation(
        self, kind: str, region_id: str, params: dict[str, Any], blocked_by: Sequence[str] | None = None
    ) -> Job:
        """Queue a job that writes a new generation of the region (Conflict while a blocking job is active)."""
        ...

    def get_job(self, job_id: str) -> Job:
        """The job, or NotFound."""
        ...

    def list_jobs(self, region_id: str | None = None) -> list[Job]:
        """Jobs, newest first, optionally of one region."""
        ...

    def counts(self) -> dict[tuple[str, str], int]:
        """Jobs by (kind, state)."""
        ...

    def claim(self, worker_id: str, kinds: Sequence[str] | None = None) -> Job | None:
        """Take the oldest queued job (of one of `kinds`), reclaiming stale ones first."""
        ...

    def reap_stale(self) -> list[Job]:
        """Queue again the running jobs whose worker stopped responding; returns those that ran out of attempts."""
        ...

    def heartbeat(self, job_id: str, worker_id: str, progress: float, message: str | None = None) -> None:
        """Record progress (0..1); LeaseLost when another worker owns the job now."""
        ...

    def finish(self, job_id: str, worker_id: str, result: dict[str, Any] | None = None) -> None:
        """Mark the job succeeded, with what it reports."""
        ...

    def cancel(self, job_id: str) -> None:
        """Remove a job that no worker has started (Conflict once one has)."""
        ...

    def active(self, region_id: str) -> list[Job]:
        """The region's queued and running jobs."""
        ...

    def fail(self, job_id: str, worker_id: str, error: str, retry: bool = False) -> None:
        """Mark the job failed (or queue it again when `retry` and attempts remain)."""
        ...


class ChunkQueue(Protocol):
    """Chunk leases of a running job: contiguous ranges of its cells that several workers encode at once."""

    timeout_s: float
    max_attempts: int

    def split(self, job_id: str, worker_id: str, total: int, size: int, reset: bool = False) -> list[Chunk]:
        """The job's chunks of `size` cells over `total` (made now unless it has them, or with `reset`);
        LeaseLost unless `worker_id` holds the job."""
        ...

    def chunks(self, job_id: str) -> list[Chunk]:
        """The job's chunks, in order."""
        ...

    def claim(self, worker_id: str, job_id: str | None = None) -> Chunk | None:
        """Take a queued chunk of a running job (of `job_id` only, when given)."""
        ...

    def beat(self, chunk: Chunk, worker_id: str, done: int, span: tuple[float, float] = (0.0, 1.0)) -> int:
        """Record `done` cells of the chunk on disk; keeps the job alive, sets its progress on `span`; returns
        the job's cells done. LeaseLost when the chunk was reclaimed or the job ended."""
        ...

    def finish(self, chunk: Chunk, worker_id: str) -> bool:
        """Mark the chunk done; True when it was the last (and `worker_id` now holds the job)."""
        ...

    def all_done(self, job_id: str) -> bool:
        """Whether the job has chunks and every one is done."""
        ...

    def fail(self, job_id: str, worker_id: str, error: str) -> None:
        """Fail the job of a chunk `worker_id` holds (its other chunks stop)."""
        ...

    def release(self, job_id: str, worker_id: str) -> int:
        """Queue again the job's chunks `worker_id` holds (it stops); returns how many."""
        ...

    def reap_stale(self) -> list[str]:
        """Queue again chunks whose worker stopped heartbeating; ids of jobs failed for running out of attempts."""
        ...


class SessionRegistry(Protocol):
    """The streaming sessions of every API process on the database: owner, latest summary, heartbeat."""

    lease_s: float

    def record(self, session: SessionRecord, closed: bool = False) -> None:
        """Insert or update a session of `session.instance` (with `closed`, close it)."""
        ...

    def beat(self, instance: str) -> int:
        """Touch every open session of `instance`; returns how many."""
        ...

    def close_instance(self, instance: str) -> int:
        """Close every open session of `instance` (its process is stopping)."""
        ...

    def list_sessions(self, exclude_instance: str | None = None, limit: int = 500) -> list[SessionRecord]:
        """Sessions of every process but `exclude_instance`, live first; rows past the lease are not live."""
        ...

    def get_session(self, session_id: str) -> SessionRecord | None:
        """One session of any process, or None."""
        ...

    def prune(self, keep_s: float) -> int:
        """Delete sessions closed (or abandoned) more than `keep_s` ago."""
        ...


class KeyStore(Protocol):
    """API keys, stored as hashes."""

    def create_key(self, name: str, role: Role) -> tuple[ApiKey, str]:
        """A new key; the secret is returned once and never stored."""
        ...

    def verify_key(self, secret: str) -> ApiKey | None:
        """The live key with this secret, or None."""
        ...

    def revoked(self, key_ids: set[str]) -> set[str]:
        """Those of `key_ids` that are revoked (or no longer exist)."""
        ...

    def list_keys(self) -> list[ApiKey]:
        """All keys (without secrets)."""
        ...

    def revoke_key(self, key_id: str) -> None:
        """Stop accepting a key (NotFound when unknown or already revoked)."""
        ...
