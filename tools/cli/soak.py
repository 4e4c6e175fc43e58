"""``hrc-auv soak``: a long simulated mission in lockstep (10 h by default), with the figures that show the app
does not wear out: the covariance, the memory, the loop latency.

The SITL and the app fly a generated plan (laps of a box at the surface in S2's sea) until ``--hours`` of
simulated time; the command prints a table of figures and checks, and exits 1 when a check fails (the
thresholds are options so that a test can make each fail). ``tools.harness.soak`` says what is measured and
how; outputs in ``--out``: ``soak.json``, ``soak.png`` and the ``hrc-auv sitl`` folder layout.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

from tools.harness.soak import Samples, SoakOptions, run_soak, table
from tools.runs.jsonable import jsonable


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("soak", help="a long simulated mission in lockstep: covariance, memory, latency drift",
                       description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--hours", type=float, default=10.0, help="simulated hours flown (default %(default)s)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--strategies", default="mains,baseline",
                   help="the app's strategies (default %(default)s: the app's own default, what the vehicle runs)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a vehicle parameter for this run (e.g. CID_DURATION_S=60 for a short run)")
    p.add_argument("--sample-s", type=float, default=5.0, help="wall seconds between RSS samples (default %(default)s)")
    p.add_argument("--warmup-min", type=float, default=10.0,
                   help="simulated minutes after the mission's set-up (circle manoeuvre, filters' restart) before "
                   "the RSS start (default %(default)s; at most a fifth of the time left)")
    p.add_argument("--spd-check-every", type=int, default=1,
                   help="the app's nav.spd_check_every for this run (default %(default)s: P tested at every sample)")
    p.add_argument("--max-rss-mib-per-h", type=float, default=1.0,
                   help="the largest RSS slope accepted, MiB per simulated hour (default %(default)s)")
    p.add_argument("--max-latency-ratio", type=float, default=1.5,
                   help="the last window's p99 latency at most this times the first's, + 1 ms (default %(default)s)")
    p.add_argument("--out", default="out/soak", help="output folder (default %(default)s)")
    p.add_argument("--no-plot", action="store_true", help="skip soak.png")
    p.add_argument("--json", action="store_true", help="print soak.json's figures as one JSON line at the end")
    p.set_defaults(func=run)


class SoakProgress:
    """The soak's progress line on stderr: on a terminal rewritten once a wall second, else a line a minute."""

    def __init__(self, hours: float, tty: bool) -> None:
        self.hours = hours
        self.tty = tty
        self.next_s = 0.0

    def __call__(self, s: Samples) -> None:
        now = time.monotonic()
        if now < self.next_s:
            return
        self.next_s = now + (1.0 if self.tty else 60.0)
        t = float(s.progress.get("t_s", 0.0))
        rss = s.rss[-1][2] / 1024.0 if s.rss else math.nan
        err = s.nav_err[-1][1] if s.nav_err else math.nan
        print(("\r" if self.tty else "") + f"soak t={t / 3600.0:6.3f} h of {self.hours:g} h  "
              f"x{float(s.progress.get('rtf', math.nan)):5.1f}  {s.last_state:<10} app RSS {rss:7.1f} MiB"
              f"  nav error {err:6.1f} m", end="" if self.tty else "\n", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    opts = SoakOptions(hours=args.hours, seed=args.seed, strategies=args.strategies, param=args.param,
                       sample_s=args.sample_s, warmup_min=args.warmup_min, spd_check_every=args.spd_check_every,
                       max_rss_mib_per_h=args.max_rss_mib_per_h, max_latency_ratio=args.max_latency_ratio,
                       out=args.out, no_plot=args.no_plot)
    tty = sys.stderr.isatty() and not args.json
    try:
        info = run_soak(opts, on_progress=None if args.json else SoakProgress(args.hours, tty))
    finally:
        if tty:
            print(file=sys.stderr)
    if args.json:
        print(json.dumps(jsonable(info)))
    else:
        print(table(info))
    return 0 if info["passed"] else 1
