"""Memory-mapping one array of an uncompressed `.npz` file (as `np.savez` writes them)."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

_LOCAL_HEADER = 30  # bytes of a ZIP local file header before its name and extra field


def mapped_member(path: Path, name: str) -> np.ndarray | None:
    """The array `name` of the `.npz` at `path`, memory-mapped read-only; None when it is compressed,
    missing, or not a plain little-endian numeric array."""
    with zipfile.ZipFile(path) as archive:
        try:
            info = archive.getinfo(name + ".npy")
        except KeyError:
            return None
        if info.compress_type != zipfile.ZIP_STORED:
            return None
    with path.open("rb") as f:
        f.seek(info.header_offset)
        header = f.read(_LOCAL_HEADER)
        if len(header) < _LOCAL_HEADER or header[:4] != b"PK\x03\x04":
            return None
        name_len = int.from_bytes(header[26:28], "little")
        extra_len = int.from_bytes(header[28:30], "little")
        start = info.header_offset + _LOCAL_HEADER + name_len + extra_len
        f.seek(start)
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            return None
        offset = f.tell()
    if fortran or dtype.hasobject or dtype.kind not in "biuf" or dtype.byteorder == ">":
        return None
    count = int(np.prod(shape)) if shape else 1
    if offset - start + count * dtype.itemsize > info.file_size:
        return None
    if count == 0:
        return np.zeros(shape, dtype)
    return np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=tuple(shape))
