"""``python -m tools.fuzz`` (``make fuzz``), the fuzzer's front-end: every parser and input surface
(``tools/fuzz/surfaces.py``) under a million generated inputs.

    python -m tools.fuzz [--budget N] [--seed S] [--surface NAME ...] [--save] [--update-corpus]

The budget (default 1 000 000 inputs) is shared out by each surface's weight; every surface runs its seeds
first, then its seeded generator. A finding (an exception a target lets out that its contract does not name,
a broken invariant, an input slower than ``--timeout-s``) is counted once per place in the code and its input
shrunk; ``--save`` keeps it in ``tests/data/fuzz/<surface>/``; ``--update-corpus`` keeps the smallest input of
each outcome met and rewrites ``expected.json`` (the engine, ``tools.fuzz.engine``, says how). A table at the
end; exit status 1 when anything was found.
"""

from __future__ import annotations

import argparse
import sys
import time

from tqdm import tqdm

from tools.fuzz.engine import (
    CORPUS_MAX,
    DEFAULT_BUDGET,
    SurfaceResult,
    arm_timeouts,
    fuzz_surface,
    save_findings,
    shares,
    update_corpus,
)
from tools.fuzz.surfaces import BY_NAME, ROOT, SURFACES


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.fuzz", description=__doc__.split("\n\n")[0].replace("\n", " "))
    ap.add_argument("--budget", type=lambda v: int(float(v)), default=DEFAULT_BUDGET,
                    help="generated inputs in all (default 1e6), shared out by the surfaces' weights")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--surface", action="append", choices=[s.name for s in SURFACES],
                    help="only these (repeat the option); default all")
    ap.add_argument("--timeout-s", type=float, default=10.0, help="per input")
    ap.add_argument("--save", action="store_true", help="keep each finding's shrunk input in tests/data/fuzz")
    ap.add_argument("--update-corpus", action="store_true",
                    help="keep the interesting inputs and rewrite each surface's expected.json")
    ap.add_argument("--corpus-max", type=int, default=CORPUS_MAX)
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    arm_timeouts()
    names = args.surface or [s.name for s in SURFACES]
    plan = shares(args.budget, names)
    total = sum(plan.values())
    print(f"fuzzing {len(names)} surfaces with {total:,} inputs (seed {args.seed})", flush=True)
    bar = None
    if not args.no_progress:
        bar = tqdm(total=total, unit="in", smoothing=0.05, dynamic_ncols=True, mininterval=1.0)
    results: list[SurfaceResult] = []
    t_all = time.perf_counter()
    for name in names:
        s = BY_NAME[name]
        if bar is not None:
            bar.set_description(name)
        res = fuzz_surface(s, plan[name], args.seed, args.timeout_s, args.update_corpus,
                           bar.update if bar is not None else (lambda _n: None))
        results.append(res)
        line = (f"{name}: {res.inputs:,} inputs in {res.seconds:.1f} s, {len(res.findings)} unique findings "
                f"({', '.join(f'{k} {v}' for k, v in sorted(res.kinds.items()))})")
        (bar.write if bar is not None else print)(line)
        for key, (count, data) in res.findings.items():
            (bar.write if bar is not None else print)(f"  FINDING x{count}: {key} (input {data[:60]!r}...)")
        if args.save and res.findings:
            for p in save_findings(s, res, args.timeout_s):
                (bar.write if bar is not None else print)(f"  kept {p.relative_to(ROOT)}")
        if args.update_corpus:
            added = update_corpus(s, res, args.timeout_s, args.corpus_max)
            (bar.write if bar is not None else print)(f"  corpus: {added} inputs added")
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t_all
    w = max(len(r.name) for r in results)
    print(f"\n{'surface':<{w}}  {'inputs':>10}  {'unique failures':>15}  {'time s':>8}  {'inputs/s':>9}")
    for r in results:
        print(f"{r.name:<{w}}  {r.inputs:>10,}  {len(r.findings):>15}  {r.seconds:>8.1f}  "
              f"{r.inputs / max(r.seconds, 1e-9):>9,.0f}")
    n_in = sum(r.inputs for r in results)
    n_f = sum(len(r.findings) for r in results)
    print(f"{'total':<{w}}  {n_in:>10,}  {n_f:>15}  {wall:>8.1f}")
    return 1 if n_f else 0


sys.exit(main())

