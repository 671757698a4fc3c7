"""Handing freed C heap back (app/runtime/heap.py) and the server's periodic use of it."""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

import numpy as np
import pytest

from app.api import app as app_module
from app.api.work_gate import WorkGate
from app.config import Settings, usable_cores
from app.runtime import heap

glibc = pytest.mark.skipif(not sys.platform.startswith("linux") or not heap.trimmable(), reason="needs glibc")


def _anonymous_mb() -> float:
    """This process's anonymous resident memory, MB."""
    line = next(x for x in Path("/proc/self/status").read_text().splitlines() if x.startswith("RssAnon"))
    return int(line.split()[1]) / 1024


@glibc
def test_trim_returns_freed_heap_pages_to_the_system() -> None:
    blocks = [np.ones(100_000 // 8) for _ in range(400)]  # 40 MB of chunks under malloc's mmap threshold
    last = blocks[-1]  # still in use: the others cannot merge into the heap's top and leave by themselves
    del blocks
    held = _anonymous_mb()
    assert heap.trim()
    assert _anonymous_mb() < held - 25
    assert float(last.sum()) == 12_500.0  # the block still in use is untouched


def test_the_server_trims_its_heap_once_each_time_it_falls_idle(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[float] = []

    async def scenario() -> None:
        loop = asyncio.get_running_loop()
        monkeypatch.setattr(heap, "trim", lambda: calls.append(loop.time()) or True)
        gate, start = WorkGate(2), loop.time()
        task = asyncio.create_task(app_module._trim_heap_when_idle(gate, 0.02))
        await asyncio.sleep(0.15)
        assert calls == []  # nothing processed yet: nothing to hand back
        busy_until = loop.time() + 0.2
        while loop.time() < busy_until:  # frames keep coming: no trim while they do
            async with gate.admit():
                await asyncio.sleep(0.005)
        assert calls == []
        await asyncio.sleep(0.2)  # idle: one trim, not one per interval
        assert len(calls) == 1 and calls[0] - start >= 0.35
        async with gate.admit():
            await asyncio.sleep(0.005)
        await asyncio.sleep(0.2)
        assert len(calls) == 2
        task.cancel()

    asyncio.run(scenario())


def test_frames_at_once_default_to_the_usable_cores(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("VNPS_WORK_CONCURRENCY", raising=False)
    assert Settings().work_concurrency == usable_cores() >= 1
    monkeypatch.setenv("VNPS_WORK_CONCURRENCY", "7")
    assert Settings().work_concurrency == 7
    monkeypatch.setenv("VNPS_HEAP_TRIM_S", "-1")
    with pytest.raises(ValueError, match="heap_trim_s"):
        Settings()
