"""A full disk during ingestion fails the job, never the process: a real full file system (a 2 MiB tmpfs in a
private mount namespace), a simulated ENOSPC in process, and a full disk under an upload."""

from __future__ import annotations

import errno
import json
import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx
import pytest
from support import REPO, ServerThread, enqueue_ingest, make_settings

from app.config import Settings
from app.runtime.encoder import Encoders
from app.store import Stores
from workers.runner import Worker


def _can_mount_tmpfs() -> bool:
    if shutil.which("unshare") is None or os.geteuid() != 0:
        return False
    probe = subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c",
                            "mount -t tmpfs -o size=1m tmpfs /mnt 2>/dev/null || mount -t tmpfs -o size=1m tmpfs /tmp"],
                           capture_output=True, timeout=20)
    return probe.returncode == 0


@pytest.mark.skipif(not _can_mount_tmpfs(), reason="needs root and mount namespaces (unshare -m) for a tiny tmpfs")
def test_ingestion_on_a_full_file_system_fails_the_job_not_the_process(tmp_path: Path, small_geotiff: Path,
                                                                       model_dir: Path) -> None:
    """`vnps ingest` with its data directory on a 2 MiB tmpfs and 37,249 cells (146 MB of vectors): memory-
    mapped vectors died of SIGBUS here; the job must fail with the reason and the command exit normally."""
    data = tmp_path / "full"
    data.mkdir()
    script = ('mount -t tmpfs -o size=2m tmpfs "$0" && cd "$1" && exec "$2" -m app.cli ingest "$3" --name full '
              "--cell-size-m 64 --stride-m 1")
    env = os.environ | {"VNPS_DATA_DIR": str(data), "VNPS_MODEL_DIR": str(model_dir), "PYTHONPATH": str(REPO),
                        "VNPS_ORT_THREADS": "1"}
    run = subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c", script, str(data), str(REPO),
                          sys.executable, str(small_geotiff)], env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode >= 0, f"killed by signal {-run.returncode}: {run.stderr[-800:]}"
    assert run.returncode != 135, "killed by SIGBUS"
    outcome = json.loads(run.stdout.strip().splitlines()[-1])
    assert outcome["state"] == "failed" and "disk is full" in outcome["error"], outcome
    assert "/" not in outcome["error"], "the error names a server path"


def test_enospc_fails_the_job_cleans_up_and_the_worker_backs_off(
    tmp_path: Path, small_geotiff: Path, settings: Settings, stores: Stores, encoders: Encoders,
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture,
) -> None:
    """Every write of cell vectors fails with ENOSPC: the job fails with a clear error, the region is failed
    with nothing left on disk, and the worker, instead of polling, waits longer and longer."""

    def full(*args: Any, **kwargs: Any) -> None:
        raise OSError(errno.ENOSPC, "No space left on device", str(settings.data_dir / "scratch" / "x"))

    region_id, job = enqueue_ingest(stores, small_geotiff, cell_size_m=64, stride_m=32)
    monkeypatch.setattr(os, "posix_fallocate", full)
    monkeypatch.setattr(os, "ftruncate", full)  # the fallback that writes zeros must not get round it either
    monkeypatch.setattr(os, "write", full)
    worker = Worker(settings.model_copy(update={"worker_poll_s": 0.01}), stores, encoders)
    ran = []
    original = worker.run_once

    def once() -> Any:
        ran.append(original())
        if len(ran) >= 4:
            worker.stop_event.set()
        return ran[-1]

    monkeypatch.setattr(worker, "run_once", once)
    caplog.set_level(logging.WARNING, logger="vnps.worker")
    worker.run_forever()
    failed = stores.jobs.get_job(job.id)
    assert failed.state == "failed" and failed.error is not None and "disk is full" in failed.error, failed.error
    assert str(settings.data_dir) not in failed.error
    region = stores.regions.get_region(region_id)
    assert region.state == "failed" and region.error == failed.error
    assert not settings.files.scratch(job.id).exists()
    assert not any(settings.files.region_rasters(region_id).glob("*"))
    backoffs = [float(r.getMessage().split("for ")[1].split(" s")[0]) for r in caplog.records
                if "backing off" in r.getMessage()]
    assert backoffs and backoffs[0] >= 2 * 0.01, backoffs  # longer than its poll interval


def test_a_full_disk_under_an_upload_is_503_and_leaves_nothing(tmp_path: Path, model_dir: Path,
                                                              small_geotiff: Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    settings = make_settings(tmp_path / "data", model_dir)
    real_open = Path.open

    def open_full(self: Path, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
        handle = real_open(self, mode, *args, **kwargs)
        if "w" in mode and self.parent == settings.files.uploads:
            def write(_: bytes) -> int:
                raise OSError(errno.ENOSPC, "No space left on device", str(self))
            handle.write = write  # type: ignore[method-assign]
        return handle

    monkeypatch.setattr(Path, "open", open_full)
    with ServerThread(settings) as running:
        r = httpx.post(f"http://127.0.0.1:{running.port}/v1/regions", data={"name": "full"},
                       files={"file": ("small.tif", small_geotiff.read_bytes(), "image/tiff")}, timeout=30)
    assert r.status_code == 503 and r.json()["code"] == "unavailable", r.text
    assert "disk is full" in r.json()["detail"] and str(settings.data_dir) not in r.json()["detail"]
    assert list(settings.files.uploads.glob("*")) == []
