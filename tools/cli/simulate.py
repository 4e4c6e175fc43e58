"""``hrc-auv simulate SCENARIO``: fly a scenario in-process and write truth.csv, track.png and run.tlog.

Output goes to a temporary folder beside ``--out`` and is renamed into place only when the whole run
has succeeded, so a refused option or a failed run leaves nothing half-written behind. ``--rerun save=FILE``
(or spawn, connect[=URL], serve) logs the run to rerun (``app.viz``) after it: truth, estimates, GPS,
commands, the mission's plan, reference and transitions.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path

from tqdm import tqdm

from app.config import Config
from app.nav.metrics import metrics_table
from app.viz import VizError, add_rerun_argument
from sim.harness import Harness, MissionController, RunResult
from sim.scenarios import SCENARIOS, Scenario, run_option_error
from tools.analysis.legs import LegFigures, leg_tracks, legs_summary, legs_text
from tools.calibration.noise import load_calibration
from tools.cli import ToolError
from tools.cli.args import config_from_args
from tools.cli.live import hold_if_serving
from tools.runs.files import write_nav_csv, write_replay_files, write_tlog, write_truth_csv
from tools.runs.simulate import (
    MAX_DURATION_S,
    NAV_DEFAULT,
    StrategyError,
    build_scenario,
    mission_summary,
    nav_metrics,
    rerun_recording,
    strategy_names,
    summary,
    write_nav_png,
    write_track_png,
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="fly a scenario in-process (plant, sensors, estimators)",
                       description=__doc__)
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario: " + ", ".join(sorted(SCENARIOS)) + " (with --mission: its environment; default S2)")
    p.add_argument("--mission", default=None, metavar="FILE",
                   help="fly this QGC .plan / QGC WPL 110 file (closed loop) in the scenario's environment")
    p.add_argument("--steer-on", default="truth",
                   help="what the mission's guidance steers on: 'truth' or one of the --nav estimators")
    p.add_argument("--seed", type=int, default=None, help="seed of the run's random generator (default: config)")
    p.add_argument("--duration-s", type=float, default=None, help="simulated time, s")
    p.add_argument("--current-speed-mps", type=float, default=None, help="mean current speed, m/s")
    p.add_argument("--current-dir-deg", type=float, default=None, help="current direction (flowing to), deg")
    p.add_argument("--rpm", type=float, default=None, help="shaft speed of the open-loop schedule, rpm")
    p.add_argument("--rudder-deg", type=float, default=None, help="rudder of the open-loop schedule, deg")
    p.add_argument("--nav", default=",".join(NAV_DEFAULT),
                   help="estimators to run beside the plant, comma-separated, or 'none' (default: all: %(default)s)")
    p.add_argument("--nav-vc0-mps", type=float, default=None, help="the filters' initial current speed, m/s")
    p.add_argument("--nav-beta-c-deg", type=float, default=None,
                   help="the filters' current direction (as identified before the mission), deg")
    p.add_argument("--calibration", default=None,
                   help="EM calibration file (hrc-auv calibrate) for the MA-INS's Q and R")
    p.add_argument("--config", default=None, help="vehicle TOML (default config/hrc_auv.toml)")
    p.add_argument("--profile", action="append", default=[], help="config profile to layer (repeatable)")
    p.add_argument("--truth-rate-hz", type=float, default=10.0, help="rows per second in truth.csv and SIM_STATE")
    p.add_argument("--out", default="out/simulate", help="output folder (default out/simulate)")
    p.add_argument("--no-plot", action="store_true", help="skip track.png")
    p.add_argument("--json", action="store_true", help="print a one-line JSON summary")
    add_rerun_argument(p)
    p.set_defaults(func=run)


def _check_options(args: argparse.Namespace, cfg: Config) -> None:
    why = run_option_error(cfg, seed=args.seed, duration_s=args.duration_s, current_speed_mps=args.current_speed_mps,
                           current_dir_deg=args.current_dir_deg, max_duration_s=MAX_DURATION_S)
    if why is not None:
        raise ToolError(why)
    rpm_max = cfg.vehicle.propeller.rpm_max
    if args.rpm is not None and not (0.0 <= args.rpm <= rpm_max):
        raise ToolError(f"--rpm {args.rpm}: allowed [0, {rpm_max:g}] rpm (vehicle.propeller.rpm_max)")
    dmax = math.degrees(cfg.vehicle.fins.max_deflection_rad)
    if args.rudder_deg is not None and abs(args.rudder_deg) > dmax + 1e-9:
        raise ToolError(f"--rudder-deg {args.rudder_deg}: allowed [-{dmax:.0f}, {dmax:.0f}] deg "
                        "(vehicle.fins.max_deflection_rad)")
    if not (0.1 <= args.truth_rate_hz <= 1.0 / cfg.sim.dt_s):
        raise ToolError(f"--truth-rate-hz {args.truth_rate_hz}: allowed [0.1, {1.0 / cfg.sim.dt_s:g}] Hz")


def nav_names(args: argparse.Namespace) -> list[str]:
    """``--nav`` read (also by ``hrc-auv evaluate``), and the filters' start options checked."""
    try:
        names = strategy_names(args.nav)
    except StrategyError as e:
        raise ToolError(f"--nav {e}") from None
    if args.nav_vc0_mps is not None and not (0.0 <= args.nav_vc0_mps <= 2.0):
        raise ToolError(f"--nav-vc0-mps {args.nav_vc0_mps}: allowed [0, 2] m/s")
    if args.nav_beta_c_deg is not None and not (-360.0 <= args.nav_beta_c_deg <= 360.0):
        raise ToolError(f"--nav-beta-c-deg {args.nav_beta_c_deg}: allowed [-360, 360] deg")
    return names


