"""Request forms read as they arrive: file parts streamed to disk (or memory) with their size limit
enforced while reading, small text fields, and nothing spooled anywhere else.

The routes that take files read their body here, after authentication (a dependency that only reads
headers): a request without a valid key is answered before a byte of its body is read. A refused or
failed upload leaves no file behind.
"""

from __future__ import annotations

import codecs
import os
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any
from urllib.parse import parse_qsl

import python_multipart
from fastapi import Request
from fastapi.concurrency import run_in_threadpool
from python_multipart.exceptions import FormParserError
from python_multipart.multipart import parse_options_header
from starlette.requests import ClientDisconnect

from app.errors import InvalidInput, TooLarge

if TYPE_CHECKING:
    from python_multipart.multipart import MultipartCallbacks

MAX_FIELD_BYTES = 64 * 1024  # a text field
MAX_FIELDS = 1000
MAX_TEXT_BYTES = 1 << 20  # all text fields together
WRITE_BYTES = 1 << 20  # file data is written in batches of about this much


@dataclass
class Form:
    """A parsed form: its text fields and at most one file (on disk or in memory)."""

    fields: dict[str, str] = field(default_factory=dict)
    path: Path | None = None  # the file part, written to disk
    data: bytes | None = None  # the file part, in memory
    filename: str | None = None

    def discard(self) -> None:
        """Remove the file written to disk, if any."""
        if self.path is not None:
            self.path.unlink(missing_ok=True)
            self.path = None


@dataclass
class _Part:
    name: str = ""
    filename: str | None = None
    data: bytearray = field(default_factory=bytearray)
    disposition: bytes = b""


class _Reader:
    """python-multipart callbacks that keep fields in memory and send the one file part to a sink."""

    def __init__(self, file_field: str, max_file_bytes: int, folder: Path | None, charset: str) -> None:
        self.file_field = file_field
        self.max_file_bytes = max_file_bytes
        self.folder = folder
        self.charset = charset
        self.form = Form()
        self.part = _Part()
        self.header_name = b""
        self.header_value = b""
        self.file_bytes = 0
        self.pending = bytearray()  # file data not yet written
        self.sink: IO[bytes] | None = None
        self.in_file = False
        self.text_bytes = 0

    def callbacks(self) -> MultipartCallbacks:
        return {"on_part_begin": self.on_part_begin, "on_part_data": self.on_part_data,
                "on_part_end": self.on_part_end, "on_header_field": self.on_header_field,
                "on_header_value": self.on_header_value, "on_header_end": self.on_header_end,
                "on_headers_finished": self.on_headers_finished}

    def on_part_begin(self) -> None:
        self.part = _Part()

    def on_header_field(self, data: bytes, start: int, end: int) -> None:
        self.header_name += data[start:end]

    def on_header_value(self, data: bytes, start: int, end: int) -> None:
        self.header_value += data[start:end]
        if len(self.header_value) > MAX_FIELD_BYTES:
            raise InvalidInput("a multipart header is too long")

    def on_header_end(self) -> None:
        if self.header_name.lower() == b"content-disposition":
            self.part.disposition = self.header_value
        self.header_name, self.header_value = b"", b""

    def on_headers_finished(self) -> None:
        _, options = parse_options_header(self.part.disposition)
        if b"name" not in options:
            raise InvalidInput('every form part needs a Content-Disposition "name"')
        self.part.name = options[b"name"].decode(self.charset, errors="replace")
        if b"filename" in options:
            self.part.filename = options[b"filename"].decode(self.charset, errors="replace")
        self.in_file = self.part.name == self.file_field
        if self.in_file:
            if self.form.filename is not None or self.form.path is not None:
                raise InvalidInput(f"give one `{self.file_field}` only")
            self.form.filename = self.part.filename or self.file_field
            if self.folder is not None:
                suffix = Path(self.form.filename).suffix.lower()[:8]
                suffix = suffix if suffix.isascii() and suffix[1:].isalnum() else ".bin"
                self.folder.mkdir(parents=True, exist_ok=True)
                self.form.path = self.folder / f"{uuid.uuid4().hex}{suffix or '.bin'}.partial"
                self.sink = self.form.path.open("wb")
        elif len(self.form.fields) >= MAX_FIELDS:
            raise InvalidInput(f"a form has at most {MAX_FIELDS} fields")

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        chunk = data[start:end]
        if self.in_file:
            self.file_bytes += len(chunk)
            if self.file_bytes > self.max_file_bytes:
                raise TooLarge(f"the `{self.file_field}` is larger than the limit of "
                               f"{self.max_file_bytes / 2**20:g} MiB")
            self.pending += chunk
        else:
            if len(self.part.data) + len(chunk) > MAX_FIELD_BYTES:
                raise InvalidInput(f"the form field `{self.part.name}` is longer than {MAX_FIELD_BYTES} bytes")
            self.part.data += chunk

    def on_part_end(self) -> None:
        if not self.in_file:  # a field given twice: the last one counts (as in any form parser)
            self.text_bytes += len(self.part.data)
            if self.text_bytes > MAX_TEXT_BYTES:
                raise TooLarge(f"the form's text fields are larger than {MAX_TEXT_BYTES // 1024} KiB together")
            self.form.fields[self.part.name] = self.part.data.decode(self.charset, errors="replace")
        self.in_file = False

    async def flush(self, final: bool = False) -> None:
        """Write pending file data (off the event loop) once there is enough of it, or at the end."""
        if not self.pending or not (final or len(self.pending) >= WRITE_BYTES):
            return
        data, self.pending = bytes(self.pending), bytearray()
        if self.sink is not None:
            await run_in_threadpool(self.sink.write, data)
        else:
            self.form.data = (self.form.data or b"") + data

    def close(self) -> None:
        if self.sink is not None:
            self.sink.close()
            self.sink = None


