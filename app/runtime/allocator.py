"""The C memory allocator the server runs on: jemalloc where the system has it, else the C library's own.

A frame's large transient buffers (a region search's correlation, SIFT's pyramid, the decoded frame) come
and go on several threads at once. glibc's malloc keeps what each thread frees in that thread's arena, at
its largest frame's size, so a loaded server holds about 35 MB per frame thread that no live object uses;
handing those pages back (a fixed mmap threshold) costs a page fault and a cross-core TLB flush per buffer
(a quarter more CPU per frame, measured). jemalloc shares a few arenas between the threads and returns
freed pages on a timer from a background thread (`MALLOC_CONF` below): under the same load the server sits
25-45 MB lower most of the time, at the same CPU (its peak no lower; README, Measured results).

jemalloc cannot be switched on inside a running process: `vnps serve` starts itself again with jemalloc
preloaded (`LD_PRELOAD`) when `VNPS_ALLOCATOR` allows it and the library is installed (Debian/Ubuntu:
`libjemalloc2`; the Docker image has it).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import os
import sys
from collections.abc import Mapping
from pathlib import Path

from app.errors import VNPSError

ALLOCATORS = ("auto", "jemalloc", "system")  # VNPS_ALLOCATOR
# freed pages go back after two seconds unused (a background thread purges them: no frame pays for it);
# large blocks (a search's correlation buffers) too, instead of at once from an arena of their own, which
# made a one-shot without telemetry fault its pages in afresh each time (641 against 583 ms of CPU)
JEMALLOC_CONF = "background_thread:true,dirty_decay_ms:2000,muzzy_decay_ms:0,oversize_threshold:0"
LIBRARY_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64", "/usr/lib",
                "/usr/local/lib")
LIBRARY_NAME = "libjemalloc.so.2"
RESTARTED = "VNPS_ALLOCATOR_RESTARTED"  # set in the restarted process: never restart twice


@functools.cache
def running() -> str:
    """The allocator this process runs on: `jemalloc` (it exports `mallctl`), `glibc` or `other`."""
    process = ctypes.CDLL(None)
    if hasattr(process, "mallctl"):
        return "jemalloc"
    return "glibc" if hasattr(process, "malloc_trim") else "other"


def jemalloc_library(dirs: tuple[str, ...] = LIBRARY_DIRS) -> str | None:
    """An installed jemalloc shared library to preload: its path in one of `dirs`, else the name the system's
    library cache knows it by (the loader resolves that), or None."""
    for folder in dirs:
        path = Path(folder) / LIBRARY_NAME
        if path.is_file():
            return str(path)
    return ctypes.util.find_library("jemalloc")


class AllocatorUnavailable(VNPSError):
    """`VNPS_ALLOCATOR=jemalloc`, but no jemalloc library is installed."""


def restart_env(env: Mapping[str, str], choice: str, current: str, library: str | None) -> dict[str, str] | None:
    """The environment to start this process again with, so that it runs on jemalloc; None to go on as it is.

    `choice`: the VNPS_ALLOCATOR setting; `current`: what the process runs on (`running()`); `library`:
    jemalloc's path (`jemalloc_library()`). A restarted process is never restarted again, whatever it runs
    on (a preload the loader refused must not loop)."""
    if choice not in ALLOCATORS:
        raise ValueError(f"VNPS_ALLOCATOR must be one of {ALLOCATORS}, got {choice!r}")
    if choice == "system" or current == "jemalloc" or env.get(RESTARTED):
        return None
    if library is None:
        if choice == "jemalloc":
            raise AllocatorUnavailable(
                f"VNPS_ALLOCATOR=jemalloc, but {LIBRARY_NAME} is not installed (Debian/Ubuntu: libjemalloc2)")
        return None
    preload = " ".join(p for p in (library, env.get("LD_PRELOAD", "")) if p)
    return {**env, "LD_PRELOAD": preload, "MALLOC_CONF": env.get("MALLOC_CONF", JEMALLOC_CONF), RESTARTED: "1"}


def start_on_jemalloc(choice: str, argv: list[str]) -> None:
    """Replace this process by `python -m app.cli ARGV` preloaded with jemalloc when `restart_env` says so;
    returns only when the process goes on as it is. The new interpreter imports this very `app` package
    (its folder first on PYTHONPATH, and `-P`: not whatever `app` the working directory holds)."""
    env = restart_env(os.environ, choice, running(), jemalloc_library())
    if env is not None:
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
        os.execve(sys.executable, [sys.executable, "-P", "-m", "app.cli", *argv], env)
