"""Settings defaults that depend on the machine (app/config.py)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from app.config import Settings, usable_cores


def test_frames_at_once_default_to_the_usable_cores(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("VNPS_WORK_CONCURRENCY", raising=False)
    assert Settings().work_concurrency == usable_cores() >= 1
    monkeypatch.setenv("VNPS_WORK_CONCURRENCY", "7")
    assert Settings().work_concurrency == 7
    monkeypatch.setenv("VNPS_WORK_CONCURRENCY", "0")
    with pytest.raises(ValueError, match="work_concurrency"):
        Settings()
    monkeypatch.setenv("VNPS_WORK_CONCURRENCY", "2")
    monkeypatch.setenv("VNPS_HEAP_TRIM_S", "-1")
    with pytest.raises(ValueError, match="heap_trim_s"):
        Settings()


@pytest.mark.parametrize(("cpu_max", "limit"), [("150000 100000\n", 2), ("50000 100000\n", 1), ("max 100000\n", None),
                                                 ("garbage\n", None), (None, None)])
def test_a_container_cpu_quota_bounds_the_cores(tmp_path: Path, cpu_max: str | None, limit: int | None) -> None:
    path = tmp_path / "cpu.max"
    if cpu_max is not None:
        path.write_text(cpu_max)
    mask = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    assert usable_cores(path) == (min(mask, limit) if limit is not None else mask)
