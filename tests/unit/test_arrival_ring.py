"""app/services/nav.py's ArrivalRing (the AHRS arrival times for the run summary's period jitter): the last
``size`` times oldest first, the same period figures as the deque it replaces, and no memory taken as it fills
(a soak's RSS slope read the deque's hour of filling as a leak)."""

from __future__ import annotations

import tracemalloc
from collections import deque

import numpy as np
import pytest

from app.services.nav import ArrivalRing, period_stats_ms


def test_the_ring_keeps_the_last_times_oldest_first() -> None:
    r = ArrivalRing(5)
    assert len(r) == 0 and period_stats_ms(r) is None
    for t in (1.0, 2.0, 3.0):
        r.append(t)
    assert len(r) == 3 and list(r.ordered()) == [1.0, 2.0, 3.0]
    for t in (4.0, 5.0, 6.0, 7.0):
        r.append(t)
    assert len(r) == 5 and list(r.ordered()) == [3.0, 4.0, 5.0, 6.0, 7.0]
    with pytest.raises(ValueError, match="size 0"):
        ArrivalRing(0)


def test_the_period_figures_are_the_deques() -> None:
    rng = np.random.default_rng(4)
    times = np.cumsum(0.01 + 0.001 * rng.standard_normal(5000))
    r, d = ArrivalRing(1200), deque(maxlen=1200)
    for t in times:
        r.append(float(t))
        d.append(float(t))
    assert period_stats_ms(r) == period_stats_ms(d)


def test_filling_the_ring_takes_no_memory() -> None:
    size = 50_000
    tracemalloc.start()
    try:
        r = ArrivalRing(size)
        before = tracemalloc.get_traced_memory()[0]
        for k in range(2 * size):
            r.append(0.01 * k)
        grown = tracemalloc.get_traced_memory()[0] - before
        d: deque[float] = deque(maxlen=size)
        before = tracemalloc.get_traced_memory()[0]
        for k in range(2 * size):
            d.append(0.01 * k)
        grown_deque = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert grown < 4096, grown  # a few scalars in flight at most
    assert grown_deque > 20 * size  # what the deque of floats took: ~32 bytes a time
