"""``hrc-auv sitl``: the vehicle in software, flown by the app, as ArduPilot's SITL is by its autopilot.

Two processes, as on the vehicle: the SITL (``python -m sim.sitl``) and the app (``python -m app --profile
sitl``, pointed at it). This command starts both, shows a progress line, ends when the mission completes
(plus ``--after-complete-s`` of simulated time), at ``--duration-s`` of simulated time, or on Ctrl-C, stops
both cleanly, and prints the mission's outcome and the navigation metrics against the truth, the table
``hrc-auv simulate`` prints (``tools.harness.sitl`` does the run; docs/sitl.md says what each option does).

Progress: on a terminal one line updated in place; in a pipe or a file a line per minute of simulated time
and at each change of the mission's state or item. With ``--fault`` the summary ends on a table: per fault
its window, what the vehicle said and did, and how soon it had good data again.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import fields
from pathlib import Path
from typing import Any

from app.config import load_config
from app.mission_files import read_mission
from app.viz import add_rerun_argument
from sim.scenarios import get_scenario
from tools.analysis.legs import LegFigures, folder_legs, legs_summary, legs_text
from tools.harness.progress import ProgressPrinter
from tools.harness.sitl import (
    DEFAULT_GCS,
    STRATEGIES_ALL,
    SitlOptions,
    origin_of,
    run_failed,
    run_sitl,
    scenario_name,
    summary_text,
)
from tools.runs.jsonable import jsonable


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sitl", help="the vehicle in software (SITL process) with the app flying it",
                       description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    what = p.add_mutually_exclusive_group()
    what.add_argument("--scenario", default=None, help="S2 (a-to-e) or S5 (submerged): its plan is flown")
    what.add_argument("--mission", default=None, metavar="FILE", help="a QGC .plan / WPL file to fly (S2's sea)")
    what.add_argument("--no-mission", action="store_true",
                      help="wait disarmed at the surface for a ground station to fly a mission")
    p.add_argument("--seed", type=int, default=None, help="the run's seed (the same sea as hrc-auv simulate)")
    p.add_argument("--current-speed-mps", type=float, default=None)
    p.add_argument("--current-dir-deg", type=float, default=None, help="where the water flows to, deg")
    p.add_argument("--sea-state", type=int, default=None)
    p.add_argument("--speed", default="1", help="1 (real time), N (N times faster) or max (lockstep); default 1")
    p.add_argument("--duration-s", type=float, default=None, help="simulated time at most, s")
    p.add_argument("--after-complete-s", type=float, default=60.0,
                   help="simulated time flown on after COMPLETE (surfacing, fixes), default %(default)s s")
    p.add_argument("--gcs", action="append", default=None, metavar="URI",
                   help=f"the app's ground-station link(s) (default {DEFAULT_GCS}: QGC and MAVProxy listen there)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a vehicle parameter for this run (e.g. CID_ENABLE=0, CID_DURATION_S=300)")
    p.add_argument("--strategies", default=",".join(STRATEGIES_ALL), help="the app's navigation strategies")
    p.add_argument("--out", default="out/sitl", help="output folder (default %(default)s)")
    p.add_argument("--no-plot", action="store_true", help="skip track.png and nav.png")
    p.add_argument("--json", action="store_true", help="print a one-line JSON summary at the end")
    p.add_argument("--fault", action="append", default=[], metavar="KIND@T[+DURATION][:ARG]",
                   help="inject a fault at simulated time T (repeatable; sim/faults.py; docs/sitl.md, fault table), "
                   "e.g. mti-unplug@60+5, gps-loss@100+30, autopilot-link-loss@200+10, gcs-loss@150+20, "
                   "app-kill@120, clock-jump@90, mti-garbage@30+60:0.001")
    p.add_argument("--answer-timeout-s", type=float, default=None,
                   help="the SITL's wait for the app's answer in lockstep, wall s (default: the SITL's, minutes: "
                   "a timeout taken makes the run not reproducible, said in the summary)")
    p.add_argument("--log-samples", action="store_true",
                   help="the SITL logs every sensor sample it sent in sim/sim.tlog (to check what the app accepted)")
    p.add_argument("--capture", action="store_true",
                   help="also write what a boat's logger would have recorded (OUT/sim/capture: the MTi's bytes, the "
                   "GPS's NMEA, a ground station's tlog and a DataFlash log of the autopilot, their clocks offset "
                   "as real devices' are), for hrc-auv import")
    add_rerun_argument(p, default=None, extra="default save=OUT/app/run.rrd (the app's live view, beside its tlog)")
    p.set_defaults(func=run)



def options(args: argparse.Namespace) -> SitlOptions:
    """The run's options from the parsed command line (the same names)."""
    return SitlOptions(**{f.name: getattr(args, f.name) for f in fields(SitlOptions) if hasattr(args, f.name)})


def _legs(opts: SitlOptions, info: dict[str, Any]) -> dict[str, list[LegFigures]]:
    """The mission's per-leg figures from the run folder, added to the summary (and its summary.json)."""
    out = Path(str(info.get("out", opts.out)))
    if opts.no_mission or "error" in info or not isinstance(info.get("mission"), dict) \
            or not (out / "truth.csv").is_file():
        return {}
    cfg = load_config()
    try:
        items = (read_mission(opts.mission).items if opts.mission else
                 get_scenario(scenario_name(opts), cfg).waypoints)
        legs = folder_legs(out, items, origin_of(cfg), info["mission"])
    except (OSError, ValueError) as e:
        print(f"hrc-auv sitl: warning: no per-leg figures: {e}", file=sys.stderr)
        return {}
    if legs:
        info["legs"] = legs_summary(legs)
        path = out / "summary.json"
        if path.is_file():
            path.write_text(json.dumps({**json.loads(path.read_text()), "legs": info["legs"]}, indent=2) + "\n")
    return legs


def run(args: argparse.Namespace) -> int:
    opts = options(args)
    tty = sys.stderr.isatty() and not args.json
    printer = ProgressPrinter(sys.stderr, tty) if not args.json else None

    def ready(ev: dict) -> None:
        if not args.json:
            print(f"SITL ready (MTi {ev.get('mti')}, GPS {ev.get('gps')}, autopilot {ev.get('autopilot')}); "
                  f"app started; ground stations: {', '.join(opts.gcs or [DEFAULT_GCS])}", file=sys.stderr)

    info = run_sitl(opts, on_ready=ready, on_progress=printer.update if printer is not None else None,
                    on_stop=printer.close if printer is not None else None)
    legs = _legs(opts, info)
    if args.json:
        print(json.dumps(jsonable(info, drop_private=True)))
    else:
        print(summary_text(info))
        if legs:
            print("\n" + legs_text(legs))
    return 1 if run_failed(info) else 0
