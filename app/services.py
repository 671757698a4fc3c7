"""The composition root and the region use-cases.

`open_services(settings)` is the one place where the stores, encoders, engine and job worker are built
and wired; the API, the CLI, the demo, the scripts and the tests all start from it. The use-cases
(add, re-ingest, adapt, delete a region) return store records; the routers translate them to HTTP and
the CLI to text.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2

from app.config import Settings
from app.errors import Forbidden, InvalidInput, VNPSError
from app.events import EventBus
from app.geo.layout import choose_layout
from app.geo.raster import inspect_source, working_size
from app.geo.raster_store import RasterStore
from app.localize.config import EngineConfig
from app.localize.engine import Engine
from app.localize.enrich import MAX_MAP_ACCURACY_M
from app.runtime.encoder import Encoders
from app.store import Stores, open_stores
from app.store.models import Job, Region
from workers.adapt import queue_adaptation
from workers.dated_localizability import queue_dated_localizability
from workers.runner import Worker

GridParams = dict[str, Any]  # gsd_m, cell_size_m, stride_m, altitude_m_min, altitude_m_max (None: the layout rule)
# and ground_elevation_m (the ground above mean sea level: a property of the place, kept apart from the grid)
ELEVATION = "ground_elevation_m"
MAP_ACCURACY = "map_accuracy_m"  # the map's georeferencing error (95 % radius, m): kept with the grid, as it is the map's
OnProgress = Callable[[Job, float, str], None]
MAX_SOURCE_CHARS = 1024


@dataclass
class Services:
    """Everything the service is made of, built once by `open_services`."""

    settings: Settings
    stores: Stores
    encoders: Encoders
    engine: Engine
    events: EventBus
    worker: Worker | None  # the in-process job worker (None: jobs wait for a `vnps worker`)

    # --- regions -----------------------------------------------------------------------------------

    def import_path(self, source: str) -> Path:
        """A server-side `source` path, checked to be a file inside VNPS_IMPORT_DIR."""
        root = self.settings.import_dir
        if root is None:
            raise Forbidden("server-side `source` imports are disabled (set VNPS_IMPORT_DIR)")
        if not source or "\x00" in source or len(source) > MAX_SOURCE_CHARS:
            raise InvalidInput(f"`source` must be a file name of 1 to {MAX_SOURCE_CHARS} characters without NUL")
        try:
            path = (root / source).resolve() if not Path(source).is_absolute() else Path(source).resolve()
            inside = path.is_relative_to(root.resolve())
            is_file = inside and path.is_file()
        except (OSError, ValueError) as exc:  # a name too long for the file system, a loop of links...
            raise InvalidInput(f"`source` {source[:80]!r} is not a usable file name") from exc
        if not inside:
            raise Forbidden("`source` must lie inside the import directory")
        if not is_file:
            raise InvalidInput(f"`source` {source[:200]!r} is not a file in the import directory")
        return path

    def add_region(self, source: Path, name: str, params: GridParams, keep_source: bool = True) -> tuple[Region, Job]:
        """Validate the raster, create a region and queue its ingestion (`keep_source` False: an upload
        that the job deletes once the working raster replaces it)."""
        elevation = params.get(ELEVATION)
        clean = self._check_raster(source, {k: v for k, v in params.items() if k != ELEVATION})
        region = self.stores.regions.create_region(name, clean, elevation)
        job = self.stores.jobs.enqueue("ingest", region.id, {**self._job_params(source, clean, keep_source),
                                                             "generation": 1})
        return region, job

    def reingest_region(
        self, region_id: str, source: Path, params: GridParams, keep_source: bool = True
    ) -> tuple[Region, Job]:
        """Queue a new generation of a region from another map; the published one serves until it switches.

        A `ground_elevation_m` given here replaces the region's at once (it describes the ground, not the map)."""
        region = self.stores.regions.get_region(region_id)
        merged = {**region.params, **{k: v for k, v in params.items() if v is not None and k != ELEVATION}}
        clean = self._check_raster(source, merged)
        job = self.stores.jobs.enqueue_generation("ingest", region.id, self._job_params(source, clean, keep_source),
                                                  blocked_by=("adapt",))
        if params.get(ELEVATION) is not None:
            region = self.stores.regions.set_ground_elevation(region.id, float(params[ELEVATION]))
        return region, job

    def adapt_region(self, region_id: str, params: dict[str, Any]) -> tuple[Region, Job]:
        """Queue an adaptation of a ready region; `params["sources"]` are other maps (dates) of it."""
        job = queue_adaptation(self.stores, region_id, params)
        return self.stores.regions.get_region(region_id), job

    def measure_localizability(self, region_id: str, params: dict[str, Any]) -> tuple[Region, Job]:
        """Queue a measurement of a ready region's localizability with other maps (`params["sources"]`) of it."""
        job = queue_dated_localizability(self.stores, region_id, params)
        return self.stores.regions.get_region(region_id), job

    def delete_region(self, region_id: str) -> None:
        """Remove a region: its database rows, cached state, encoders and every file it had on disk."""
        region = self.stores.regions.get_region(region_id)
        jobs = self.stores.jobs.list_jobs(region_id)
        self.stores.regions.delete_region(region_id)
        self.engine.forget_region(region_id)
        if region.model_dir is not None:
            self.encoders.forget(region.model_dir)
        idle = [j.id for j in jobs if j.state != "running"]  # a running job's worker removes its own scratch
        uploads = [Path(j.params["source"]) for j in jobs
                   if j.state in ("queued", "running") and "source" in j.params and not j.params.get("keep_source", True)]
        self.settings.files.remove_region(region_id, job_ids=idle, uploads=uploads)
        RasterStore.of(self.settings).remove(region_id, range(1, region.generation + 1))

    def model_version(self, region: Region) -> str | None:
        """The version of the encoder pair a region's vectors were made with (None: not known)."""
        if region.model_version is not None or region.generation == 0:
            return region.model_version
        try:  # published before versions were recorded
            return self.encoders.for_model(region.model_dir).version
        except (VNPSError, OSError, ValueError):
            return None

    # --- running jobs here -------------------------------------------------------------------------

    def run_here(self, job: Job, on_progress: OnProgress | None = None) -> tuple[Region, Job]:
        """Run queued jobs in this process until `job` has ended; returns its region and the job."""
        worker = Worker(self.settings, self.stores, self.encoders, on_progress=on_progress, engine=self.engine)
        return worker.run_until(job)

    def ingest_here(
        self, source: Path, name: str, params: GridParams, on_progress: OnProgress | None = None
    ) -> tuple[Region, Job]:
        """Add a region from `source` and ingest it in this process."""
        _, job = self.add_region(source, name, params)
        return self.run_here(job, on_progress)

    def close(self) -> None:
        """Stop the in-process worker and close the database."""
        if self.worker is not None:
            self.worker.stop_event.set()
        self.stores.close()

    # --- helpers -----------------------------------------------------------------------------------

    def _check_raster(self, source: Path, params: GridParams) -> GridParams:
        """Refuse a raster the worker could not ingest (same layout rule and limits); the given fields."""
        settings = self.settings
        accuracy = params.get(MAP_ACCURACY)
        if accuracy is not None and not (isinstance(accuracy, int | float) and 0 <= accuracy <= MAX_MAP_ACCURACY_M):
            raise InvalidInput(f"{MAP_ACCURACY} must be a number of metres from 0 to {MAX_MAP_ACCURACY_M:g}")
        info = inspect_source(source)
        layout = choose_layout(
            info.native_gsd_m, **{k: params.get(k) for k in ("gsd_m", "cell_size_m", "stride_m")},
            altitude_m_min=params.get("altitude_m_min") or settings.default_altitude_min_m,
            altitude_m_max=params.get("altitude_m_max") or settings.default_altitude_max_m,
            hfov_deg=settings.default_hfov_deg, cell_px_min=settings.grid_cell_px_min,
            stride_fraction=settings.grid_stride_fraction,
        )
        working_size(source, info, layout.gsd_m, settings.max_raster_pixels)
        return {k: v for k, v in params.items() if v is not None}

    @staticmethod
    def _job_params(source: Path, params: GridParams, keep_source: bool) -> dict[str, Any]:
        return {**params, "source": str(source), "keep_source": keep_source}


@contextmanager
def open_services(
    settings: Settings, *, run_worker: bool = False, engine_config: EngineConfig | None = None,
    ort_threads: int | None = None,
) -> Iterator[Services]:
    """Open the database and build the service; closes it on exit.

    `run_worker` builds the in-process job worker (started by the caller); `engine_config` the engine's
    behaviour (default: `EngineConfig()`); `ort_threads` overrides VNPS_ORT_THREADS for this process.
    """
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    cv2.setNumThreads(settings.cv_threads or -1)  # process-wide; -1: OpenCV's default, a thread per core
    stores = open_stores(settings)
    try:
        encoders = Encoders(settings.model_dir, threads=ort_threads or settings.ort_threads,
                            realtime_precision=settings.realtime_precision)
        # the engine is annotated with the SQLite store; it calls only RegionStore methods, which either backend has
        engine = Engine(settings, stores.regions, encoders, engine_config)
        worker = Worker(settings, stores, encoders, engine=engine) if run_worker else None
        services = Services(settings, stores, encoders, engine, EventBus(), worker)
    except BaseException:
        stores.close()
        raise
    try:
        yield services
    finally:
        services.close()
