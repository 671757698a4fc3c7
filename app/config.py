"""Service configuration: one settings class, read from `VNPS_*` environment variables."""

from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from app.datafiles import DataFiles

PACKAGE_DIR = Path(__file__).resolve().parent
REPO_DIR = PACKAGE_DIR.parent
LOOPBACK_HOSTS = {"127.0.0.1", "localhost", "::1"}


_S3_PREFIX = re.compile(r"s3://[a-z0-9][a-z0-9.-]{1,61}[a-z0-9](/[A-Za-z0-9._-]+)*/?")


def usable_cores(cpu_max: Path = Path("/sys/fs/cgroup/cpu.max")) -> int:
    """The CPU cores this process may use: its affinity mask where the system has one, bounded by a cgroup v2
    CPU quota (`cpu.max`, what a container's CPU limit sets), rounded up."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    try:
        quota, period = cpu_max.read_text().split()[:2]
        if quota != "max" and int(period) > 0:
            cores = min(cores, math.ceil(int(quota) / int(period)))
    except (OSError, ValueError):
        pass  # no cgroup v2 quota readable: the mask alone
    return max(1, cores)


def is_s3_prefix(url: str) -> bool:
    """Whether `url` is s3://BUCKET[/PREFIX] with a valid bucket name and plain prefix segments."""
    return _S3_PREFIX.fullmatch(url) is not None and not any(
        part in (".", "..") for part in url.removeprefix("s3://").split("/"))


