"""2D KS test: the O(N log N) statistic on 10 000 x 10 000 points, and its ratio to the O(N^2) brute force.

The brute force (``ks2d_statistic_brute``, numpy broadcasting in blocks) is timed on a size it can do
(1 000 x 1 000 by default) beside the fast statistic on the same points, in the same run; the
first call of the fast one (numba loading or compiling its cached machine code) is reported apart.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from app.nav.ks2d import ks2d_statistic, ks2d_statistic_brute, ks2d_test
from tools.cli import ToolError


def _times(fn: Callable[[], object], repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--n", type=int, default=10_000, help="points per sample for the fast statistic")
    p.add_argument("--n-ref", type=int, default=1_000, help="points per sample for the brute-force ratio")
    p.add_argument("--repeat", type=int, default=5, help="timed repetitions (median and best reported)")
    p.add_argument("--seed", type=int, default=0)


def run(args: argparse.Namespace) -> int:
    if args.n < 1 or args.n_ref < 1 or args.repeat < 1:
        raise ToolError("--n, --n-ref and --repeat must be at least 1")
    rng = np.random.default_rng(args.seed)
    a = rng.normal(size=(args.n, 2))
    b = rng.normal(size=(args.n, 2)) + np.array([0.05, 0.0])

    t0 = time.perf_counter()
    ks2d_statistic(a[:10], b[:10])
    first_s = time.perf_counter() - t0

    fast = _times(lambda: ks2d_statistic(a, b), args.repeat)
    full = _times(lambda: ks2d_test(a, b), args.repeat)

    ar, br = a[: args.n_ref], b[: args.n_ref]
    d_fast = ks2d_statistic(ar, br)
    d_brute = ks2d_statistic_brute(ar, br)
    ref_fast = _times(lambda: ks2d_statistic(ar, br), args.repeat)
    ref_brute = _times(lambda: ks2d_statistic_brute(ar, br), max(1, min(args.repeat, 3)))

    med = statistics.median
    print(f"first call (numba load/compile, 10 x 10 points): {first_s * 1e3:.1f} ms")
    print(f"fast D, {args.n} x {args.n} points: median {med(fast) * 1e3:.2f} ms, "
          f"best {min(fast) * 1e3:.2f} ms ({args.repeat} runs)")
    print(f"full test (D + both p-values), {args.n} x {args.n}: median {med(full) * 1e3:.2f} ms")
    print(f"{args.n_ref} x {args.n_ref} points: brute force median {med(ref_brute) * 1e3:.2f} ms, "
          f"fast median {med(ref_fast) * 1e3:.3f} ms, ratio brute/fast {med(ref_brute) / med(ref_fast):.1f}")
    print(f"D equal at {args.n_ref} x {args.n_ref}: {d_fast == d_brute} (D = {d_fast:.6f})")
    print(f"goal: 10 000 x 10 000 in 0.5 s or less; measured {med(full):.4f} s")
    return 0 if d_fast == d_brute else 1
