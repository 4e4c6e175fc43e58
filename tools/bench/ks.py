"""2D KS test: the O(N log N) statistic on 10 000 x 10 000 points, and its ratio to the O(N^2) brute force.

The brute force (``ks2d_statistic_brute``, numpy broadcasting in blocks) is timed on a size it can do
(1 000 x 1 000 by default) beside the fast statistic on the same points, in the same run; the
first call of the fast one (numba loading or compiling its cached machine code) is reported apart.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from app.nav.offline.ks2d import ks2d_statistic, ks2d_statistic_brute, ks2d_test
from tools.bench import BenchError, Say, option


def _times(fn: Callable[[], object], repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


@dataclass
class Options:
    """The bench's parameters (``hrc-auv bench ks``'s options, by the same names)."""

    n: int = option(10_000, 'points per sample for the fast statistic')
    n_ref: int = option(1000, 'points per sample for the brute-force ratio')
    repeat: int = option(5, 'timed repetitions (median and best reported)')
    seed: int = option(0)


def run(opts: Options, say: Say, note: Say) -> int:
    if opts.n < 1 or opts.n_ref < 1 or opts.repeat < 1:
        raise BenchError(f"n {opts.n}, n_ref {opts.n_ref}, repeat {opts.repeat}: each must be at least 1")
    rng = np.random.default_rng(opts.seed)
    a = rng.normal(size=(opts.n, 2))
    b = rng.normal(size=(opts.n, 2)) + np.array([0.05, 0.0])

    t0 = time.perf_counter()
    ks2d_statistic(a[:10], b[:10])
    first_s = time.perf_counter() - t0

    fast = _times(lambda: ks2d_statistic(a, b), opts.repeat)
    full = _times(lambda: ks2d_test(a, b), opts.repeat)

    ar, br = a[: opts.n_ref], b[: opts.n_ref]
    d_fast = ks2d_statistic(ar, br)
    d_brute = ks2d_statistic_brute(ar, br)
    ref_fast = _times(lambda: ks2d_statistic(ar, br), opts.repeat)
    ref_brute = _times(lambda: ks2d_statistic_brute(ar, br), max(1, min(opts.repeat, 3)))

    med = statistics.median
    say(f"first call (numba load/compile, 10 x 10 points): {first_s * 1e3:.1f} ms")
    say(f"fast D, {opts.n} x {opts.n} points: median {med(fast) * 1e3:.2f} ms, "
          f"best {min(fast) * 1e3:.2f} ms ({opts.repeat} runs)")
    say(f"full test (D + both p-values), {opts.n} x {opts.n}: median {med(full) * 1e3:.2f} ms")
    say(f"{opts.n_ref} x {opts.n_ref} points: brute force median {med(ref_brute) * 1e3:.2f} ms, "
          f"fast median {med(ref_fast) * 1e3:.3f} ms, ratio brute/fast {med(ref_brute) / med(ref_fast):.1f}")
    say(f"D equal at {opts.n_ref} x {opts.n_ref}: {d_fast == d_brute} (D = {d_fast:.6f})")
    say(f"goal: 10 000 x 10 000 in 0.5 s or less; measured {med(full):.4f} s")
    return 0 if d_fast == d_brute else 1
