"""Handing freed C heap back (app/runtime/heap.py) and the server's periodic use of it."""

from __future__ import annotations

import asyncio
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from app.api import app as app_module
from app.api.work_gate import WorkGate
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


async def _until(condition: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    """Wait (polling) until `condition()` holds; False after `timeout_s`."""
    deadline = asyncio.get_running_loop().time() + timeout_s
    while not condition():
        if asyncio.get_running_loop().time() > deadline:
            return False
        await asyncio.sleep(0.01)
    return True


def test_the_server_trims_its_heap_once_each_time_it_falls_idle(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[float] = []

    async def scenario() -> None:
        loop = asyncio.get_running_loop()
        monkeypatch.setattr(heap, "trim", lambda: calls.append(loop.time()) or True)
        gate = WorkGate(2)
        task = asyncio.create_task(app_module._trim_heap_when_idle(gate, 0.05))
        await asyncio.sleep(0.3)
        assert calls == []  # nothing processed yet: nothing to hand back
        busy_until = loop.time() + 0.3
        while loop.time() < busy_until:  # frames keep coming: no trim while they do
            async with gate.admit():
                await asyncio.sleep(0.005)
        ended = loop.time()
        assert calls == []
        assert await _until(lambda: len(calls) == 1)
        assert calls[0] - ended >= 0.05  # idle for the interval first
        await asyncio.sleep(0.3)
        assert len(calls) == 1  # once per idle spell, not once per interval
        async with gate.admit():
            await asyncio.sleep(0.005)
        assert await _until(lambda: len(calls) == 2)
        task.cancel()

    asyncio.run(scenario())
