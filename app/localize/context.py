"""Everything the engine needs about one published region, loaded once and cached."""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import rasterio
from rasterio.crs import CRS
from rasterio.errors import RasterioIOError
from rasterio.transform import Affine

from app.datafiles import features_path
from app.errors import NotFound, NotReady
from app.geo.grid import FastWgs84, Grid
from app.geo.raster import read_working_raster
from app.geo.window_reader import WindowReader
from app.localize.config import DEFAULT, EngineConfig, KeypointConfig
from app.localize.correlate import orientation_field
from app.localize.features import MapFeatures, load_levels
from app.localize.keypoints import MapKeypoints
from app.localize.window import SlidingWindow, Vote
from app.runtime.encoder import Encoders, OnnxEncoder
from app.store.interfaces import RegionStore
from app.store.models import VECTOR_DIM, Neighbour, Pca, Region

CELL_BYTES = 2 * 8 + VECTOR_DIM * 4 + 4 + 4  # a held cell: centre (2 float64), vector (float32), two lengths


def grid_over(region: Region, transform: Affine, crs: CRS, width: int, height: int) -> Grid:
    """A published region's grid over its working raster of `width` x `height` pixels."""
    gsd = float(transform.a)
    return Grid(transform, crs, width, height,
                round(float(region.cell_size_m or 0) / gsd), round(float(region.stride_m or 0) / gsd))


def region_raster(region: Region) -> tuple[Grid, np.ndarray, np.ndarray]:
    """A published region's grid with its whole working raster: (grid, H x W x 3 RGB, H x W valid).

    For jobs that train on the whole map (adaptation); the engine reads windows (`RegionContext.raster`).
    """
    rgb, valid, transform, crs = read_working_raster(Path(str(region.raster_path)))
    return grid_over(region, transform, crs, rgb.shape[1], rgb.shape[0]), rgb, valid


@dataclass(frozen=True)
class CellArrays:
    """Every cell of a generation in memory (small regions): centres, vectors, encoder norms, vector lengths."""

    xy: np.ndarray  # n x 2 cell centres, working CRS metres
    vectors: np.ndarray  # n x VECTOR_DIM stored vectors
    norms: np.ndarray  # n encoder-output magnitudes
    lengths: np.ndarray  # n Euclidean lengths of vectors (for cosines)

    @property
    def nbytes(self) -> int:
        """Bytes held."""
        return int(self.xy.nbytes + self.vectors.nbytes + self.norms.nbytes + self.lengths.nbytes)


def region_grid(region: Region) -> Grid:
    """A published region's grid, from its working raster's header (no pixels read)."""
    try:
        with rasterio.open(str(region.raster_path)) as ds:
            transform, crs, width, height = ds.transform, ds.crs, ds.width, ds.height
    except RasterioIOError as exc:  # deleted or re-ingested meanwhile
        raise NotFound(f"the imagery of region {region.id!r} is gone") from exc
    return grid_over(region, transform, crs, width, height)


