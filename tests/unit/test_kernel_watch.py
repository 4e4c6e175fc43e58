"""``app.kernel_watch``: a numba kernel's first call on the watched thread is counted (a compile is named), one on
another thread (the fits') is not, and nothing is counted before the watch is armed or after it is closed.
The kernels here are built in the test (``cache=False``): their first call always compiles, on any machine."""

from __future__ import annotations

import threading

import numba
import numpy as np

from app.kernel_watch import KernelWatch


def _fresh_kernel() -> numba.core.dispatcher.Dispatcher:
    @numba.njit(cache=False)
    def twice_sum(x: np.ndarray) -> float:  # a new dispatcher per call of _fresh_kernel: never compiled yet
        return 2.0 * x.sum()

    return twice_sum


def test_a_first_call_on_the_watched_thread_is_counted_and_a_compile_named() -> None:
    before = _fresh_kernel()
    before(np.ones(3))  # before arming: not counted
    w = KernelWatch()
    w.arm()
    try:
        k = _fresh_kernel()
        assert k(np.ones(3)) == 6.0
        k(np.ones(4))  # the same signature again: already in the process, not an entry
        assert w.entries == 1 and w.seconds > 0.0
        assert w.compiled == [f"{__name__}._fresh_kernel.<locals>.twice_sum"], w.compiled
        k(np.ones(3, dtype=np.float32))  # a new signature: the compile path again
        assert w.entries == 2 and len(w.compiled) == 2
    finally:
        w.close()
    _fresh_kernel()(np.ones(2))  # closed: not counted
    assert w.entries == 2
    assert w.summary() == {"entries": 2, "seconds": round(w.seconds, 3), "compiled": w.compiled}


def test_a_first_call_on_another_thread_costs_the_loop_nothing_and_is_not_counted() -> None:
    w = KernelWatch()
    w.arm()
    try:
        t = threading.Thread(target=lambda: _fresh_kernel()(np.ones(3)))
        t.start()
        t.join()
        assert w.entries == 0 and w.compiled == []
    finally:
        w.close()
