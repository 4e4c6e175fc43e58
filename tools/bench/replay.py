"""Replay speed: a logged run through the vehicle tick, per strategy, beside the batch MA-INS kernel on the
same samples, timed in the same run.

The log is the golden SITL log (tests/data/golden: 150 s at 100 Hz, the circle manoeuvre and a restart with
the identified current) unless ``--log`` names another. Reading the tlog is timed apart (it builds the
samples); each strategy is then replayed alone through ``app.replay.replay`` (the same ``VehicleTick.step``
the app runs online, on the logged commands), and the MA-INS once more through ``MainsFilter.run_batch``
(the compiled loop over input rows, no per-sample objects) as the reference. Figures are seconds per hour of
100 Hz data, by the wall clock and in CPU time (the process's; on a shared machine the wall clock also counts
the waits for a core), each the best of ``repeat`` runs.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.nav.base import StrategyInit
from app.nav.mains import MainsFilter, input_row
from app.nav.strategy import STRATEGIES as KNOWN
from app.replay import load_run, replay
from tools.analysis.golden import GOLDEN, unpack
from tools.bench import BenchError, Say, option

STRATEGIES = ("mains", "baseline", "ins", "vdnm-open-loop")
GOAL_X = 1.5  # a replay through the tick against the batch kernel on the same samples


@dataclass
class Options:
    """The bench's parameters (``hrc-auv bench replay``'s options, by the same names)."""

    log: str | None = option(None, "a run's tlog (default: the golden SITL log)")
    strategies: str = option(",".join(STRATEGIES), 'strategies to time (default %(default)s)')
    repeat: int = option(2, 'timed replays per strategy (best reported)')


def run(opts: Options, say: Say, note: Say) -> int:
    names = [s.strip() for s in opts.strategies.split(",") if s.strip()]
    bad = [s for s in names if s not in KNOWN]
    if not names or bad:
        raise BenchError(f"strategies {opts.strategies!r}: names among {', '.join(KNOWN)}")
    if opts.repeat < 1:
        raise BenchError(f"repeat {opts.repeat}: must be at least 1")
    with tempfile.TemporaryDirectory(prefix="hrc-auv-bench-replay-") as tmp:
        if opts.log is None:
            log = unpack(GOLDEN, Path(tmp))
        else:
            log = Path(opts.log)
        t0 = time.perf_counter()
        inp = load_run(log)
        t_read = time.perf_counter() - t0
    steps = [s for s in inp.contents.steps if s.command is not None]
    hours = len(steps) * inp.cfg.sim.dt_s / 3600.0
    say(f"log {log.name}: {len(steps)} AHRS samples ({len(steps) * inp.cfg.sim.dt_s:.0f} s); "
          f"read {t_read:.2f} s = {t_read / hours:.1f} s per hour of data")
    for name in names:  # the compiled kernels load and the models build once per strategy, before any timing
        replay(inp, [name])
    per: dict[str, tuple[float, float]] = {}
    for name in names:
        runs = [_timed(lambda name=name: replay(inp, [name])) for _ in range(opts.repeat)]
        per[name] = (min(w for w, _ in runs) / hours, min(c for _, c in runs) / hours)
    # the reference: the MA-INS's compiled loop over the same samples as input rows (the tick's fix placement
    # taken from the replay, no restart: the kernel's cost, not a reproduction)
    res = replay(inp, ["mains"])
    fixes = {}
    for s in steps:
        for g in s.gps:
            if g.valid:
                fixes[s.imu.t_s] = inp.origin.to_ned(g.lat_deg, g.lon_deg)
    rows = np.stack([input_row(s.imu, s.command, fixes.get(s.imu.t_s)) for s in steps])
    first = res.started("mains")[0]
    init = StrategyInit(t_s=first.t_s, north_m=first.north_m, east_m=first.east_m, heading_rad=first.heading_rad)
    runs = [_timed(lambda: MainsFilter(inp.cfg, init).run_batch(rows)) for _ in range(opts.repeat)]
    kernel, kernel_cpu = min(w for w, _ in runs) / hours, min(c for _, c in runs) / hours
    # CPU time beside the wall clock: on a shared machine the wall clock also counts the time waiting for a core
    say(f"\n{'strategy':<16} {'s per hour of data':>19} {'x the batch kernel':>19} {'CPU s per hour':>15} "
        f"{'x kernel (CPU)':>15}")
    for name, (v, c) in per.items():
        say(f"{name:<16} {v:>19.2f} {v / kernel:>19.1f} {c:>15.2f} {c / kernel_cpu:>15.2f}")
    say(f"{'mains (batch)':<16} {kernel:>19.2f} {1.0:>19.1f} {kernel_cpu:>15.2f} {1.0:>15.2f}")
    say(f"\ngoal: each strategy through the tick at most {GOAL_X:g}x the batch kernel (wall / CPU): "
          + ", ".join(f"{k} {'met' if v <= GOAL_X * kernel else 'missed'} / "
                      f"{'met' if c <= GOAL_X * kernel_cpu else 'missed'}" for k, (v, c) in per.items()))
    return 0


def _timed(fn: object) -> tuple[float, float]:
    """(wall, CPU) seconds of one call."""
    t0, c0 = time.perf_counter(), time.process_time()
    fn()  # type: ignore[operator]
    return time.perf_counter() - t0, time.process_time() - c0
