"""``hrc-auv evaluate SCENARIO``: one scenario over many seeds, the navigation figures per strategy
against their goals (docs/figures.md).

Every seed is one closed-loop (or open-loop) run of ``sim/harness.py`` with the chosen estimators beside
the plant, in ``--jobs`` worker processes. For each seed and strategy:

- the **figure**: for a run with a GPS gap (the first interval of at least ``--gap-min-s`` without a fix
  reaching the estimators: S5's dive) the horizontal error of the *last estimate before the first fix
  after the gap* (the error at surfacing: "final error with no GPS after the dive"); when the run ends
  inside the gap, its last estimate; with no gap, the final error. As a percentage of the distance
  travelled (truth path over ground) from the start to that moment;
- the final error (end of the run), RMS and max over the whole run (``app/nav/metrics.py``);
- the MA-INS against the baseline (which has the smaller figure) and the INS alone over the MA-INS;
- the mission outcome (final state, items reached);
- with GPS throughout (no gap, S2): the 2D KS test (docs/mathematics.md) of the strategy's positions at the GPS fix
  times against the GPS positions. The estimate taken is the one of the step *before* the fix arrives
  (predicted, not yet corrected by that fix), so the test does not compare the fix with itself. The true
  positions at the same times are tested the same way, as the reference ("truth (ref)"): the simulated
  GPS error is mostly a slow Gauss-Markov wander, not white, so with thousands of fixes even the truth
  can be told apart from the GPS; a strategy is judged against that.

Aggregates per strategy: median and worst of the figure (m and % of distance), the fraction of seeds on
which the MA-INS beats the baseline, the INS-alone / MA-INS ratio, KS rejections; the goals
with what was measured. Writes ``evaluate.json``, ``evaluate.csv`` (a row per seed and strategy) and
``evaluate.png`` into ``--out`` (default ``out/evaluate/SCENARIO``), all or nothing.

The estimators use the config as loaded once at the start (``[nav.noise]`` etc.): every seed sees the same;
``evaluate.json`` records that ``[nav]`` section and the code's git revision beside the figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from sim.scenarios import SCENARIOS
from tools.analysis.current_bound import DRAWS
from tools.analysis.evaluation import (
    GAP_MIN_S,
    HEADING_CAL_MODES,
    SeedJob,
    evaluation_report,
    format_report,
    run_seeds,
    write_outputs,
)
from tools.analysis.seeds import format_seed_list
from tools.cli import ToolError
from tools.cli.args import config_from_args, seed_list
from tools.cli.progress import Bar
from tools.cli.simulate import nav_names, scenario_of
from tools.runs.simulate import MAX_DURATION_S


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="a scenario over many seeds: navigation figures per strategy, the goals",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario: " + ", ".join(sorted(SCENARIOS)) + " (with --mission: its environment)")
    p.add_argument("--mission", default=None, metavar="FILE", help="fly this plan in the scenario's environment")
    p.add_argument("--seeds", type=seed_list, default="1-20",
                   help="seeds: ranges and lists, e.g. 1-20 or 1-5,9 (default 1-20)")
    p.add_argument("--nav", default="mains,baseline,ins",
                   help="estimators, comma-separated (default %(default)s)")
    p.add_argument("--ins-seeds", type=seed_list, default=None,
                   help="run the INS alone only on these seeds (a subset of --seeds; default: all of them)")
    p.add_argument("--steer-on", default="truth", help="what the guidance steers on: 'truth' or one of --nav")
    p.add_argument("--jobs", type=int, default=2, help="worker processes (default 2: one per core here)")
    p.add_argument("--duration-s", type=float, default=None, help="simulated time per run, s (default: scenario)")
    p.add_argument("--gap-min-s", type=float, default=GAP_MIN_S,
                   help=f"shortest interval without GPS counted as a gap (default {GAP_MIN_S:g} s)")
    p.add_argument("--nav-vc0-mps", type=float, default=None, help="the filters' initial current speed, m/s")
    p.add_argument("--nav-beta-c-deg", type=float, default=None, help="the filters' current direction, deg")
    p.add_argument("--circle-s", type=float, default=None,
                   help="fly the circle manoeuvre for this long before the mission (the current identified and "
                        "the heading curve learnt onboard); default: none, the filters are told the current")
    p.add_argument("--transit-s", type=float, default=0.0,
                   help="after the circle, a straight surface transit of this long before the dive (the plan's start "
                        "moved back along its first leg; mission.transit_s): the heading offset A learnt onboard at "
                        "its end against the circle's current and corrected from then on (default 0: none)")
    p.add_argument("--heading-cal", choices=HEADING_CAL_MODES, default="paper",
                   help="AHRS heading deviation: paper (a new curve per run, never corrected; default), off "
                        "(one vehicle per seed, not corrected), learn (learnt in this mission's --circle-s), "
                        "earlier-run (from a circle of an earlier run of the same vehicle)")
    p.add_argument("--earlier-circle-s", type=float, default=600.0,
                   help="with --heading-cal earlier-run: that run's circle, s (default %(default)s)")
    p.add_argument("--bound-draws", type=int, default=DRAWS,
                   help="with S4's goals: Monte Carlo draws of the ideal estimator of the current per seed, "
                        "tools/analysis/current_bound.py (default %(default)s; 0: none)")
    p.add_argument("--config", default=None, help="vehicle TOML (default config/hrc_auv.toml)")
    p.add_argument("--profile", action="append", default=[], help="config profile to layer (repeatable)")
    p.add_argument("--out", default=None, help="output folder (default out/evaluate/SCENARIO)")
    p.add_argument("--no-plot", action="store_true", help="skip evaluate.png")
    p.add_argument("--report", action="store_true",
                   help="also report.html (self-contained) and report.md: the page hrc-auv report writes, over seeds")
    p.add_argument("--json", action="store_true", help="print the whole result as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786|local",
                   help="run the seeds on Dask distributed (as hrc-auv campaign): a running scheduler, or 'local' "
                        "for a LocalCluster of --jobs workers (default: a process pool of --jobs)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    if args.jobs < 1:
        raise ToolError(f"--jobs {args.jobs}: at least 1")
    if args.duration_s is not None and not (0.0 < args.duration_s <= MAX_DURATION_S):
        raise ToolError(f"--duration-s {args.duration_s}: allowed (0, {MAX_DURATION_S:g}] s")
    if not args.gap_min_s > 0.0:
        raise ToolError(f"--gap-min-s {args.gap_min_s}: must be more than 0 s")
    seeds: list[int] = args.seeds
    # simulate's scenario and strategy checks, on simulate's option names
    sc_args = argparse.Namespace(scenario=args.scenario, mission=args.mission, duration_s=args.duration_s,
                                 current_speed_mps=None, current_dir_deg=None, rpm=None, rudder_deg=None)
    sc = scenario_of(sc_args, cfg)
    names = nav_names(args)
    if not names:
        raise ToolError("--nav none: nothing to evaluate; name at least one strategy")
    if args.steer_on != "truth" and args.steer_on not in names:
        raise ToolError(f"--steer-on {args.steer_on}: not 'truth' nor one of --nav {','.join(names)}")
    if args.steer_on != "truth" and sc.schedule is not None:
        raise ToolError(f"--steer-on {args.steer_on}: scenario {sc.name} is open loop, nothing steers")
    ins_seeds = set(seeds)
    if args.ins_seeds is not None:
        if "ins" not in names:
            raise ToolError("--ins-seeds: add ins to --nav")
        ins_seeds = set(args.ins_seeds)
        extra = sorted(ins_seeds - set(seeds))
        if extra:
            raise ToolError(f"--ins-seeds: seeds {extra} are not in --seeds {format_seed_list(seeds)}")
        if args.steer_on == "ins":
            raise ToolError("--ins-seeds with --steer-on ins: every seed steers on the INS, so every seed needs it")
    out = Path(args.out) if args.out is not None else Path("out") / "evaluate" / sc.name.replace(":", "_")
    if out.exists() and not out.is_dir():
        raise ToolError(f"--out {out}: exists and is not a folder")

    if args.circle_s is not None:
        if sc.schedule is not None:
            raise ToolError(f"--circle-s: scenario {sc.name} is open loop (no mission to fly the circle before); "
                            "--heading-cal earlier-run calibrates it from an earlier run")
        if not 60.0 <= args.circle_s <= 3600.0:
            raise ToolError(f"--circle-s {args.circle_s}: allowed [60, 3600] s")
    if args.transit_s != 0.0:
        if sc.schedule is not None:
            raise ToolError(f"--transit-s: scenario {sc.name} is open loop (no mission to fly a transit in)")
        if not 0.0 < args.transit_s <= 3600.0:
            raise ToolError(f"--transit-s {args.transit_s}: allowed (0, 3600] s (mission.transit_s)")
    if args.heading_cal == "learn" and args.circle_s is None:
        raise ToolError("--heading-cal learn: the curve is learnt in the circle manoeuvre: give --circle-s")
    if not 60.0 <= args.earlier_circle_s <= 3600.0:
        raise ToolError(f"--earlier-circle-s {args.earlier_circle_s}: allowed [60, 3600] s")
    if args.bound_draws < 0 or 0 < args.bound_draws < 2:
        raise ToolError(f"--bound-draws {args.bound_draws}: 0 (none) or at least 2")
    # S4's goals when the filters were started off the true current speed (the scenario's or --nav-vc0-mps)
    current_goals = sc.nav_init.current_speed_mps is not None or args.nav_vc0_mps is not None
    jobs = [SeedJob(cfg=cfg, scenario=sc, seed=s, steer_on=args.steer_on, gap_min_s=args.gap_min_s,
                    nav=tuple(n for n in names if n != "ins" or s in ins_seeds),
                    nav_vc0_mps=args.nav_vc0_mps, nav_beta_c_deg=args.nav_beta_c_deg, circle_s=args.circle_s,
                    heading_cal=args.heading_cal, earlier_circle_s=args.earlier_circle_s, transit_s=args.transit_s,
                    current_bound_draws=args.bound_draws if current_goals else 0) for s in seeds]
    t0 = time.perf_counter()
    with Bar(total=len(jobs), unit="seed", desc=f"{sc.name} x {len(jobs)} seeds", quiet=args.quiet) as bar:
        results = run_seeds(jobs, args.jobs, progress=bar, scheduler=args.scheduler,
                            warn=lambda text: print(f"evaluate: {text}", file=sys.stderr))
    report = evaluation_report(cfg, sc, jobs, results, names=names, steer_on=args.steer_on,
                               gap_min_s=args.gap_min_s, ins_seeds=ins_seeds, workers=args.jobs,
                               wall_s=time.perf_counter() - t0, current_goals=current_goals)
    write_outputs(out, report, results, plot=not args.no_plot, page=args.report)
    if args.json:
        print(json.dumps(report))
    else:
        print(format_report(report))
        files = "evaluate.json, evaluate.csv" + ("" if args.no_plot else ", evaluate.png") + (
            ", report.html, report.md" if args.report else "")
        print(f"\noutput: {out}/ ({files})")
    return 0
