"""Per-region PCA that compresses encoder vectors to the stored width."""

from __future__ import annotations

import numpy as np

from app.store.models import VECTOR_DIM, Pca


def l2_normalise(vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors and the original norms."""
    norms = np.linalg.norm(vectors, axis=1)
    return vectors / np.maximum(norms, 1e-12)[:, None], norms


def fit_pca(vectors: np.ndarray, dim: int = VECTOR_DIM) -> Pca:
    """Fit a PCA on unit-normalised vectors; components beyond the data's rank are zero rows."""
    unit, _ = l2_normalise(vectors.astype(np.float64))
    mean = unit.mean(axis=0)
    centred = unit - mean
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    keep = min(dim, vt.shape[0])
    comps = np.zeros((dim, unit.shape[1]))
    comps[:keep] = vt[:keep]
    var = s**2
    explained = float(var[:keep].sum() / max(var.sum(), 1e-12))
    return Pca(mean=mean.astype(np.float32), components=comps.astype(np.float32), explained=explained)


def project(pca: Pca, vectors: np.ndarray) -> np.ndarray:
    """Unit-normalise, centre and project: N x VECTOR_DIM float32."""
    unit, _ = l2_normalise(np.asarray(vectors, np.float32))
    return ((unit - pca.mean) @ pca.components.T).astype(np.float32)
