"""Servers for the reliability suite: `vnps serve` in its own process, bound to 127.0.0.1, with its memory
read from /proc; and PNG decompression bombs."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import time
import zlib
from pathlib import Path

import httpx
from support import REPO, free_port

from app.config import Settings
from app.processes import stop_process

ADDRESS_SPACE_LIMIT = 6 * 2**30  # a safety net: the server process can never take the machine down


def status_kb(pid: int, field: str) -> int:
    """A `VmRSS`-like field of /proc/PID/status, in KiB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise KeyError(field)


class ServerProcess:
    """`python -m app.cli serve` (the `vnps serve` command) on 127.0.0.1 with the given settings."""

    def __init__(self, settings: Settings, log_path: Path, **env: str) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.ws_url = f"ws://127.0.0.1:{self.port}"
        self.env = os.environ | {
            "PYTHONPATH": str(REPO), "VNPS_DATA_DIR": str(settings.data_dir), "VNPS_MODEL_DIR": str(settings.model_dir),
            "VNPS_AUTH": "true" if settings.auth else "false", "VNPS_ORT_THREADS": "1", "VNPS_RUN_WORKER": "false",
        } | env
        self.log_path = log_path
        self.proc: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> ServerProcess:
        def limits() -> None:
            resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE_LIMIT, ADDRESS_SPACE_LIMIT))

        log = self.log_path.open("wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--no-worker", "--host", "127.0.0.1", "--port", str(self.port)],
            cwd=REPO, env=self.env, stdout=log, stderr=subprocess.STDOUT, preexec_fn=limits)
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the server exited: {self.log_path.read_text()[-2000:]}")
            try:
                if httpx.get(f"{self.url}/healthz", timeout=2).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        self.__exit__()
        raise RuntimeError("the server did not start within 90 s")

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None:
            stop_process(self.proc)

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def rss_mb(self) -> float:
        return status_kb(self.pid, "VmRSS") / 1024

    def reset_peak(self) -> None:
        """Reset the process's peak RSS (VmHWM) to its current RSS."""
        Path(f"/proc/{self.pid}/clear_refs").write_text("5")

    def peak_mb(self) -> float:
        return status_kb(self.pid, "VmHWM") / 1024


def png_bomb(width: int, height: int) -> bytes:
    """A real grey PNG of `width` x `height` black pixels: a few hundred KB that decode to width x height bytes."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return len(data).to_bytes(4, "big") + kind + data + zlib.crc32(kind + data).to_bytes(4, "big")

    packer = zlib.compressobj(9)
    row = bytes(width + 1)  # filter byte + pixels
    parts = [packer.compress(row * 64) for _ in range(height // 64)]
    parts += [packer.compress(row * (height % 64)), packer.flush()]
    header = width.to_bytes(4, "big") + height.to_bytes(4, "big") + bytes([8, 0, 0, 0, 0])
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", b"".join(parts)) + chunk(b"IEND", b"")

