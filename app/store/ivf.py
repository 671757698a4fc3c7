"""Inverted-file partitioning of a region's vectors: search cost grows with sqrt(cells), not cells."""

from __future__ import annotations

import math

import numpy as np

IVF_MIN_CELLS = 20_000  # smaller regions are searched exhaustively (one partition)
PROBE_CANDIDATES = 8192  # cells a query should scan: lists probed = this / the mean list length
PROBE_MIN = 6  # never fewer lists, however long they are
PROBE_MAX = 64  # never more, however short
TRAIN_SAMPLE = 50_000
ITERATIONS = 12
ASSIGN_CHUNK = 65_536


def list_count(cells: int) -> int:
    """Lists for a region of `cells` cells: about sqrt(cells); 0 means no index."""
    return 0 if cells < IVF_MIN_CELLS else int(math.sqrt(cells))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)


def train_centroids(vectors: np.ndarray, lists: int, seed: int = 0) -> np.ndarray:
    """Spherical k-means on a sample of the vectors: `lists` unit centroids."""
    rng = np.random.default_rng(seed)
    data = _unit(vectors[rng.choice(len(vectors), min(len(vectors), TRAIN_SAMPLE), replace=False)])
    centroids = data[rng.choice(len(data), lists, replace=False)].copy()
    for _ in range(ITERATIONS):
        labels = assign(data, centroids)
        sums = np.zeros_like(centroids)
        np.add.at(sums, labels, data)
        empty = np.linalg.norm(sums, axis=1) == 0
        sums[empty] = data[rng.choice(len(data), int(empty.sum()))]
        centroids = _unit(sums)
    return centroids.astype(np.float32)


def assign(vectors: np.ndarray, centroids: np.ndarray) -> np.ndarray:
    """Index of the nearest centroid (cosine) of every vector, in chunks."""
    out = np.empty(len(vectors), np.int64)
    for start in range(0, len(vectors), ASSIGN_CHUNK):
        chunk = _unit(vectors[start : start + ASSIGN_CHUNK])
        out[start : start + len(chunk)] = np.argmax(chunk @ centroids.T, axis=1)
    return out


def probe_count(lists: int) -> int:
    """Lists to probe in an index of `lists` lists: about PROBE_CANDIDATES cells, within PROBE_MIN..PROBE_MAX.

    Lists hold about sqrt(cells) = `lists` cells each (`list_count`), so a fixed number of probes scans more
    cells as a region grows: 8 probes give recall@10 0.947 at 1e5 cells but cost 22.6 ms at 5e6. Scanning a
    fixed number of cells instead keeps recall and latency level across sizes (measured in
    scripts/bench_knn.py; see the README's "Running at scale").
    """
    return int(min(max(math.ceil(PROBE_CANDIDATES / max(lists, 1)), PROBE_MIN), PROBE_MAX, max(lists, 1)))


def probe(query: np.ndarray, centroids: np.ndarray, nprobe: int | None = None) -> list[int]:
    """The `nprobe` lists nearest to the query (default `probe_count`), best first."""
    sims = centroids @ (query / max(float(np.linalg.norm(query)), 1e-12))
    n = min(probe_count(len(centroids)) if nprobe is None else nprobe, len(centroids))
    return [int(i) for i in np.argsort(-sims)[:n]]
