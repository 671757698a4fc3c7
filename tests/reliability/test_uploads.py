"""Upload bodies are read only after the key is checked, and streamed with the size limit enforced while
they arrive: nothing is stored for a refused request, anywhere (the data directory or temporary files)."""

from __future__ import annotations

import os
import socket
import tempfile
import threading
import time
from pathlib import Path

import pytest
from support import ServerThread, make_settings

from app.config import Settings
from app.store import open_stores

MB = 2**20


def tree_bytes(*folders: Path) -> int:
    """Bytes stored under the folders: their files, and the files this process holds open there, named or
    not (a spooled temporary file is unlinked, or was never linked: it shows only as an open descriptor)."""
    total = 0
    for folder in folders:
        for path in folder.rglob("*"):
            try:
                total += path.stat().st_size if path.is_file() else 0
            except FileNotFoundError:
                pass
    roots = [str(f.resolve()) for f in folders]
    for fd in Path("/proc/self/fd").iterdir():
        try:
            target = os.readlink(fd)
            if target.startswith(tuple(roots)) and target.endswith("(deleted)"):
                total += os.stat(fd).st_size
            elif target.startswith(tuple(roots)) and "/#" in target:  # O_TMPFILE: never had a name
                total += os.stat(fd).st_size
        except (FileNotFoundError, OSError):
            pass
    return total


class Sampler:
    """Samples how much is stored under some folders every 20 ms, keeping the largest value."""

    def __init__(self, *folders: Path) -> None:
        self.folders = folders
        self.peak = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self.stop.wait(0.02):
            self.peak = max(self.peak, tree_bytes(*self.folders))

    def __enter__(self) -> Sampler:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(5)
        self.peak = max(self.peak, tree_bytes(*self.folders))


def send_upload(port: int, total_bytes: int, headers: dict[str, str], chunked: bool = False,
                timeout_s: float = 60.0) -> tuple[int | None, int]:
    """POST a multipart upload of `total_bytes` generated 1 MiB at a time (never held in memory), with a
    Content-Length or `chunked`; returns (HTTP status or None, bytes sent before the server answered)."""
    boundary = "vnpsboundary"
    head = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"name\"\r\n\r\nbig\r\n--{boundary}\r\n"
            f"Content-Disposition: form-data; name=\"file\"; filename=\"big.tif\"\r\nContent-Type: image/tiff\r\n\r\n"
            ).encode()
    tail = f"\r\n--{boundary}--\r\n".encode()
    length = len(head) + total_bytes + len(tail)
    framing = "Transfer-Encoding: chunked" if chunked else f"Content-Length: {length}"
    request = ["POST /v1/regions HTTP/1.1", f"Host: 127.0.0.1:{port}", framing,
               f"Content-Type: multipart/form-data; boundary={boundary}", *(f"{k}: {v}" for k, v in headers.items())]

    def framed(data: bytes) -> bytes:
        return f"{len(data):x}\r\n".encode() + data + b"\r\n" if chunked else data

    chunk = b"II*\x00" + bytes(MB - 4)
    sent = 0
    deadline = time.monotonic() + timeout_s
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(("\r\n".join(request) + "\r\n\r\n").encode() + framed(head))
        sock.settimeout(0.001)
        answer = b""
        try:
            while sent < total_bytes and time.monotonic() < deadline:
                try:
                    answer += sock.recv(65536)
                    if answer:
                        break  # the server answered before the body ended
                except TimeoutError:
                    pass
                sock.settimeout(10)
                sock.sendall(framed(chunk[: min(MB, total_bytes - sent)]))
                sent += min(MB, total_bytes - sent)
                sock.settimeout(0.001)
            sock.settimeout(10)
            if not answer:
                sock.sendall(framed(tail) + (b"0\r\n\r\n" if chunked else b""))
        except (BrokenPipeError, ConnectionResetError):
            pass
        try:
            while b"\r\n" not in answer:
                more = sock.recv(65536)
                if not more:
                    break
                answer += more
        except (TimeoutError, ConnectionResetError):
            pass
    status = int(answer.split(b" ", 2)[1]) if answer.startswith(b"HTTP/1.1 ") else None
    return status, sent


@pytest.fixture
def spool(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The temporary directory of this process (where spooled form files would go), made observable."""
    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def serve(tmp_path: Path, model_dir: Path, max_upload_mb: float) -> tuple[ServerThread, Settings, str]:
    """A server with auth on and an operator key."""
    settings = make_settings(tmp_path / "data", model_dir, auth=True, max_upload_mb=max_upload_mb)
    stores = open_stores(settings)
    _, secret = stores.keys.create_key("op", "operator")
    stores.close()
    return ServerThread(settings), settings, secret


def test_an_unauthenticated_300_mb_upload_stores_nothing(tmp_path: Path, model_dir: Path, spool: Path) -> None:
    running, settings, _ = serve(tmp_path, model_dir, 512.0)  # the default limit: 300 MB may come in
    with running, Sampler(settings.data_dir, spool) as stored:
        status, sent = send_upload(running.port, 300 * MB, {})
    assert status == 401
    assert stored.peak < MB, f"{stored.peak / MB:.1f} MiB stored for an unauthenticated request"


def test_an_oversize_upload_is_cut_while_it_arrives(tmp_path: Path, model_dir: Path, spool: Path) -> None:
    """Over the limit (2 MiB here), chunked so that no Content-Length tells the size first: refused while
    reading, never more than the limit stored on the way, nothing left behind."""
    running, settings, secret = serve(tmp_path, model_dir, 2.0)
    with running, Sampler(settings.data_dir, spool) as stored:
        status, _ = send_upload(running.port, 40 * MB, {"Authorization": f"Bearer {secret}"}, chunked=True)
    assert status == 413
    assert stored.peak <= 3 * MB, f"{stored.peak / MB:.1f} MiB stored on the way to a 413"
    assert tree_bytes(settings.files.uploads, spool) == 0
