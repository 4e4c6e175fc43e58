"""The numba kernels' first calls after start-up, watched: none may land on the 100 Hz loop.

A numba kernel (``cache=True``) costs nothing to call once it is in the process; its first call with a given
signature either loads it from the on-disk cache (milliseconds) or, when the cache is cold (a fresh install, a
kernel's module edited, ``NUMBA_CACHE_DIR`` elsewhere), compiles it: seconds, and on a busy 2-core machine four
or more. On the loop that is a stalled vehicle: no override for seconds, the GPS and MTi drivers' silence
timers firing, and in the SITL's lockstep a run that no longer repeats (a fresh clone's test run caught it: the
recorder's packing kernel compiled at the first batch, 2 s into the flight, stalled the app 3.9 s).

So the app calls every kernel it will need before it serves (``VehicleTick.warm_up``, ``drivers.tlog.warm_up``),
and this watch, armed once they are warm, counts every entry into numba's compile path that still happens on the
loop's thread: a load from the cache or a compile (numba's event API: ``numba:compiler_lock`` is entered by both,
``numba:compile`` only by a compile, with the kernel's dispatcher). The manoeuvres' fits run on a thread of
their own, where a first call costs the loop nothing: not counted. The count goes in ``summary.json``
(``kernels_on_loop``) and each such entry is logged; the SITL tests require none.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

from numba.core import event as numba_event

log = logging.getLogger("app")

MAX_NAMED = 20  # compiled kernels named in the summary (each is logged anyway)


class _Listener(numba_event.Listener):
    """Forwards numba's events of one kind to the watch."""

    def __init__(self, watch: KernelWatch, kind: str) -> None:
        self.watch, self.kind = watch, kind

    def on_start(self, event: Any) -> None:
        self.watch._start(self.kind, event)

    def on_end(self, event: Any) -> None:
        self.watch._end(self.kind, event)


class KernelWatch:
    """Counts the compile-path entries on one thread (the loop's) once armed: module docstring."""

    def __init__(self) -> None:
        self.entries = 0  # outermost entries into numba's compile path (a cache load or a compile)
        self.seconds = 0.0  # the wall time they took
        self.compiled: list[str] = []  # kernels compiled (not loaded from the cache)
        self._thread: int | None = None
        self._depth = 0
        self._t0 = 0.0
        self._listeners: list[tuple[str, _Listener]] = []

    def arm(self) -> None:
        """From now on, on this thread (the loop's)."""
        if self._listeners:
            return
        self._thread = threading.get_ident()
        for kind in ("numba:compiler_lock", "numba:compile"):
            listener = _Listener(self, kind)
            numba_event.register(kind, listener)
            self._listeners.append((kind, listener))

    def close(self) -> None:
        for kind, listener in self._listeners:
            numba_event.unregister(kind, listener)
        self._listeners.clear()

    def _start(self, kind: str, event: Any) -> None:
        if threading.get_ident() != self._thread:
            return
        if kind == "numba:compile":
            if self._depth != 1:  # numba's own helpers, compiled for the kernel being compiled
                return
            d = event.data.get("dispatcher") if isinstance(event.data, dict) else None
            fn = getattr(d, "py_func", None)
            name = f"{fn.__module__}.{fn.__qualname__}" if fn is not None else str(d)
            log.warning("app: the numba kernel %s compiled on the loop (not warmed up at start-up)", name)
            if len(self.compiled) < MAX_NAMED:
                self.compiled.append(name)
            return
        # the compiler lock is re-entered while one kernel compiles or loads those it calls: count the outermost
        self._depth += 1
        if self._depth == 1:
            self._t0 = time.perf_counter()

    def _end(self, kind: str, event: Any) -> None:
        if threading.get_ident() != self._thread or kind != "numba:compiler_lock" or self._depth == 0:
            return
        self._depth -= 1
        if self._depth == 0:
            took = time.perf_counter() - self._t0
            self.entries += 1
            self.seconds += took
            log.warning("app: a numba kernel was loaded or compiled on the loop (%.0f ms)", 1e3 * took)

    def summary(self) -> dict[str, Any]:
        return {"entries": self.entries, "seconds": round(self.seconds, 3), "compiled": list(self.compiled)}
