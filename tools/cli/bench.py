"""``hrc-auv bench NAME``: benchmarks that print figures as ratios against a reference run in the same
process (the machine is shared and noisy; never a timed test). Each bench lives in ``tools/bench/NAME.py``:
its ``Options`` dataclass becomes the command line's options (``--name-with-dashes``, the field's help), and
its ``run(opts, say, note)`` report goes to stdout, its notes to stderr."""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import sys
from collections.abc import Sequence
from typing import Any

from tools.cli import chosen

# bench -> (module, one-line help); only the module of the bench asked for is imported
BENCHES: dict[str, tuple[str, str]] = {
    "sim": ("tools.bench.sim", "plant, environment and sensors over S1 against real time and a numpy reference"),
    "ks": ("tools.bench.ks", "the 2D KS test, 10 000 x 10 000 points, against the brute force"),
    "xbus": ("tools.bench.xbus", "Xbus decoding against a plain struct loop"),
    "em": ("tools.bench.em", "EM over a 30 min run against pykalman"),
    "nmea": ("tools.bench.nmea", "the NMEA parser against pynmeagps"),
    "filter": ("tools.bench.filter", "the MA-INS batch replay and online step against filterpy"),
    "tlog": ("tools.bench.tlog", "reading a tlog against pymavlink's reader; the recorder's writing per sample"),
    "replay": ("tools.bench.replay", "a logged run through the vehicle tick per strategy, against the batch kernel"),
    "app": ("tools.bench.app", "the app at real time against the emulators: CPU and AHRS-to-override latency"),
    "sitl": ("tools.bench.sitl", "the SITL in lockstep against the in-process harness on the same mission"),
    "import": ("tools.bench.import", "sea-trial import of an hour of recordings against reading the app's tlog"),
    "campaign": ("tools.bench.campaign", "campaign runs on Dask: tasks/min with 1 and 2 workers, per-task overhead"),
}
TYPES = {"int": int, "float": float, "str": str}


def add_options(p: argparse.ArgumentParser, options: type) -> None:
    """One option per field of a bench's ``Options`` (bool: a flag; ``X | None``: a value of type X)."""
    for f in dataclasses.fields(options):
        flag = "--" + f.name.replace("_", "-")
        helptext = argparse.SUPPRESS if f.metadata.get("hidden") else f.metadata.get("help")
        kind = str(f.type).removesuffix(" | None")
        if kind == "bool":
            p.add_argument(flag, action="store_true", help=helptext)
        else:
            p.add_argument(flag, type=TYPES[kind], default=f.default, help=helptext)


def say(text: str) -> None:
    print(text, flush=True)


def note(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def register(sub: argparse._SubParsersAction, argv: Sequence[str] = ()) -> None:
    p = sub.add_parser("bench", help="benchmarks: " + ", ".join(BENCHES))
    bsub = p.add_subparsers(dest="bench", required=True, metavar="NAME")
    pick = chosen(argv, list(BENCHES))
    for name, (module, helptext) in BENCHES.items():
        if name != pick:
            bsub.add_parser(name, help=helptext, add_help=False)
            continue
        mod = importlib.import_module(module)
        bp = bsub.add_parser(name, help=helptext)
        add_options(bp, mod.Options)

        def run(args: argparse.Namespace, mod: Any = mod) -> int:
            opts = mod.Options(**{f.name: getattr(args, f.name) for f in dataclasses.fields(mod.Options)})
            return int(mod.run(opts, say, note))

        bp.set_defaults(func=run)
