"""Real cell vectors for the k-NN benchmark, and larger sets synthesized from them.

The real vectors are what ingestion stores: NAIP dates and the Turku mosaic are ingested through the
service (`open_services(...).ingest_here`) and their stored (PCA-compressed) vectors read back through the
region store. Synthetic cells are perturbed real ones: a real vector moved part of the way towards one of
its real nearest neighbours, plus noise shaped by the real vectors' own covariance (not i.i.d. Gaussian),
scaled to a fraction of the typical distance between neighbouring real cells.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from app.config import Settings
from app.services import open_services

NAIP_DATES = ("20090818", "20120731", "20150926", "20200831")
NEIGHBOURS = 8  # real neighbours a synthetic cell may move towards
MIX_MAX = 0.5  # at most half-way to that neighbour
NOISE_FRACTION = 0.25  # noise norm, as a fraction of the median distance between neighbouring real cells
CHUNK = 100_000  # synthetic vectors generated (and exact-searched) per step


def naip_maps(data: Path) -> list[Path]:
    """The NAIP dates the benchmark ingests."""
    folder = data / "naip_multitemporal_nd"
    return [folder / f"m_4709963_se_14_1_{d}.tif" for d in NAIP_DATES]


def turku_map(data: Path, cache: Path) -> Path:
    """The Turku mosaic `vnps eval --full` builds (built here into `cache` when it is not there yet)."""
    from app.eval.full import turku_mosaic

    return turku_mosaic(data, cache)


def ingest_vectors(maps: list[Path]) -> dict[str, np.ndarray]:
    """Ingest every map as a region in a throw-away data directory; the stored vectors of each, by map name."""
    out: dict[str, np.ndarray] = {}
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(data_dir=Path(tmp), auth=False)
        with open_services(settings, ort_threads=2) as services:
            for path in maps:
                t0 = time.perf_counter()
                region, job = services.ingest_here(path, path.stem, {})
                if job.state != "succeeded":
                    raise SystemExit(f"ingestion of {path.name} failed: {job.error}")
                cells = services.stores.regions.cells(region.id)
                out[path.stem] = services.stores.regions.cell_vectors(region.id, [c.id for c in cells])
                print(f"  ingested {path.name}: {len(cells)} cells in {time.perf_counter() - t0:.1f} s", flush=True)
    return out


def real_vectors(data: Path, cache: Path) -> tuple[np.ndarray, np.ndarray]:
    """(vectors, source index per vector) of the NAIP dates and the Turku mosaic, cached in `cache`."""
    saved = cache / "knn_real_vectors.npz"
    if saved.exists():
        with np.load(saved) as z:
            return z["vectors"], z["source"]
    per_map = ingest_vectors([*naip_maps(data), turku_map(data, cache)])
    vectors = np.concatenate(list(per_map.values())).astype(np.float32)
    source = np.concatenate([np.full(len(v), i, np.int32) for i, v in enumerate(per_map.values())])
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(saved, vectors=vectors, source=source, names=np.array(list(per_map)))
    return vectors, source


def unit(v: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length (cosine search ranks by direction only)."""
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)


class Perturber:
    """Synthesizes cells from real ones; every chunk is reproducible from (seed, chunk index)."""

    def __init__(self, real: np.ndarray, source: np.ndarray) -> None:
        self.real = real.astype(np.float32)
        u = unit(self.real)
        sims = u @ u.T
        sims[source[:, None] != source[None, :]] = -np.inf  # neighbours come from the same map
        np.fill_diagonal(sims, -np.inf)
        self.neighbours = np.argsort(-sims, axis=1)[:, :NEIGHBOURS]
        nearest = self.real[self.neighbours[:, 0]]
        self.spacing = float(np.median(np.linalg.norm(self.real - nearest, axis=1)))
        centred = self.real - self.real.mean(0)
        _, s, vt = np.linalg.svd(centred, full_matrices=False)
        shape = (s[:, None] * vt) / np.sqrt(len(self.real))  # z @ shape ~ N(0, covariance)
        self.shape = (shape * (NOISE_FRACTION * self.spacing / np.sqrt((s**2).sum() / len(self.real)))).astype(
            np.float32)

    def chunk(self, seed: int, index: int, n: int) -> np.ndarray:
        """`n` synthetic vectors (float32, N x dim)."""
        rng = np.random.default_rng([seed, index])
        base = rng.integers(0, len(self.real), n)
        partner = self.neighbours[base, rng.integers(0, NEIGHBOURS, n)]
        t = rng.uniform(0.0, MIX_MAX, (n, 1)).astype(np.float32)
        a = self.real[base]
        v = a + t * (self.real[partner] - a) + rng.standard_normal((n, len(self.shape)), np.float32) @ self.shape
        return v.astype(np.float32)

    def chunks(self, seed: int, total: int) -> Iterator[tuple[int, np.ndarray]]:
        """(offset, vectors) chunks that make `total` synthetic vectors."""
        for i, start in enumerate(range(0, total, CHUNK)):
            yield start, self.chunk(seed, i, min(CHUNK, total - start))
