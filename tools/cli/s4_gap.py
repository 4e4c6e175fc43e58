"""``hrc-auv s4-gap``: where the MA-INS loses to the ideal estimator of the current on S4, by ablation.

Each seed is flown once, as ``hrc-auv evaluate S4 --heading-cal earlier-run`` flies it (kept in ``--flights``, so
a second call replays without flying), and the MA-INS is replayed on the same input rows as the vehicle runs it
(``as-flown``, checked against the flight's online estimate) and with one thing given to it at a time
(``--ablate``, ``tools/analysis/s4_gap.py`` lists them). Per variant: the ratio of the MA-INS's second-half RMS
current-speed error (over the seeds) to the ideal estimator's on the same seeds' errors, both RMS, and the median
first time within 10 % beside the ideal's; the share of the gap (ratio - 1) each ablation closes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sim.scenarios import SCENARIOS
from tools.analysis.s4_gap import ABLATIONS, DEFAULT_ABLATIONS, flights, format_gap, gap_report, seed_job
from tools.cli import ToolError
from tools.cli.args import config_from_args, seed_list
from tools.cli.progress import Bar


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("s4-gap", help="S4: the MA-INS against the ideal estimator of the current, by ablation",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=seed_list, default="1-20", help="seeds (default 1-20)")
    p.add_argument("--ablate", default=",".join(DEFAULT_ABLATIONS),
                   help="variants, comma-separated (default: %(default)s); known: " + ", ".join(ABLATIONS))
    p.add_argument("--jobs", type=int, default=2, help="worker processes for the flights (default 2)")
    p.add_argument("--flights", default=None, metavar="DIR",
                   help="the flights' cache (default out/s4-gap/flights): a seed found there is not flown again")
    p.add_argument("--results", default=None, metavar="FILE",
                   help="the replays' results as JSON lines (default FLIGHTS/results.jsonl): a seed and variant "
                        "found there for the same flight, config and code is not replayed again")
    p.add_argument("--fly-only", action="store_true", help="fly the seeds missing from --flights, replay nothing")
    p.add_argument("--config", default=None, help="vehicle TOML (default config/hrc_auv.toml)")
    p.add_argument("--profile", action="append", default=[], help="config profile to layer (repeatable)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--out", default=None, help="also write s4_gap.json here")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    if args.jobs < 1:
        raise ToolError(f"--jobs {args.jobs}: at least 1")
    names = [n.strip() for n in args.ablate.split(",") if n.strip()]
    unknown = [n for n in names if n not in ABLATIONS]
    if unknown:
        raise ToolError(f"--ablate {','.join(unknown)}: unknown; known: {', '.join(ABLATIONS)}")
    sc = SCENARIOS["S4"](cfg)
    folder = Path(args.flights) if args.flights is not None else Path("out") / "s4-gap" / "flights"
    jobs = [seed_job(cfg, sc, s) for s in args.seeds]
    with Bar(total=len(jobs), unit="seed", desc=f"S4 flights x {len(jobs)}", quiet=args.quiet) as bar:
        fl = flights(jobs, folder, args.jobs, progress=bar)
    if args.fly_only:
        print(f"s4-gap: {len(fl)} flights in {folder}/")
        return 0
    with Bar(total=len(names) * len(fl), unit="replay", desc="replays", quiet=args.quiet) as bar:
        report = gap_report(cfg, sc, fl, names, progress=bar,
                            results=Path(args.results) if args.results is not None else folder / "results.jsonl")
    if args.out is not None:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "s4_gap.json").write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report) if args.json else format_gap(report))
    return 0
