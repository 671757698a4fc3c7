"""The C allocator the server runs on: jemalloc where installed, chosen before the process does any work."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from support import free_port, healthz_of

from app import cli
from app.runtime import allocator
from app.runtime.allocator import JEMALLOC_CONF, RESTARTED, AllocatorUnavailable, restart_env

REPO = Path(__file__).resolve().parents[2]
LIBRARY = allocator.jemalloc_library()
needs_jemalloc = pytest.mark.skipif(LIBRARY is None, reason="libjemalloc2 is not installed")


def test_auto_and_jemalloc_restart_preloaded_once_and_system_never() -> None:
    env = {"PATH": "/bin", "LD_PRELOAD": "/opt/other.so"}
    restarted = restart_env(env, "auto", "glibc", "/usr/lib/libjemalloc.so.2")
    assert restarted is not None
    assert restarted["LD_PRELOAD"] == "/usr/lib/libjemalloc.so.2 /opt/other.so"  # an existing preload is kept
    assert restarted["MALLOC_CONF"] == JEMALLOC_CONF and restarted[RESTARTED] == "1" and restarted["PATH"] == "/bin"
    assert restart_env({"MALLOC_CONF": "narenas:1"}, "jemalloc", "glibc", "/j.so")["MALLOC_CONF"] == "narenas:1"  # type: ignore[index]
    assert restart_env(env, "system", "glibc", "/j.so") is None
    assert restart_env(env, "auto", "jemalloc", "/j.so") is None  # already on it
    assert restart_env(restarted, "auto", "glibc", "/j.so") is None  # a refused preload must not loop
    assert restart_env(env, "auto", "glibc", None) is None  # not installed: the system's malloc
    with pytest.raises(AllocatorUnavailable, match="libjemalloc2"):
        restart_env(env, "jemalloc", "glibc", None)
    with pytest.raises(ValueError, match="VNPS_ALLOCATOR"):
        restart_env(env, "tcmalloc", "glibc", "/j.so")


def test_serve_refuses_a_required_jemalloc_that_is_missing(monkeypatch: pytest.MonkeyPatch,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(allocator, "jemalloc_library", lambda dirs=(): None)
    monkeypatch.setattr(allocator, "running", lambda: "glibc")
    monkeypatch.setenv("VNPS_ALLOCATOR", "jemalloc")
    monkeypatch.delenv(RESTARTED, raising=False)
    assert cli.main(["serve", "--host", "127.0.0.1", "--port", "1"]) == 2
    assert "libjemalloc2" in capsys.readouterr().err


def probe(env: dict[str, str]) -> str:
    code = "from app.runtime import allocator, heap; print(allocator.running(), heap.trimmable())"
    return subprocess.run([sys.executable, "-c", code], env=env, cwd=REPO, capture_output=True, text=True,
                          check=True).stdout.strip()


@needs_jemalloc
def test_a_preloaded_process_runs_on_jemalloc_and_leaves_the_trim_to_it() -> None:
    base = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "MALLOC_CONF")} | {"PYTHONPATH": str(REPO)}
    assert probe(base) == "glibc True"
    assert probe(base | {"LD_PRELOAD": str(LIBRARY), "MALLOC_CONF": JEMALLOC_CONF}) == "jemalloc False"


@needs_jemalloc
def test_serve_starts_itself_again_on_jemalloc_with_this_app_whatever_the_working_directory(
        tmp_path: Path, model_dir: Path) -> None:
    (tmp_path / "cwd" / "app").mkdir(parents=True)
    (tmp_path / "cwd" / "app" / "__init__.py").write_text('raise SystemExit("another app package")\n')
    port = free_port()
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "MALLOC_CONF", RESTARTED, "PYTHONPATH")}
    env |= {"VNPS_DATA_DIR": str(tmp_path / "data"), "VNPS_MODEL_DIR": str(model_dir), "VNPS_AUTH": "false",
            "VNPS_ALLOCATOR": "auto"}
    vnps = str(Path(sys.executable).parent / "vnps")
    proc = subprocess.Popen([vnps, "serve", "--no-worker", "--host", "127.0.0.1", "--port", str(port)],
                            cwd=tmp_path / "cwd", env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        health = healthz_of(proc, port)
        assert health["allocator"] == "jemalloc" and health["status"] == "ok"
        environ = Path(f"/proc/{proc.pid}/environ").read_bytes().split(b"\0")  # the same process, started again
        assert f"{RESTARTED}=1".encode() in environ
    finally:
        proc.terminate()
        proc.wait(20)
