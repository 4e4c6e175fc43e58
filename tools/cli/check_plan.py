"""``hrc-auv check-plan PLAN``: a plan file checked for the turns the vehicle can fly, before a dive.

Each corner flown through needs its fillet's tangent length on both legs, from the heading-rate limit
(``guidance.heading_rate_limit_degps``), the planned speed (``guidance.turn_speed_mps``) and the current:
``--current-speed-mps`` and ``--current-dir-deg`` (where it flows to) when known, else
``guidance.plan_current_mps`` in any direction. The same check as at upload with ``guidance.fillet_turns``
on. Prints one line per corner, per crossing too short for its two fillets that is flown as a loop of the full
radius instead (``guidance.loop_turns``: its radius, length and largest distance from the plan), and per leg
too short, with the shortest leg that works.

Exit status: 0 every leg long enough, 1 some leg too short, 2 bad input (the plan, the config, the options).
"""

from __future__ import annotations

import argparse
import math

from tools.analysis.plan_turns import check_plan_file
from tools.cli import EXIT_FINDING, EXIT_OK, ToolError
from tools.cli.args import config_from_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check-plan", help="a plan file checked for the turns the vehicle can fly",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("plan", metavar="PLAN", help="mission file (QGroundControl .plan or .waypoints)")
    p.add_argument("--config", default=None, help="vehicle TOML (default config/hrc_auv.toml)")
    p.add_argument("--profile", action="append", default=[], help="config profile to layer (repeatable)")
    p.add_argument("--current-speed-mps", type=float, default=None,
                   help="the current's speed, when known (with --current-dir-deg)")
    p.add_argument("--current-dir-deg", type=float, default=None,
                   help="where the current flows to, deg from north (with --current-speed-mps)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    speed, direction = args.current_speed_mps, args.current_dir_deg
    if (speed is None) != (direction is None):
        raise ToolError("--current-speed-mps and --current-dir-deg go together")
    current = None
    if speed is not None and direction is not None:
        if not (math.isfinite(speed) and speed >= 0.0 and math.isfinite(direction)):
            raise ToolError(f"--current-speed-mps {speed:g} --current-dir-deg {direction:g}: need a finite speed "
                            ">= 0 and a finite direction")
        current = (speed * math.cos(math.radians(direction)), speed * math.sin(math.radians(direction)))
    res = check_plan_file(args.plan, cfg, current)
    for line in res.lines():
        print(line)
    if res.short_legs:
        print(f"{len(res.short_legs)} leg(s) too short for their fillets")
        return EXIT_FINDING
    loops = f", {len(res.loops)} crossings flown as loops" if res.loops else ""
    print(f"every leg long enough for its fillets ({len(res.corners)} corners{loops})")
    return EXIT_OK
