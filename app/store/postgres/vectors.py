"""pgvector's `vector` on the wire: numpy float32 arrays in, raw binary values out and decoded in bulk."""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Any

import numpy as np
from psycopg import Connection
from psycopg.adapt import Dumper, Loader
from psycopg.pq import Format

HEADER = struct.Struct(">HH")  # dimensions, unused; then the values as big-endian float4


def to_binary(vector: np.ndarray) -> bytes:
    """One vector in pgvector's binary format."""
    values = np.asarray(vector, dtype=">f4").ravel()
    return HEADER.pack(len(values), 0) + values.tobytes()


def decode(blobs: Sequence[bytes], dim: int) -> np.ndarray:
    """Binary `vector` values of one width as an N x dim float32 matrix."""
    if not blobs:
        return np.zeros((0, dim), np.float32)
    raw = np.frombuffer(b"".join(blobs), dtype=np.uint8).reshape(len(blobs), HEADER.size + 4 * dim)
    return np.ascontiguousarray(raw[:, HEADER.size :]).view(">f4").astype(np.float32)


class _VectorDumper(Dumper):
    format = Format.BINARY

    def dump(self, obj: Any) -> bytes:
        return to_binary(obj)


class _VectorLoader(Loader):
    format = Format.BINARY

    def load(self, data: Any) -> bytes:
        return bytes(data)


def register_vectors(conn: Connection[Any], vector_oid: int) -> None:
    """numpy arrays passed as `%b` become `vector` values; `vector` columns read in binary come back as bytes."""
    dumper = type("NumpyVectorDumper", (_VectorDumper,), {"oid": vector_oid})
    conn.adapters.register_dumper(np.ndarray, dumper)
    conn.adapters.register_loader(vector_oid, _VectorLoader)