def scenario_of(args: argparse.Namespace, cfg: Config) -> Scenario:
    """The scenario of the options (also ``hrc-auv evaluate``'s), the rudder's contradiction worded as one."""
    if args.scenario is None and args.mission is None:
        raise ToolError("give a scenario (" + ", ".join(sorted(SCENARIOS)) + ") or --mission FILE")
    sc = build_scenario(cfg, args.scenario, mission=args.mission, duration_s=args.duration_s,
                        current_speed_mps=args.current_speed_mps, current_dir_deg=args.current_dir_deg,
                        rpm=args.rpm, rudder_deg=None)
    if args.rudder_deg is not None:
        if sc.schedule is None:
            raise ToolError(f"--rudder-deg contradicts scenario {sc.name}: it flies a mission, not an open-loop "
                            "schedule")
        sc = sc.with_overrides(rudder_deg=args.rudder_deg)
    return sc


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    _check_options(args, cfg)
    sc = scenario_of(args, cfg)
    names = nav_names(args)
    noise = None
    if args.calibration is not None:
        if "mains" not in names:
            raise ToolError("--calibration is for the MA-INS: add mains to --nav")
        try:
            noise = load_calibration(args.calibration)
        except (OSError, ValueError) as e:
            raise ToolError(f"--calibration {args.calibration}: {e}") from None
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ToolError(f"--out {out}: exists and is not a folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        controller = None
        if sc.schedule is None:  # a mission: closed loop with the app's pilot
            if args.steer_on != "truth" and args.steer_on not in names:
                raise ToolError(f"--steer-on {args.steer_on}: not 'truth' nor one of --nav {','.join(names)}")
            controller = MissionController(cfg, sc, steer_on=args.steer_on)
        harness = Harness(cfg, sc, seed=args.seed, nav=names, nav_current_speed_mps=args.nav_vc0_mps,
                          nav_current_dir_deg=args.nav_beta_c_deg, controller=controller, nav_noise=noise)
        t0 = time.perf_counter()
        res = _run_with_progress(harness, quiet=args.json)
        wall = time.perf_counter() - t0
        write_truth_csv(tmp / "truth.csv", res, args.truth_rate_hz)
        if not args.no_plot:
            write_track_png(tmp / "track.png", res, f"{sc.name}: {sc.description}")
        write_tlog(tmp / "run.tlog", res, harness.cfg, args.truth_rate_hz)
        write_replay_files(tmp, cfg, sc, names, nav_vc0_mps=args.nav_vc0_mps, nav_beta_c_deg=args.nav_beta_c_deg,
                           calibration=args.calibration)
        info = summary(res, wall)
        legs: dict[str, list[LegFigures]] = {}
        if controller is not None:
            info["mission"] = mission_summary(controller)
            legs = leg_tracks(res, controller)
            info["legs"] = legs_summary(legs)
        if res.nav:
            write_nav_csv(tmp / "nav.csv", res, args.truth_rate_hz)
            if not args.no_plot:
                write_nav_png(tmp / "nav.png", res, f"{sc.name}: navigation against truth")
            info["nav"] = nav_metrics(res)
        (tmp / "summary.json").write_text(json.dumps(info, indent=2) + "\n")
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if args.rerun.on:
        # after the output folder is in place: a viewer that cannot be reached costs the run nothing
        info["rerun"] = _rerun(args.rerun, res, controller, f"simulate {sc.name}")
    if args.json:
        print(json.dumps(info))
    else:
        print_summary(info, res, out, legs)
        if info.get("rerun"):
            print(f"{'rerun':>16}: {info['rerun']}")
    return 0


def _rerun(target: object, res: RunResult, controller: MissionController | None, name: str) -> str:
    """The run recorded to rerun; what became of it (a viewer out of reach is a warning, the run stands)."""
    try:
        logger = rerun_recording(target, res, controller, name)
    except VizError as e:
        print(f"hrc-auv simulate: warning: no rerun recording: {e}", file=sys.stderr)
        return f"failed: {e}"
    hold_if_serving(target, logger)
    return str(target)


def print_summary(info: dict[str, object], res: RunResult, out: Path,
                  legs: dict[str, list[LegFigures]] | None = None) -> None:
    """The human-readable summary: the run, the mission's items and legs, the navigation table."""
    for k in ("scenario", "seed", "sim_time_s", "wall_time_s", "realtime_factor", "distance_m"):
        print(f"{k:>16}: {info[k]}")
    mission = info.get("mission")
    if isinstance(mission, dict):
        print(f"\nmission ({mission['final_state']}, steering on {mission['steer_on']}):")
        for it in mission["items"]:
            closest = "-" if it["closest_m"] is None else f"{it['closest_m']:.1f} m"
            print(f"  item {it['seq']:>2} {it['command']:<22} {it['outcome']:<9} t = {it['t_s']:>8.1f} s  "
                  f"closest {closest}")
        if mission["not_reached"]:
            print(f"  not reached: {mission['not_reached']}")
    if legs:
        print("\n" + legs_text(legs))
    if res.nav:
        print("\nnavigation against truth:")
        print(metrics_table(list(res.metrics().values())))
    files = "truth.csv, track.png, run.tlog, summary.json" + (", nav.csv, nav.png" if res.nav else "")
    print(f"\n{'output':>16}: {out}/ ({files})")


def _run_with_progress(harness: Harness, quiet: bool) -> RunResult:
    if quiet or not sys.stderr.isatty():
        return harness.run()
    total = harness.scenario.duration_s
    with tqdm(total=round(total), unit="sim-s", desc=harness.scenario.name, leave=False) as bar:
        last = [0.0]

        def progress(t: float) -> None:
            bar.update(round(t - last[0]))
            last[0] = round(t)

        return harness.run(progress=progress)
