"""Ending child processes the service, its evaluation and its tests start."""

from __future__ import annotations

import subprocess
from typing import Any


def stop_process(proc: subprocess.Popen[Any]) -> None:
    """End a child process that may still run: SIGTERM, 15 s to exit, then SIGKILL (and reap it)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
