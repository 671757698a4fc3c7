"""Local features (SIFT keypoints and descriptors) of a map generation and of frames.

A generation's map features are extracted once, at ingestion, from the map at its registration
resolution (up to its native resolution, finer than the working raster when the map allows) and
stored beside the working raster (`gN.features.npz`); a frame only describes itself. Keypoints are
kept in buckets of a coarse grid so that the ones inside a search window are found without scanning
the whole map.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import rasterio
from affine import Affine
from rasterio.windows import Window

from app.localize.config import DEFAULT, FeatureConfig
from app.localize.mapped import mapped_member

FORMAT = "vnps-features/1"


@dataclass(frozen=True)
class FrameFeatures:
    """Keypoints of one frame in its own pixels (after an optional shrink by `factor`)."""

    points: np.ndarray  # n x 2 float32, frame pixels (full resolution)
    descriptors: np.ndarray  # n x 128 float32 (RootSIFT)
    width: int
    height: int


def root_sift(descriptors: np.ndarray) -> np.ndarray:
    """RootSIFT (L1-normalise, square root): Euclidean matching of it compares like the Hellinger kernel."""
    d = descriptors.astype(np.float32)
    d /= np.maximum(d.sum(axis=1, keepdims=True), 1e-7)
    return np.sqrt(d)


def detect(gray: np.ndarray, max_features: int, cfg: FeatureConfig,
           mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """SIFT keypoints (n x 2 float32, pixel-centre coordinates) and raw descriptors (n x 128 uint8), only
    where `mask` (uint8, nonzero = valid) allows when given."""
    sift = cv2.SIFT.create(nfeatures=max_features, contrastThreshold=cfg.contrast_threshold,
                           enable_precise_upscale=True)  # keypoints without the half-pixel shift of the doubled octave
    keypoints, descriptors = sift.detectAndCompute(gray, mask)
    if descriptors is None or not keypoints:
        return np.zeros((0, 2), np.float32), np.zeros((0, 128), np.uint8)
    points = np.array([k.pt for k in keypoints], np.float32)
    return points, np.clip(np.rint(descriptors), 0, 255).astype(np.uint8)


def frame_features(rgb: np.ndarray, cfg: FeatureConfig = DEFAULT.features,
                   mask: np.ndarray | None = None) -> FrameFeatures:
    """Features of a frame; frames larger than `cfg.frame_max_side_px` are described at that size. `mask`
    (uint8, the frame's size, nonzero = valid): keypoints only there, away from its edges."""
    h, w = rgb.shape[:2]
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    factor = min(1.0, cfg.frame_max_side_px / max(h, w))
    size = (max(1, round(w * factor)), max(1, round(h * factor)))
    if factor < 1.0:
        gray = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
    inner = None
    if mask is not None:  # no corners on the edge of the valid area
        small = cv2.resize(mask, size, interpolation=cv2.INTER_NEAREST) if factor < 1.0 else mask
        inner = cv2.erode(small, np.ones((9, 9), np.uint8))
    points, raw = detect(gray, cfg.frame_features, cfg, inner)
    if factor < 1.0:  # back to full-resolution pixel coordinates (pixel centres scale about -0.5)
        points = ((points + 0.5) / factor - 0.5).astype(np.float32)
    return FrameFeatures(points, root_sift(raw), w, h)


class MapFeatures:
    """A generation's keypoints in registration pixels, bucketed for window queries.

    With `presorted` (the order `save_levels` wrote), the arrays are used as given, memory-mapped ones
    included: only the bucket index is built, reading the points a chunk at a time.
    """

    def __init__(self, points: np.ndarray, descriptors: np.ndarray, transform: Affine, width: int, height: int,
                 bucket_px: int, presorted: bool = False) -> None:
        self.transform = transform  # registration pixel -> working CRS (north-up, square pixels)
        self.width, self.height = width, height
        self.gsd_m = float(transform.a)
        self.bucket_px = bucket_px
        if presorted:
            self._cols, self._rows, starts = _bucket_index(points, bucket_px)
            if starts is not None:
                self.points, self.descriptors, self._starts = points, descriptors, starts
                return
        bx = np.clip(points[:, 0] // bucket_px, 0, None).astype(np.int64)
        by = np.clip(points[:, 1] // bucket_px, 0, None).astype(np.int64)
        self._cols = int(bx.max(initial=0)) + 1
        order = np.argsort(by * self._cols + bx, kind="stable")
        self.points = np.ascontiguousarray(points[order])
        self.descriptors = np.ascontiguousarray(descriptors[order])
        keys = (by * self._cols + bx)[order]
        self._rows = int(by.max(initial=0)) + 1
        self._starts = np.searchsorted(keys, np.arange(self._rows * self._cols + 1))

    def __len__(self) -> int:
        return len(self.points)

    def inside(self, x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
        """Indices of the keypoints inside the box (registration pixels)."""
        c0, c1 = max(0, int(x0 // self.bucket_px)), min(self._cols - 1, int(x1 // self.bucket_px))
        r0, r1 = max(0, int(y0 // self.bucket_px)), min(self._rows - 1, int(y1 // self.bucket_px))
        if c0 > c1 or r0 > r1:
            return np.zeros(0, np.int64)
        spans = [np.arange(self._starts[r * self._cols + c0], self._starts[r * self._cols + c1 + 1])
                 for r in range(r0, r1 + 1)]
        idx = np.concatenate(spans) if spans else np.zeros(0, np.int64)
        p = self.points[idx]
        keep = (p[:, 0] >= x0) & (p[:, 0] < x1) & (p[:, 1] >= y0) & (p[:, 1] < y1)
        return idx[keep]

def _bucket_index(points: np.ndarray, bucket_px: int, chunk: int = 1 << 20) -> tuple[int, int, np.ndarray | None]:
    """(cols, rows, bucket starts) of points already in bucket order, read `chunk` points at a time; starts
    None when they are not in that order."""
    cols = rows = 1
    for p in _chunks(points, chunk):
        cols = max(cols, int(np.clip(p[:, 0] // bucket_px, 0, None).max(initial=0)) + 1)
        rows = max(rows, int(np.clip(p[:, 1] // bucket_px, 0, None).max(initial=0)) + 1)
    counts = np.zeros(rows * cols, np.int64)
    last = -1
    for p in _chunks(points, chunk):
        keys = (np.clip(p[:, 1] // bucket_px, 0, None).astype(np.int64) * cols
                + np.clip(p[:, 0] // bucket_px, 0, None).astype(np.int64))
        if len(keys) and (keys[0] < last or np.any(np.diff(keys) < 0)):
            return cols, rows, None
        last = int(keys[-1]) if len(keys) else last
        counts += np.bincount(keys, minlength=rows * cols)
    return cols, rows, np.concatenate([[0], np.cumsum(counts)])


def _chunks(points: np.ndarray, chunk: int) -> Iterator[np.ndarray]:
    """`points` a chunk of rows at a time; a memory-mapped array is read with plain file reads, so that
    building the index leaves none of its pages mapped into the process."""
    if not isinstance(points, np.memmap) or points.filename is None:
        for i in range(0, len(points), chunk):
            yield np.asarray(points[i : i + chunk])
        return
    row = points.dtype.itemsize * points.shape[1]
    with open(points.filename, "rb") as f:
        for i in range(0, len(points), chunk):
            f.seek(points.offset + i * row)
            n = min(chunk, len(points) - i)
            yield np.frombuffer(f.read(n * row), points.dtype).reshape(n, points.shape[1])


def save_levels(levels: list[MapFeatures], path: Path) -> None:
    """Write a generation's feature levels (finest last) in one file, atomically."""
    arrays: dict[str, np.ndarray] = {"format": np.array(FORMAT), "levels": np.array(len(levels))}
    for i, f in enumerate(levels):
        arrays |= {f"points_{i}": f.points, f"descriptors_{i}": f.descriptors,
                   f"transform_{i}": np.array(f.transform[:6], np.float64),
                   f"size_{i}": np.array([f.width, f.height, f.bucket_px], np.int64)}
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as out:
        np.savez(out, **arrays)  # type: ignore[arg-type]  # numpy's stub takes the keywords as allow_pickle
    tmp.replace(path)


def load_levels(path: Path) -> list[MapFeatures]:
    """Read the levels written by `save_levels`; points and descriptors are memory-mapped from the file
    (pages are read only where a frame looks), small arrays are read."""
    with np.load(path, allow_pickle=False) as doc:
        if str(doc["format"]) != FORMAT:
            raise ValueError(f"{path.name} is not a {FORMAT} file")
        levels = []
        for i in range(int(doc["levels"])):
            width, height, bucket = (int(v) for v in doc[f"size_{i}"])
            points = mapped_member(path, f"points_{i}")
            descriptors = mapped_member(path, f"descriptors_{i}")
            if points is None or descriptors is None:  # a compressed member: read it
                points, descriptors = doc[f"points_{i}"], doc[f"descriptors_{i}"]
            if points.ndim != 2 or points.shape[1] != 2 or len(descriptors) != len(points):
                raise ValueError(f"{path.name}: level {i} has malformed arrays")
            levels.append(MapFeatures(points, descriptors, Affine(*doc[f"transform_{i}"]), width, height, bucket,
                                      presorted=True))
    return levels


def nearest_level(levels: list[MapFeatures], frame_gsd_m: float) -> MapFeatures:
    """The level whose pixel size is closest to the frame's (in ratio)."""
    return min(levels, key=lambda f: abs(np.log(f.gsd_m / frame_gsd_m)))


def extract_map_features(raster: Path, cfg: FeatureConfig = DEFAULT.features) -> MapFeatures:
    """Keypoints of a north-up RGB GeoTIFF, tile by tile (memory bounded by the tile), away from nodata."""
    points: list[np.ndarray] = []
    descriptors: list[np.ndarray] = []
    tile, pad = cfg.tile_px, cfg.tile_overlap_px
    with rasterio.open(raster) as ds:
        width, height = ds.width, ds.height
        for ty in range(0, height, tile):
            for tx in range(0, width, tile):
                x0, y0 = max(0, tx - pad), max(0, ty - pad)
                x1, y1 = min(width, tx + tile + pad), min(height, ty + tile + pad)
                window = Window(x0, y0, x1 - x0, y1 - y0)
                rgb = np.moveaxis(ds.read([1, 2, 3], window=window), 0, -1)
                valid = ds.read_masks(1, window=window) > 0
                if valid.sum() < 64:
                    continue
                gray = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
                budget = max(16, round(cfg.features_per_mpx * (x1 - x0) * (y1 - y0) / 1e6))
                pts, raw = detect(gray, budget, cfg)
                if not len(pts):
                    continue
                inner = cv2.erode(valid.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0  # no edge-of-data corners
                ix = np.clip(np.rint(pts[:, 0]).astype(int), 0, gray.shape[1] - 1)
                iy = np.clip(np.rint(pts[:, 1]).astype(int), 0, gray.shape[0] - 1)
                corner = pts + 0.5 + (x0, y0)  # corner convention on the whole raster
                core = ((corner[:, 0] >= tx) & (corner[:, 0] < tx + tile) & (corner[:, 1] >= ty)
                        & (corner[:, 1] < ty + tile) & inner[iy, ix])
                points.append(corner[core].astype(np.float32))
                descriptors.append(raw[core])
        transform = ds.transform
    pts_all = np.concatenate(points) if points else np.zeros((0, 2), np.float32)
    desc_all = np.concatenate(descriptors) if descriptors else np.zeros((0, 128), np.uint8)
    return MapFeatures(pts_all, desc_all, transform, width, height, cfg.bucket_px)
