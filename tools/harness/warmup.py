"""Compile the numba kernels once, into their on-disk cache, before many processes want them at once.

The plant, the sensors and the four navigation strategies are compiled with ``cache=True``; a process that finds
no cache compiles them itself (about 35 s of CPU on this project's 2-core machine). On a fresh clone ``make test``
would otherwise compile them in both test workers and in the SITL and app processes the first system tests
start, all at the same time. ``tests/conftest.py`` runs this once, in the controlling process, before the
workers start; with a warm cache it takes about 3 s. ``python -m tools.harness.warmup`` does the same by hand.

Two parts, in two processes at once (the machine has two cores and compiling is single-threaded): ``online``
flies two seconds of S2 with every strategy stepping online (the world's kernels and each strategy's step);
``batch`` flies the same two seconds without estimators and replays them through the MA-INS's batch kernel
(``mains_run``: replay, EM evaluation, the bench and many tests use it), runs a small 2D KS test, and writes
and reads a small tlog (the recorder's packing kernel and the reader's scan).
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from tools.errors import InputError

PARTS = ("online", "batch")
ROOT = Path(__file__).resolve().parents[2]
USAGE = f"python -m tools.harness.warmup [--part {{{','.join(PARTS)}}}]"


class WarmupError(InputError):
    """A part that is not one of PARTS."""


def warm(part: str) -> float:
    """Compile one part's kernels (module docstring); the seconds it took."""
    if part not in PARTS:
        raise WarmupError(f"part {part!r}: expected one of {', '.join(PARTS)}")
    t0 = time.perf_counter()
    # imported here, inside the timed compile: importing them loads the kernels' on-disk cache, part of the
    # warm-up this function measures (and the controlling process of a test run needs none of them)
    import numpy as np

    from app.config import load_config
    from sim.harness import Harness, MissionController
    from sim.scenarios import get_scenario

    cfg = load_config()
    sc = get_scenario("S2", cfg).with_overrides(duration_s=2.0)
    if part == "online":
        Harness(cfg, sc, seed=1, nav=["mains", "baseline", "ins", "vdnm-open-loop"],
                controller=MissionController(cfg, sc, steer_on="mains")).run()
    else:
        # imported here: part of the timed warm-up
        from app.nav.mains import MainsFilter, inputs_from_samples
        from app.nav.offline.ks2d import ks2d_test
        from sim.harness import strategy_init

        res = Harness(cfg, sc, seed=1, nav=[], controller=MissionController(cfg, sc, steer_on="truth")).run()
        MainsFilter(cfg, strategy_init(res.scenario)).run_batch(
            inputs_from_samples(res.imu, res.commands, res.gps, res.origin))
        rng = np.random.default_rng(0)
        ks2d_test(rng.normal(size=(50, 2)), rng.normal(size=(60, 2)))
        # the tlog's writer and reader (the app's recorder, the SITL's log, replay and nearly every system test)
        import tempfile

        from drivers.tlog import TlogWriter, read_tlog

        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "warm.tlog"
            with TlogWriter(path, origin=res.origin) as w:
                for s in res.imu[:10]:
                    w.write_imu(s)
                for fix in res.gps[:2]:
                    w.write_gps(fix)
            read_tlog(path)
    return time.perf_counter() - t0


def warm_all() -> tuple[float, int]:
    """Both parts at once, each in its own process; (the seconds it took, the worst exit status)."""
    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, "-m", "tools.harness.warmup", "--part", part], cwd=ROOT)
             for part in PARTS]
    codes = [pr.wait() for pr in procs]
    return time.perf_counter() - t0, max(codes)


def main(argv: list[str] | None = None) -> int:
    """``[--part NAME]``: one part here, or both in two processes; the time on stderr."""
    args = sys.argv[1:] if argv is None else argv
    if args in (["-h"], ["--help"]):
        print(f"usage: {USAGE}\n\n{__doc__.splitlines()[0]}")
        return 0
    if not args:
        took_s, status = warm_all()
        print(f"numba kernels ready in {took_s:.1f} s", file=sys.stderr)
        return status
    if len(args) != 2 or args[0] != "--part" or args[1] not in PARTS:
        print(f"usage: {USAGE}", file=sys.stderr)
        return 2
    print(f"numba kernels ({args[1]}) ready in {warm(args[1]):.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
