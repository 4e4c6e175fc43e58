"""The app's per-sample timing for the bench's breakdown (app/services/step_times.py, tools/bench/app.py): a
timed task behaves as the task itself, the parts are summed by name, the warm-up is left out, and the
breakdown's rows add up to the process's CPU. No timing is asserted, only the bookkeeping."""

from __future__ import annotations

import asyncio

import pytest

from app.services.step_times import TASK_PREFIX, StepTimes
from tools.bench.app import breakdown


def test_a_timed_task_returns_raises_and_is_cancelled_as_the_task_itself() -> None:
    """GIVEN coroutines timed by a StepTimes WHEN run as tasks THEN each returns its value or raises its
    error, a cancelled one is cancelled inside (its finally runs), and every resumption is counted."""
    times = StepTimes()
    cleaned: list[str] = []

    async def answer() -> int:
        await asyncio.sleep(0)
        await asyncio.sleep(0)
        return 42

    async def fails() -> None:
        await asyncio.sleep(0)
        raise ValueError("no")

    async def forever() -> None:
        try:
            await asyncio.Event().wait()
        finally:
            cleaned.append("forever")

    async def main() -> None:
        assert await asyncio.create_task(times.timed("answer", answer())) == 42
        with pytest.raises(ValueError, match="no"):
            await asyncio.create_task(times.timed("fails", fails()))
        t = asyncio.create_task(times.timed("forever", forever()))
        await asyncio.sleep(0)
        t.cancel()
        with pytest.raises(asyncio.CancelledError):
            await t

    asyncio.run(main())
    assert cleaned == ["forever"]
    assert times.calls[TASK_PREFIX + "answer"] == 3 and times.calls[TASK_PREFIX + "fails"] == 2
    assert times.calls[TASK_PREFIX + "forever"] == 2


def test_the_task_factory_names_tasks_by_their_coroutine_and_wrap_times_a_method() -> None:
    """GIVEN the factory installed and a method wrapped WHEN a task runs and the method is called THEN the
    task is summed under its coroutine's name and the method under its part, its result unchanged."""
    times = StepTimes()

    class Step:
        def step(self, x: int) -> int:
            return 2 * x

    s = Step()
    times.wrap(s, "step", "double")
    times.wrap(s, "step", "double")  # wrapped once only

    async def job() -> int:
        return s.step(21)

    async def main() -> int:
        times.install(asyncio.get_running_loop())
        return await asyncio.create_task(job())

    assert asyncio.run(main()) == 42
    assert times.calls["double"] == 1
    assert TASK_PREFIX + job.__qualname__ in times.calls


def test_the_summary_leaves_the_warm_up_out_and_adds_up_to_the_cpu_in_the_breakdown() -> None:
    """GIVEN parts added before and after the warm-up WHEN summarised THEN only those after it count, per
    sample up to the last snapshot; and the breakdown's rows sum to the CPU per sample."""
    times = StepTimes(warmup_samples=10)
    assert times.summary() is None
    for _k in range(10):
        times.add("tick", 10**9)
        times.sample()
    for _k in range(250):
        times.add("tick", 2000)
        times.add("pilot", 500)
        times.add(TASK_PREFIX + "tick", 3000)
        times.add(TASK_PREFIX + "GcsService._loop", 1000)
        times.sample()
    st = times.summary()
    assert st is not None and st["samples"] == 200  # the last whole snapshot
    assert st["us_per_sample"]["tick"] == 2.0 and st["calls"]["pilot"] == 200
    rows = dict(breakdown(st)["rows"])
    assert rows["ground-station face"] == 1.0 and rows["nav service: the rest of the tick task"] == 1.0
    assert sum(rows.values()) == pytest.approx(st["cpu_us_per_sample"], abs=0.05)
