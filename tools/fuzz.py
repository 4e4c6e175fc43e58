"""``make fuzz``: every parser and input surface (``tools/fuzz_surfaces.py``) under a million generated inputs.

    python -m tools.fuzz [--budget N] [--seed S] [--surface NAME ...] [--save] [--update-corpus]

The budget (default 1 000 000 inputs) is shared out by each surface's weight; every surface runs its seeds
first, then its seeded generator. Any exception a target lets out (not the surface's documented refusal, see
``Outcome``), a broken invariant (``ContractError``) or an input that runs longer than ``--timeout-s`` is a
finding: counted once per place in the code (exception type and innermost project frame), its input shrunk
(bytes cut away while the same finding stays) and, with ``--save``, kept as
``tests/data/fuzz/<surface>/crash-....<ext>`` for the corpus test to replay once fixed. ``--update-corpus``
also keeps, per surface, the smallest input of each distinct outcome met (a refusal rule, a set of counters
moved: the rare branches) up to ``--corpus-max``, and writes ``expected.json`` beside them, the outcome the
corpus test (``tests/unit/test_fuzz_corpus.py``) asserts for each file. Exit status 1 when anything was found.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import random
import signal
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType

from tools.fuzz_surfaces import BY_NAME, CORPUS, ROOT, SURFACES, Outcome, Surface

DEFAULT_BUDGET = 1_000_000
CORPUS_MAX = 24  # interesting inputs kept per surface (crash inputs come on top)
CORPUS_MAX_BYTES = 16_384  # larger ones are shrunk first, else not kept
SHRINK_TRIES = 400


class FuzzTimeout(BaseException):  # not an Exception: a target's catch-all must not swallow it
    """One input ran longer than the per-input limit (a hang, or a quadratic path)."""


def _on_alarm(signum: int, frame: FrameType | None) -> None:
    raise FuzzTimeout("input took longer than the per-input limit")


def finding_key(e: BaseException) -> str:
    """Where a finding comes from: its type and the innermost frame in the project's code (the one a fix goes
    to), through the exception a ``ContractError`` was raised from."""
    inner = e.__cause__ if e.__cause__ is not None and type(e).__name__ == "ContractError" else e
    where = ""
    for fr in traceback.extract_tb(inner.__traceback__):
        p = Path(fr.filename)
        if p.is_relative_to(ROOT) and ".venv" not in p.parts and p.name != "fuzz_surfaces.py":
            where = f"{p.relative_to(ROOT)} {fr.name}"  # by function: one fix, however many lines raise
    return f"{type(e).__name__}{'(' + type(inner).__name__ + ')' if inner is not e else ''} at {where or '?'}"


def run_one(s: Surface, data: bytes, timeout_s: float) -> Outcome | BaseException:
    signal.setitimer(signal.ITIMER_REAL, timeout_s)
    try:
        return s.run(data)
    except (Exception, FuzzTimeout, RecursionError) as e:
        return e
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)


def shrink(data: bytes, still: Callable[[bytes], bool], tries: int = SHRINK_TRIES) -> bytes:
    """Greedy delta debugging: cut chunks (halves down to single bytes) while ``still(candidate)`` holds."""
    best = data
    chunk = max(1, len(best) // 2)
    while chunk >= 1 and tries > 0:
        i = 0
        cut = False
        while i < len(best) and tries > 0:
            cand = best[:i] + best[i + chunk:]
            tries -= 1
            if cand != best and still(cand):
                best = cand
                cut = True
            else:
                i += chunk
        if not cut:
            chunk //= 2
    return best


@dataclass
class SurfaceResult:
    name: str
    inputs: int = 0
    seconds: float = 0.0
    findings: dict[str, tuple[int, bytes]] = field(default_factory=dict)  # key -> (count, input)
    outcomes: dict[str, bytes] = field(default_factory=dict)  # signature -> smallest input
    kinds: dict[str, int] = field(default_factory=dict)


def _signature(o: Outcome) -> str:
    return f"{o.kind}|{o.detail}|{o.reason}"


def fuzz_surface(s: Surface, n: int, seed: int, timeout_s: float, keep_outcomes: bool,
                 progress: Callable[[int], None]) -> SurfaceResult:
    res = SurfaceResult(s.name)
    rng = random.Random(f"{seed}:{s.name}")  # one stream per surface: --surface X reproduces X's run
    t0 = time.perf_counter()
    seeds = s.seeds()
    for k in range(n):
        data = seeds[k] if k < len(seeds) else s.generate(rng)
        out = run_one(s, data, timeout_s)
        res.inputs += 1
        if isinstance(out, BaseException):
            key = finding_key(out)
            count, first = res.findings.get(key, (0, data))
            res.findings[key] = (count + 1, first)
        else:
            res.kinds[out.kind] = res.kinds.get(out.kind, 0) + 1
            if keep_outcomes:
                sig = _signature(out)
                old = res.outcomes.get(sig)
                if old is None or len(data) < len(old):
                    res.outcomes[sig] = data
        if k % 100 == 99:
            progress(100)
    progress(n % 100)
    res.seconds = time.perf_counter() - t0
    return res


def _file_name(s: Surface, data: bytes, prefix: str = "") -> str:
    return f"{prefix}{hashlib.sha1(data).hexdigest()[:12]}.{s.ext}"


def save_findings(s: Surface, res: SurfaceResult, timeout_s: float) -> list[Path]:
    """Each finding's input, shrunk, as ``crash-<sha>.<ext>`` in the surface's corpus folder."""
    folder = CORPUS / s.name
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for key, (_, data) in res.findings.items():
        def still(cand: bytes, key: str = key) -> bool:
            o = run_one(s, cand, timeout_s)
            return isinstance(o, BaseException) and finding_key(o) == key

        small = shrink(data, still)
        path = folder / _file_name(s, small, "crash-")
        path.write_bytes(small)
        out.append(path)
    return out


def update_corpus(s: Surface, res: SurfaceResult, timeout_s: float, corpus_max: int) -> int:
    """Add the smallest input of outcomes not in the corpus yet (up to ``corpus_max`` kept files), then write
    ``expected.json`` for every file of the folder: the outcome the corpus test asserts."""
    folder = CORPUS / s.name
    folder.mkdir(parents=True, exist_ok=True)
    have: dict[str, str] = {}
    for p in sorted(folder.glob(f"*.{s.ext}")):
        o = run_one(s, p.read_bytes(), timeout_s)
        if isinstance(o, Outcome):
            have[_signature(o)] = p.name
    kept = [p for p in folder.glob(f"*.{s.ext}") if not p.name.startswith("crash-")]
    added = 0
    # the rarest outcomes first: a signature met once is a branch few inputs reach
    for sig, data in sorted(res.outcomes.items(), key=lambda kv: (sig_rank(kv[0]), len(kv[1]))):
        if len(kept) + added >= corpus_max or sig in have:
            continue
        if len(data) > CORPUS_MAX_BYTES:
            def same(cand: bytes, sig: str = sig) -> bool:
                o = run_one(s, cand, timeout_s)
                return isinstance(o, Outcome) and _signature(o) == sig

            data = shrink(data, same)
            if len(data) > CORPUS_MAX_BYTES:
                continue
        name = _file_name(s, data)
        (folder / name).write_bytes(data)
        have[sig] = name
        added += 1
    expected = {}
    for p in sorted(folder.glob(f"*.{s.ext}")):
        o = run_one(s, p.read_bytes(), timeout_s)
        if isinstance(o, BaseException):
            print(f"  {s.name}/{p.name}: still a finding: {finding_key(o)}", file=sys.stderr)
            continue
        expected[p.name] = {"kind": o.kind, "detail": o.detail, "reason": o.reason}
    (folder / "expected.json").write_text(json.dumps(expected, indent=1, sort_keys=True) + "\n")
    return added


def sig_rank(sig: str) -> int:
    """Refusals and counted inputs before plain ones: they are where the contract's branches are."""
    kind = sig.split("|", 1)[0]
    return {"refused": 0, "counted": 1}.get(kind, 2)


def shares(budget: int, names: list[str]) -> dict[str, int]:
    total = sum(BY_NAME[n].weight for n in names)
    return {n: max(len(BY_NAME[n].seeds()), round(budget * BY_NAME[n].weight / total)) for n in names}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.fuzz", description=__doc__.split("\n\n")[0])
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
    signal.signal(signal.SIGALRM, _on_alarm)
    names = args.surface or [s.name for s in SURFACES]
    plan = shares(args.budget, names)
    total = sum(plan.values())
    print(f"fuzzing {len(names)} surfaces with {total:,} inputs (seed {args.seed})", flush=True)
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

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


if __name__ == "__main__":
    sys.exit(main())

