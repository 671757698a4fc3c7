"""Plain records the store hands out; the API turns them into its pydantic models."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

RegionState = Literal["pending", "ingesting", "ready", "failed"]
JobState = Literal["queued", "running", "succeeded", "failed"]
Role = Literal["operator", "station"]
VECTOR_DIM = 128  # width of the stored (PCA-compressed) vectors; fixed by migration 001


@dataclass(frozen=True)
class Bounds:
    """WGS84 bounding box in degrees."""

    west: float
    south: float
    east: float
    north: float


@dataclass
class Region:
    id: str
    name: str
    state: RegionState
    created_at: str
    updated_at: str
    error: str | None = None
    crs: str | None = None
    bounds: Bounds | None = None
    gsd_m: float | None = None
    cell_size_m: float | None = None
    stride_m: float | None = None
    cells: int = 0
    generation: int = 0
    raster_path: str | None = None
    params: dict[str, Any] = field(default_factory=dict)
    model_dir: str | None = None  # the published generation's encoder pair; None = the service default
    model_version: str | None = None  # the version of the pair its vectors were made with
    ground_elevation_m: float | None = None  # elevation of the region's ground above mean sea level


@dataclass
class Job:
    id: str
    kind: str
    region_id: str | None
    state: JobState
    progress: float
    created_at: str
    updated_at: str
    message: str | None = None
    error: str | None = None
    attempts: int = 0
    worker_id: str | None = None
    heartbeat_at: float | None = None
    params: dict[str, Any] = field(default_factory=dict)
    result: dict[str, Any] | None = None  # what a finished job reports (an adaptation's validation figures)


@dataclass(frozen=True)
class Cell:
    """One grid cell: its place in the grid, its centre in the working CRS and WGS84."""

    id: int
    row: int
    col: int
    x: float
    y: float
    lat: float
    lon: float
    norm: float = 1.0


@dataclass(frozen=True)
class Neighbour:
    """A k-NN hit: the cell and its cosine distance to the query."""

    cell: Cell
    distance: float


@dataclass(frozen=True)
class Pca:
    """A fitted PCA: `z = (v - mean) @ components.T`."""

    mean: Any  # np.ndarray (input_dim,)
    components: Any  # np.ndarray (output_dim, input_dim)
    explained: float


@dataclass(frozen=True)
class ApiKey:
    id: str
    name: str
    role: Role
    created_at: str
    revoked_at: str | None = None


@dataclass(frozen=True)
class CellScore:
    """A cell's localizability: the predicted 95 % error radius of a frame over it and P(unique, correct lock)."""

    row: int
    col: int
    predicted_error_m: float
    p_unique: float


@dataclass(frozen=True)
class LocalizabilityReference:
    """What a generation's localizability map predicts for: the frame's altitude and HFOV, and the model."""

    altitude_m: float
    hfov_deg: float
    model: str


@dataclass(frozen=True)
class ScoredCell:
    """A cell of the published generation with its localizability."""

    cell: Cell
    predicted_error_m: float
    p_unique: float


@dataclass(frozen=True)
class LocalizabilityMap:
    """The published generation's localizability: its reference and the cells asked for (row-major)."""

    generation: int
    reference: LocalizabilityReference
    cells: list[ScoredCell]


@dataclass
class SessionRecord:
    """A streaming session as the shared registry keeps it: which process owns it and its latest summary."""

    id: str
    region_id: str
    instance: str  # the API process holding its WebSocket
    state: str
    frames: int = 0
    heading_deg: float | None = None
    uncertainty_m: float | None = None
    last_fix: dict[str, Any] | None = None
    opened_at: float = 0.0  # seconds since the epoch
    heartbeat_at: float = 0.0
    closed_at: float | None = None
    live: bool = True  # open, and its process touched it within the lease


ChunkState = Literal["queued", "running", "done", "failed"]


@dataclass(frozen=True)
class Chunk:
    """One lease of an ingestion job: the cells `start` .. `stop` - 1 of its plan."""

    job_id: str
    index: int
    start: int
    stop: int
    state: ChunkState
    done: int = 0  # cells of the chunk encoded and on disk
    attempts: int = 0
    worker_id: str | None = None
    heartbeat_at: float | None = None