class Settings(BaseSettings):
    """All knobs of the service, the worker and the CLI (environment prefix `VNPS_`)."""

    model_config = SettingsConfigDict(env_prefix="VNPS_", env_file=None, extra="ignore")

    data_dir: Path = Field(Path("var"), description="Database, working rasters and uploads live here.")
    database_url: str = Field("", description="A postgresql:// URL: store regions, vectors, jobs and keys in that "
                              "PostgreSQL + pgvector server (shared by many processes); empty: the SQLite file "
                              "under data_dir.")
    raster_url: str = Field("", description="An object-storage prefix, s3://BUCKET[/PREFIX]: each published "
                            "working raster is also written there (REGION/gN.tif) and the engine and tiles read it "
                            "through GDAL's /vsis3/ (credentials from GDAL's AWS_* settings); empty: read from "
                            "data_dir.")
    host: str = "127.0.0.1"
    port: int = 8000
    auth: bool = Field(True, description="Require API keys. May be false only when bound to loopback.")
    model_dir: Path = Field(PACKAGE_DIR / "assets" / "models", description="Encoders and manifest.")
    migrations_dir: Path = REPO_DIR / "migrations"
    import_dir: Path | None = Field(None, description="Server-side directory that `source` paths may name.")
    static_dir: Path = REPO_DIR / "static"

    max_upload_mb: float = Field(512.0, description="Largest GeoTIFF upload.")
    max_image_mb: float = Field(20.0, description="Largest frame or one-shot image.")
    max_raster_pixels: int = Field(400_000_000, description="Largest working raster (width x height).")
    max_image_pixels: int = Field(25_000_000, gt=0, description="Largest frame or one-shot image in pixels, read "
                                  "from its header before decoding (413 above).")
    request_memory_mb: float = Field(512.0, gt=0, description="Memory one frame's decoding may take (checked from "
                                     "its header: the decoded image and its conversions; 413 above).")
    work_concurrency: int = Field(default_factory=usable_cores, ge=1, description="Frames (stream and "
                                  "one-shot) processed at once; more wait. Default: the cores this process may use "
                                  "(affinity, cgroup quota); more slots than cores only add contention and a heap "
                                  "arena each.")
    max_sessions: int = Field(32, description="Concurrent WebSocket sessions.")
    session_idle_s: float = Field(60.0, description="A stream silent this long is closed.")
    max_search_regions: int = Field(4, ge=1, le=64, description="Regions a one-shot or a stream without region_id "
                                    "searches at once (the ready regions its prior reaches, or every ready one); "
                                    "more is refused (422: give region_id or a narrower prior).")
    session_lease_s: float = Field(30.0, gt=0, description="A session in the shared registry whose API process has "
                                   "not touched it this long is listed as closed (that process stopped).")
    pg_index_memory_mb: int = Field(512, ge=64, le=262144, description="PostgreSQL only: maintenance_work_mem "
                                    "of a region's HNSW index build, MB. The graph takes about 1 KB per cell; a "
                                    "build that does not fit goes on on disk, many times slower (5e6 cells: 23 "
                                    "min with 6144, hours with 512).")

    grid_cell_px_min: int = Field(64, description="A grid cell spans at least this many working pixels.")
    grid_stride_fraction: float = Field(0.25, description="Stride as a fraction of the cell size.")
    default_altitude_min_m: float = 60.0
    default_altitude_max_m: float = 150.0
    default_hfov_deg: float = 60.0
    encode_batch: int = 32
    ingest_chunk_cells: int = Field(4096, ge=1, description="Cells per chunk lease of an ingestion job (rounded up "
                                    "to whole encode batches): the workers of one database encode a region's chunks "
                                    "in parallel.")
    ort_threads: int = Field(2, description="onnxruntime intra-op threads per encoder.")
    allocator: Literal["auto", "jemalloc", "system"] = Field(
        "auto", description="The C allocator `vnps serve` runs on: `jemalloc` (it starts itself again with the "
                            "library preloaded; an error when it is not installed), `system` the C library's, `auto` "
                            "jemalloc when installed (Debian: libjemalloc2), else the system's. jemalloc returns a loaded "
                            "server's freed frame buffers: 25-45 MB less most of the time, at the same CPU.")
    realtime_precision: Literal["auto", "fp32", "int8"] = Field(
        "auto", description="The real-time (frame) encoder served: `int8` its quantised model (3.7 against 7.1 MB), "
                            "`fp32` the float one, `auto` the int8 model when the manifest's validation shows it "
                            "retrieving as well (recall@1 and @5 within 0.01), else fp32.")
    cv_threads: int = Field(1, ge=0, le=256, description="OpenCV worker threads per process (0: one per core). "
                            "At 1 a frame's OpenCV calls run in the thread that serves it, and frames of different "
                            "sessions use the cores in parallel: OpenCV's own threads cost more CPU than they save "
                            "on frame-sized images (NAIP tracking 17.3 -> 10.3 ms of CPU per frame).")
    train_threads: int = Field(2, description="torch threads of an adaptation job.")
    heap_trim_s: float = Field(2.0, ge=0, le=3600, description="The server hands the C heap's freed pages back "
                               "to the system once no frame has run for this long, seconds, once per idle spell "
                               "(glibc; 0: never): each frame thread keeps what it frees for its next frame.")

    allowed_hosts: list[str] = Field(default_factory=list, description="With auth off: Host names answered besides "
                                     "loopback ones (a JSON list).")
    cors_origins: list[str] = Field(default_factory=list, description="Origins allowed cross-origin requests (CORS, a "
                                    "JSON list; empty: no CORS headers).")
    log_format: Literal["text", "json"] = Field("text", description="Log lines as text or as one JSON object each.")

    run_worker: bool = Field(True, description="`vnps serve` runs one ingestion worker in process.")
    job_heartbeat_s: float = 5.0
    job_timeout_s: float = Field(60.0, gt=0, description="A running job without heartbeat this long is reclaimed.")
    job_max_attempts: int = 3
    worker_poll_s: float = 0.5

    @field_validator("raster_url")
    @classmethod
    def _raster_url_is_an_s3_prefix(cls, url: str) -> str:
        if url and not is_s3_prefix(url):
            raise ValueError("VNPS_RASTER_URL must be empty or s3://BUCKET[/PREFIX] (a bucket name of 3-63 "
                             "lower-case letters, digits, dots and hyphens; prefix segments of letters, digits, "
                             "'.', '_', '-', not '.' or '..')")
        return url.rstrip("/")

    @model_validator(mode="after")
    def _auth_off_only_on_loopback(self) -> Settings:
        if not self.auth and self.host not in LOOPBACK_HOSTS:
            raise ValueError(f"VNPS_AUTH=false is only allowed when bound to loopback, not {self.host!r}")
        return self

    @property
    def files(self) -> DataFiles:
        """The on-disk layout under `data_dir` (database, uploads, rasters, models, scratch)."""
        return DataFiles(self.data_dir)
