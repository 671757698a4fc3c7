"""The server's frame slots (app/api/work_gate.py): searches never take the last slot, order is kept."""

from __future__ import annotations

import asyncio

import pytest

from app.api.work_gate import WorkGate


async def _hold(gate: WorkGate, search: bool, log: list[str], name: str, release: asyncio.Event) -> None:
    async with gate.admit(search):
        log.append(name)
        await release.wait()


async def _settle() -> None:
    for _ in range(5):
        await asyncio.sleep(0)


def test_a_tracked_frame_passes_searches_that_wait_for_their_slot() -> None:
    async def scenario() -> list[str]:
        gate, log, release = WorkGate(2), [], asyncio.Event()
        assert gate.search_slots == 1
        tasks = [asyncio.create_task(_hold(gate, True, log, "search-1", release)),
                 asyncio.create_task(_hold(gate, True, log, "search-2", release))]
        await _settle()
        tasks.append(asyncio.create_task(_hold(gate, False, log, "tracked", release)))
        await _settle()
        assert (gate.busy, gate.searching) == (2, 1)
        release.set()
        await asyncio.gather(*tasks)
        assert (gate.busy, gate.searching) == (0, 0)
        return log

    assert asyncio.run(scenario()) == ["search-1", "tracked", "search-2"]


def test_frames_are_admitted_in_arrival_order() -> None:
    async def scenario() -> list[str]:
        gate, log = WorkGate(1), []
        events = [asyncio.Event() for _ in range(4)]
        tasks = [asyncio.create_task(_hold(gate, i % 2 == 0, log, f"f{i}", events[i])) for i in range(4)]
        for i, event in enumerate(events):
            await _settle()
            assert log == [f"f{j}" for j in range(i + 1)]
            event.set()
        await asyncio.gather(*tasks)
        return log

    assert asyncio.run(scenario()) == ["f0", "f1", "f2", "f3"]


def test_a_cancelled_wait_or_frame_gives_its_slot_back() -> None:
    async def scenario() -> None:
        gate, log, release = WorkGate(1), [], asyncio.Event()
        first = asyncio.create_task(_hold(gate, False, log, "first", release))
        waiting = asyncio.create_task(_hold(gate, True, log, "waiting", release))
        await _settle()
        waiting.cancel()
        first.cancel()
        await asyncio.gather(first, waiting, return_exceptions=True)
        assert (gate.busy, gate.searching) == (0, 0)
        release.set()
        await asyncio.wait_for(_hold(gate, True, log, "after", release), 1.0)
        assert log == ["first", "after"]

    asyncio.run(scenario())


def test_a_frame_admitted_then_cancelled_before_it_runs_gives_its_slot_back() -> None:
    async def scenario() -> None:
        gate, log = WorkGate(1), []
        first = gate.admit()
        await first.__aenter__()
        second = asyncio.create_task(_hold(gate, True, log, "second", asyncio.Event()))
        await _settle()
        await first.__aexit__(None, None, None)  # the release admits the second ...
        assert (gate.busy, gate.searching) == (1, 1)
        second.cancel()  # ... which is cancelled before it resumes
        await asyncio.gather(second, return_exceptions=True)
        assert log == [] and (gate.busy, gate.searching) == (0, 0)
        assert gate.idle_for() < 1.0

    asyncio.run(scenario())


def test_a_gate_needs_a_slot_and_searches_get_at_least_one() -> None:
    with pytest.raises(ValueError):
        WorkGate(0)
    assert WorkGate(1).search_slots == 1
    assert WorkGate(4).search_slots == 3
    assert WorkGate(4, search_slots=9).search_slots == 4


def test_idle_time_counts_from_the_last_frame_that_ended() -> None:
    async def scenario() -> None:
        gate = WorkGate(2)
        assert gate.idle_for() == float("inf")
        async with gate.admit():
            assert gate.idle_for() == 0.0
        await asyncio.sleep(0.05)
        assert 0.04 <= gate.idle_for() < 5.0

    asyncio.run(scenario())
