"""The fuzz engine: every parser and input surface (``tools/fuzz/surfaces.py``) under generated inputs
(``make fuzz``: ``python -m tools.fuzz``, a million of them; its front-end is ``tools/fuzz/__main__.py``).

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

import hashlib
import json
import logging
import random
import signal
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType

from tools.fuzz import surfaces
from tools.fuzz.surfaces import BY_NAME, CORPUS, ROOT, Outcome, Surface

DEFAULT_BUDGET = 1_000_000
CORPUS_MAX = 24  # interesting inputs kept per surface (crash inputs come on top)
CORPUS_MAX_BYTES = 16_384  # larger ones are shrunk first, else not kept
SHRINK_TRIES = 400
SURFACES_FILE = Path(surfaces.__file__).resolve()

log = logging.getLogger(__name__)


class FuzzTimeout(BaseException):  # not an Exception: a target's catch-all must not swallow it
    """One input ran longer than the per-input limit (a hang, or a quadratic path)."""


def arm_timeouts() -> None:
    """The per-input limit (``run_one``'s timer) raises FuzzTimeout: call once, from the main thread."""
    signal.signal(signal.SIGALRM, _on_alarm)


def _on_alarm(signum: int, frame: FrameType | None) -> None:
    raise FuzzTimeout("input took longer than the per-input limit")


def finding_key(e: BaseException) -> str:
    """Where a finding comes from: its type and the innermost frame in the project's code (the one a fix goes
    to), through the exception a ``ContractError`` was raised from."""
    inner = e.__cause__ if e.__cause__ is not None and type(e).__name__ == "ContractError" else e
    where = ""
    for fr in traceback.extract_tb(inner.__traceback__):
        p = Path(fr.filename)
        if p.is_relative_to(ROOT) and ".venv" not in p.parts and p.resolve() != SURFACES_FILE:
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
            log.warning("  %s/%s: still a finding: %s", s.name, p.name, finding_key(o))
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
