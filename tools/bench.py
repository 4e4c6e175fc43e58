"""``hrc-auv bench NAME``: benchmarks that print figures as ratios against a reference run in the same
process (the machine is shared and noisy; never a timed test). Each bench lives in ``tools/bench_NAME.py``
and exposes ``add_arguments(parser)`` and ``run(args) -> int``."""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Sequence

# bench -> (module, one-line help); only the module of the bench asked for is imported
BENCHES: dict[str, tuple[str, str]] = {
    "sim": ("tools.bench_sim", "plant, environment and sensors over S1 against real time and a numpy reference"),
    "ks": ("tools.bench_ks", "the 2D KS test, 10 000 x 10 000 points, against the brute force"),
    "xbus": ("tools.bench_xbus", "Xbus decoding against a plain struct loop"),
    "em": ("tools.bench_em", "EM over a 30 min run against pykalman"),
    "nmea": ("tools.bench_nmea", "the NMEA parser against pynmeagps"),
    "filter": ("tools.bench_filter", "the MA-INS batch replay and online step against filterpy"),
    "replay": ("tools.bench_replay", "a logged run through the vehicle tick per strategy, against the batch kernel"),
    "app": ("tools.bench_app", "the app at real time against the emulators: CPU and AHRS-to-override latency"),
    "sitl": ("tools.bench_sitl", "the SITL in lockstep against the in-process harness on the same mission"),
    "campaign": ("tools.bench_campaign", "campaign runs on Dask: tasks/min with 1 and 2 workers, per-task overhead"),
}


def register(sub: argparse._SubParsersAction, argv: Sequence[str] = ()) -> None:
    from tools.cli import chosen

    p = sub.add_parser("bench", help="benchmarks: " + ", ".join(BENCHES))
    bsub = p.add_subparsers(dest="bench", required=True, metavar="NAME")
    pick = chosen(argv, list(BENCHES))
    for name, (module, helptext) in BENCHES.items():
        if name != pick:
            bsub.add_parser(name, help=helptext, add_help=False)
            continue
        mod = importlib.import_module(module)
        bp = bsub.add_parser(name, help=helptext)
        mod.add_arguments(bp)
        bp.set_defaults(func=mod.run)