async def read_form(request: Request, file_field: str, max_file_bytes: int, folder: Path | None = None) -> Form:
    """Read a multipart (or urlencoded) form; the file part `file_field` goes to a new file in `folder`
    (in memory when None). TooLarge past `max_file_bytes` (from Content-Length, or while reading);
    InvalidInput for a malformed form. The caller owns `form.path` (see `Form.discard`)."""
    content_type = request.headers.get("content-type", "")
    kind, params = parse_options_header(content_type)
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > max_file_bytes + 2 * MAX_TEXT_BYTES:
        raise TooLarge(f"the request is larger than the limit of {max_file_bytes / 2**20:g} MiB")
    if kind == b"application/x-www-form-urlencoded":
        return await _urlencoded(request)
    if kind != b"multipart/form-data" or b"boundary" not in params:
        raise InvalidInput("send the fields as multipart/form-data")
    charset = _charset(params.get(b"charset", b"utf-8"))
    reader = _Reader(file_field, max_file_bytes, folder, charset)
    try:
        parser = python_multipart.MultipartParser(params[b"boundary"], reader.callbacks())
        async for chunk in request.stream():
            parser.write(chunk)
            await reader.flush()
        parser.finalize()
        await reader.flush(final=True)
        reader.close()
        if reader.form.path is not None:
            final = reader.form.path.with_name(reader.form.path.name.removesuffix(".partial"))
            os.replace(reader.form.path, final)
            reader.form.path = final
        return reader.form
    except FormParserError as exc:
        reader.close()
        reader.form.discard()
        raise InvalidInput("the multipart body is malformed") from exc
    except BaseException:
        reader.close()
        reader.form.discard()
        raise


async def _urlencoded(request: Request) -> Form:
    body = bytearray()
    try:
        async for chunk in request.stream():
            body += chunk
            if len(body) > MAX_TEXT_BYTES:
                raise TooLarge("the form is too large")
    except ClientDisconnect:
        raise
    pairs = parse_qsl(body.decode("latin-1"), keep_blank_values=True)
    if len(pairs) > MAX_FIELDS:
        raise InvalidInput(f"a form has at most {MAX_FIELDS} fields")
    return Form(fields=dict(pairs))


def _charset(value: Any) -> str:
    name = value.decode("latin-1") if isinstance(value, bytes) else str(value)
    try:
        return codecs.lookup(name).name
    except LookupError:
        return "latin-1"