@dataclass
class RegionContext:
    """One generation of a ready region: grid, a window reader of its working raster, PCA, and for small
    regions the cells' arrays and the whole-map orientation field.

    Nothing here grows with a large region's size: the raster is read by window through a byte-bounded
    block cache, the cells of a region whose arrays exceed `cell_arrays_max_mb` stay in the store, and the
    map features are memory-mapped. Everything belongs to `generation`; `search` asks the store for that
    generation's vectors only, so a publish while a frame is matched cannot mix two generations.
    """

    region: Region  # as read when this generation was loaded
    grid: Grid
    raster: WindowReader
    pca: Pca
    global_field: np.ndarray | None
    altitude_range_m: tuple[float, float]
    cells: CellArrays | None  # None: too many cells to hold, votes ask the store
    wgs84: FastWgs84
    realtime: OnnxEncoder  # the frame encoder matching this generation's cell vectors
    store: RegionStore
    features: list[MapFeatures] = field(default_factory=list)  # map keypoints per registration level, coarse first
    _keypoints: MapKeypoints | None = None
    _keypoints_lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def generation(self) -> int:
        """The region generation this context was loaded for."""
        return self.region.generation

    def search(
        self, query: np.ndarray, k: int, rows: tuple[int, int] | None = None, cols: tuple[int, int] | None = None
    ) -> list[Neighbour]:
        """The k nearest cells of this context's generation (cosine), optionally inside a row/col box."""
        return self.store.search(self.region.id, self.generation, query, k, rows=rows, cols=cols)

    def vote(self, window: SlidingWindow, cfg: EngineConfig = DEFAULT) -> Vote | None:
        """The sliding window's vote over this generation's cells (held, or the store's nearest ones)."""
        bin_m = self.grid.stride_px * self.grid.gsd_m
        if self.cells is not None:
            c = self.cells
            return window.vote(c.xy, c.vectors, c.norms, bin_m, c.lengths)
        return window.vote_nearest(lambda vector: self.search(vector, cfg.window.nearest_k), bin_m)

    def rgb(self, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """The working raster's RGB pixels [y0:y1, x0:x1] clipped to the raster (h x w x 3 uint8)."""
        return self.raster.rgb(x0, y0, x1, y1)

    def keypoints(self, cfg: KeypointConfig = DEFAULT.keypoints) -> MapKeypoints | None:
        """The map's keypoint index, built on first use (None for maps too large to index)."""
        if self.grid.width * self.grid.height > cfg.max_map_px:
            return None
        with self._keypoints_lock:
            if self._keypoints is None:
                self._keypoints = MapKeypoints(self.rgb(0, 0, self.grid.width, self.grid.height), cfg)
            return self._keypoints

    @property
    def crs(self) -> CRS:
        return self.grid.crs

    @cached_property
    def crs_name(self) -> str:
        """The working CRS as fixes name it (an EPSG code, or WKT), worked out once: naming a CRS without an
        EPSG code searches the authority database (13 ms for the Turku mosaic's)."""
        return self.crs.to_string()

    def field(
        self, x0: int, y0: int, x1: int, y1: int, cfg: EngineConfig = DEFAULT
    ) -> tuple[np.ndarray, int, int]:
        """Orientation field of a pixel window clipped to the raster; returns it with its origin."""
        x0, y0 = max(0, x0), max(0, y0)
        x1, y1 = min(self.grid.width, x1), min(self.grid.height, y1)
        if self.global_field is not None:
            return self.global_field[y0:y1, x0:x1], x0, y0
        return orientation_field(self.raster.rgb(x0, y0, x1, y1), cfg.correlate), x0, y0

    def convergence_deg(self, x: float | None = None, y: float | None = None) -> float:
        """Grid convergence (true = grid + this, degrees) at working-CRS (x, y); the raster's centre by default."""
        if x is None or y is None:
            cx, cy = self.grid.px_to_crs(self.grid.width / 2.0, self.grid.height / 2.0)
            x, y = float(cx), float(cy)
        return self.wgs84.convergence_deg(x, y)

    def px_to_world(self, px: float, py: float) -> tuple[float, float, float, float]:
        """Working-raster pixel -> (x, y, lat, lon)."""
        x, y = self.grid.px_to_crs(px, py)
        lon, lat = self.wgs84(float(x), float(y))
        return float(x), float(y), lat, lon


class RegionCache:
    """Contexts of recently used regions, reloaded when a region publishes a new generation."""

    def __init__(
        self, store: RegionStore, encoders: Encoders, default_altitudes: tuple[float, float],
        config: EngineConfig | None = None, raster_location: Callable[[Region], str] | None = None,
    ) -> None:
        """`raster_location`: where a region's working raster is read (a path or a GDAL `/vsis3/` path);
        by default the path the store recorded at publish."""
        self.store = store
        self.raster_location = raster_location or _stored_location
        self.encoders = encoders
        self.default_altitudes = default_altitudes
        self.config = config or DEFAULT
        self.size = self.config.context.cache_size
        self._items: OrderedDict[tuple[str, int], RegionContext] = OrderedDict()
        self._flights: dict[tuple[str, int], threading.Lock] = {}  # one load at a time per region generation
        self._lock = threading.Lock()
        self.hits = self.misses = self.loads = 0

    def get(self, region_id: str) -> RegionContext:
        """The context of a ready region (NotFound / NotReady otherwise).

        A cached context costs one read of the region row (is its generation still the published one?);
        callers fetch it once per frame and pass it on. Concurrent callers of a region that is not loaded
        wait for one load (single flight) instead of loading it each.
        """
        return self.of(self.store.get_region(region_id))

    def of(self, region: Region) -> RegionContext:
        """The context of a region row just read (NotReady unless it is published)."""
        region_id = region.id
        if region.generation == 0 or region.raster_path is None:
            raise NotReady(f"region {region_id!r} is {region.state}, not ready yet")
        key = (region_id, region.generation)
        with self._lock:
            if key in self._items:
                self.hits += 1
                self._items.move_to_end(key)
                return self._items[key]
            flight = self._flights.setdefault(key, threading.Lock())
        try:
            with flight:
                with self._lock:
                    if key in self._items:  # another caller loaded it while this one waited
                        self.hits += 1
                        return self._items[key]
                    self.misses += 1
                return self._load_published(region_id, region)
        finally:
            with self._lock:
                if self._flights.get(key) is flight and not flight.locked():
                    del self._flights[key]

    def _load_published(self, region_id: str, region: Region) -> RegionContext:
        key = (region_id, region.generation)
        # a publish between reading the region and its data: load the new one
        for _ in range(self.config.context.load_attempts):
            try:
                self.loads += 1
                ctx: RegionContext | None = self._load(region)
            except NotReady:
                raise
            except Exception:  # the files of a generation replaced while they were read
                ctx = None
                if self.store.get_region(region_id).generation == region.generation:
                    raise
            now = self.store.get_region(region_id)
            if ctx is not None and now.generation == region.generation:
                break
            region, key = now, (region_id, now.generation)
        else:
            raise NotReady(f"region {region_id!r} keeps changing; try again")
        with self._lock:
            self._items[key] = ctx
            for old in [k for k in self._items if k[0] == region_id and k != key]:
                del self._items[old]
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return ctx

    def _load(self, region: Region) -> RegionContext:
        default = self.encoders
        if region.model_dir is None and region.model_version not in (None, default.version):
            raise NotReady(
                f"region {region.id!r} was encoded with models {region.model_version} but the service runs "
                f"{default.version}: re-ingest it (POST /v1/regions/{region.id}/ingest) to use them"
            )
        cfg = self.config
        raster = WindowReader(self.raster_location(region), round(cfg.context.raster_cache_mb * 2**20))
        grid = grid_over(region, raster.transform, raster.crs, raster.width, raster.height)
        crs = grid.crs
        small = grid.width * grid.height <= cfg.context.global_field_max_px
        field = orientation_field(raster.rgb(0, 0, grid.width, grid.height), cfg.correlate) if small else None
        params = region.params
        alts = (
            float(params.get("altitude_m_min") or self.default_altitudes[0]),
            float(params.get("altitude_m_max") or self.default_altitudes[1]),
        )
        (x0, x1), (y0, y1) = (grid.px_to_crs(np.array([0, grid.width]), np.array([grid.height, 0])))
        wgs84 = FastWgs84(crs, (float(x0), float(x1)), (float(y0), float(y1)))
        realtime = self.encoders.for_model(region.model_dir).realtime
        return RegionContext(
            region=region, grid=grid, raster=raster, pca=self.store.load_pca(region.id), global_field=field,
            altitude_range_m=alts, cells=self._cell_arrays(region), wgs84=wgs84, realtime=realtime,
            store=self.store, features=_map_features(Path(str(region.raster_path))),
        )

    def _cell_arrays(self, region: Region) -> CellArrays | None:
        """Every cell of the region in memory, or None when they would take more than `cell_arrays_max_mb`."""
        if region.cells * CELL_BYTES > self.config.context.cell_arrays_max_mb * 2**20:
            return None
        cells = self.store.cells(region.id)
        xy = np.array([[c.x, c.y] for c in cells], np.float64).reshape(-1, 2)
        vectors = self.store.cell_vectors(region.id, [c.id for c in cells])
        norms = np.array([c.norm for c in cells], np.float32)
        return CellArrays(xy, vectors, norms, np.linalg.norm(vectors, axis=1))

    def drop(self, region_id: str) -> None:
        """Forget a deleted region (and its adapted encoders)."""
        with self._lock:
            for key in [k for k in self._items if k[0] == region_id]:
                model_dir = self._items.pop(key).region.model_dir
                if model_dir is not None:
                    self.encoders.forget(model_dir)


def _stored_location(region: Region) -> str:
    """The working raster's path as the store recorded it at publish."""
    return str(region.raster_path)


def _map_features(raster: Path) -> list[MapFeatures]:
    """The generation's map features (none for a generation ingested before they were extracted)."""
    path = features_path(raster)
    return load_levels(path) if path.exists() else []
