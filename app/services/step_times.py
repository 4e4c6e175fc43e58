"""Where the app's CPU goes, per AHRS sample: time summed by part, for ``hrc-auv bench app``'s breakdown.

Off unless the environment asks for it (``STEP_TIMES_ENV`` set to 1: the bench sets it for the app it
starts); off, nothing is wrapped and the services test one ``None`` per sample. On, two kinds of part:

- a *task* (``timed``, and every other task through ``install``'s task factory, by its coroutine's name):
  the time of each resumption of one of the app's coroutines, summed, so the tasks' figures are exclusive of
  each other (the MTi reader is the Xbus decode, the tick task the nav step, the recorder, the
  ground-station face, the links' readers...). What no task accounts for is the event loop itself and the
  transports' read callbacks: the process's CPU less the tasks' sum;
- a *part of the step* (``add``, ``wrap``): inside the tick task, around the calls the nav service makes
  (the tick, the command out, the bus) and around the pilot's and each strategy's ``step`` (wrapped on the
  instance, from here: the pure cores never read a clock).

Wall time by ``time.perf_counter_ns`` (a quarter of a microsecond a call here; a CPU clock would cost three):
on a busy machine a part preempted midway counts the wait too, so the bench sets the sum beside the CPU the
process was given. The first ``WARMUP_SAMPLES`` are left out (start-up: the links opening, the devices
configured), and the figures are those of the last whole second of samples (``SNAPSHOT_SAMPLES``), so the
shutdown after the last sample does not count either.
"""

from __future__ import annotations

import asyncio
import functools
import os
import time
from collections.abc import Callable, Coroutine, Generator
from typing import Any

STEP_TIMES_ENV = "HRC_AUV_STEP_TIMES"

TASK_PREFIX = "task:"  # a task's part name: "task:" + the task's name (or its coroutine's qualified name)
WARMUP_SAMPLES = 500
SNAPSHOT_SAMPLES = 100


def step_times_from_env() -> StepTimes | None:
    """A ``StepTimes`` when ``STEP_TIMES_ENV`` asks for one, else None (the app's default)."""
    return StepTimes() if os.environ.get(STEP_TIMES_ENV, "") == "1" else None


class StepTimes:
    """Nanoseconds and calls summed by part name."""

    def __init__(self, warmup_samples: int = WARMUP_SAMPLES) -> None:
        self.ns: dict[str, int] = {}
        self.calls: dict[str, int] = {}
        self.samples = 0
        self.warmup_samples = warmup_samples
        self._cpu0_s = time.process_time()
        self._wall0_s = time.monotonic()
        self._snap: tuple[int, dict[str, int], dict[str, int], float, float] | None = None

    def sample(self) -> None:
        """One AHRS sample processed (the nav service calls it): the warm-up's end, or a snapshot, is due."""
        self.samples += 1
        k = self.samples - self.warmup_samples
        if k == 0:
            self.ns, self.calls = {}, {}
            self._cpu0_s, self._wall0_s = time.process_time(), time.monotonic()
        elif k > 0 and k % SNAPSHOT_SAMPLES == 0:
            self._snap = (k, dict(self.ns), dict(self.calls), time.process_time() - self._cpu0_s,
                          time.monotonic() - self._wall0_s)

    def install(self, loop: asyncio.AbstractEventLoop) -> None:
        """Every task created on ``loop`` from now on timed by its coroutine's qualified name (a coroutine
        already wrapped by ``timed`` keeps its own name)."""

        def factory(lp: asyncio.AbstractEventLoop, coro: Any, **kwargs: Any) -> asyncio.Task[Any]:
            if getattr(coro, "__qualname__", "") != _run_timed.__qualname__:
                coro = self.timed(getattr(coro, "__qualname__", "?"), coro)
            return asyncio.Task(coro, loop=lp, **kwargs)

        loop.set_task_factory(factory)  # type: ignore[arg-type]

    def add(self, part: str, ns: int) -> None:
        self.ns[part] = self.ns.get(part, 0) + ns
        self.calls[part] = self.calls.get(part, 0) + 1

    def wrap(self, obj: Any, method: str, part: str) -> None:
        """Time ``obj.method`` as ``part`` from now on (an instance attribute over the class's method)."""
        inner = getattr(obj, method)
        if getattr(inner, "_step_times_part", None) is not None:
            return
        clock, add = time.perf_counter_ns, self.add

        @functools.wraps(inner)
        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = clock()
            try:
                return inner(*args, **kwargs)
            finally:
                add(part, clock() - t0)

        timed._step_times_part = part  # type: ignore[attr-defined]
        setattr(obj, method, timed)

    def timed(self, name: str, coro: Coroutine[Any, Any, Any]) -> Coroutine[Any, Any, Any]:
        """``coro`` with each of its resumptions timed as the task ``name``."""
        return _run_timed(_Timed(coro, TASK_PREFIX + name, self.add))

    def summary(self) -> dict[str, Any] | None:
        """JSON-ready, over the samples after the warm-up up to the last snapshot: the process's CPU and each
        part in microseconds per AHRS sample, and each part's calls (for summary.json); None before a
        snapshot."""
        if self._snap is None:
            return None
        n, ns, calls, cpu_s, wall_s = self._snap
        return {"samples": n, "wall_s": round(wall_s, 3), "cpu_us_per_sample": round(1e6 * cpu_s / n, 3),
                "us_per_sample": {k: round(v / n / 1e3, 3) for k, v in sorted(ns.items())},
                "calls": dict(sorted(calls.items()))}


async def _run_timed(t: _Timed) -> Any:
    return await t


class _Timed:
    """An awaitable driving a coroutine step by step and timing each step (the task's own time)."""

    def __init__(self, coro: Coroutine[Any, Any, Any], part: str, add: Callable[[str, int], None]) -> None:
        self._coro, self._part, self._add = coro, part, add

    def __await__(self) -> Generator[Any, Any, Any]:
        coro, part, add, clock = self._coro, self._part, self._add, time.perf_counter_ns
        value: Any = None
        error: BaseException | None = None
        while True:
            t0 = clock()
            try:
                yielded = coro.send(value) if error is None else coro.throw(error)
            except StopIteration as stop:
                add(part, clock() - t0)
                return stop.value
            except BaseException:
                add(part, clock() - t0)
                raise
            add(part, clock() - t0)
            try:
                value, error = (yield yielded), None
            except BaseException as e:  # cancellation, or the task closing: into the coroutine it goes
                value, error = None, e
