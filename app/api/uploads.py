"""Reading uploads with size limits, off the event loop."""

from __future__ import annotations

import uuid
from pathlib import Path

from fastapi import UploadFile

from app.errors import InvalidInput, TooLarge

CHUNK = 1 << 20


async def save_upload(upload: UploadFile, folder: Path, max_bytes: int) -> Path:
    """Stream an upload to `folder`, refusing it (and deleting the partial file) past `max_bytes`."""
    folder.mkdir(parents=True, exist_ok=True)
    suffix = Path(upload.filename or "upload").suffix.lower()[:8] or ".bin"
    path = folder / f"{uuid.uuid4().hex}{suffix}"
    size = 0
    try:
        with path.open("wb") as out:
            while chunk := await upload.read(CHUNK):
                size += len(chunk)
                if size > max_bytes:
                    raise TooLarge(f"the upload is larger than the limit of {max_bytes / 2**20:g} MiB")
                out.write(chunk)
    except BaseException:
        path.unlink(missing_ok=True)
        raise
    if size == 0:
        path.unlink(missing_ok=True)
        raise InvalidInput("the uploaded file is empty")
    return path


async def read_upload(upload: UploadFile, max_bytes: int) -> bytes:
    """An upload's bytes, refused past `max_bytes`."""
    data = await upload.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise TooLarge(f"the image is larger than the limit of {max_bytes / 2**20:g} MiB")
    return data
