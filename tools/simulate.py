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

import numpy as np

from app.config import Config, ConfigError, load_config
from sim.harness import TRUTH_COLUMNS, Harness, MissionController, RunResult
from sim.nldm_reference import rotation_ned_from_body
from sim.scenarios import SCENARIOS, Scenario, get_scenario, run_option_error
from sim.world import truth_csv_line
from tools.cli import ToolError
from tools.run_output import NAV_COLUMNS, hold_if_serving, nav_csv_line  # sitl reads NAV_COLUMNS from here

MAX_DURATION_S = 24 * 3600.0
NAV_DEFAULT = ("mains", "baseline", "ins", "vdnm-open-loop")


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
    from app.viz import add_rerun_argument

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
    from app.nav.strategy import STRATEGIES

    if args.nav.strip().lower() in ("", "none"):
        return []
    names = [n.strip() for n in args.nav.split(",") if n.strip()]
    bad = [n for n in names if n not in STRATEGIES]
    if bad:
        raise ToolError(f"--nav {','.join(bad)}: unknown strategy; known: {', '.join(STRATEGIES)}")
    if len(set(names)) != len(names):
        raise ToolError(f"--nav {args.nav}: a strategy is named twice")
    if args.nav_vc0_mps is not None and not (0.0 <= args.nav_vc0_mps <= 2.0):
        raise ToolError(f"--nav-vc0-mps {args.nav_vc0_mps}: allowed [0, 2] m/s")
    if args.nav_beta_c_deg is not None and not (-360.0 <= args.nav_beta_c_deg <= 360.0):
        raise ToolError(f"--nav-beta-c-deg {args.nav_beta_c_deg}: allowed [-360, 360] deg")
    return names


def write_nav_csv(path: Path, res: RunResult, rate_hz: float) -> None:
    idx = decimation(res, rate_hz)
    with open(path, "w", newline="") as f:
        f.write(",".join(NAV_COLUMNS) + "\n")
        for name, est in res.nav.items():
            for k in idx:
                f.write(nav_csv_line(name, est[k]))


def write_nav_png(path: Path, res: RunResult, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = res.column("t_s")
    tn, te = res.column("north_m"), res.column("east_m")
    fig, axes = plt.subplots(1, 3, figsize=(17, 5.5))
    ax0, ax1, ax2 = axes
    ax0.plot(te, tn, "k", lw=2.0, label="truth (NLDM)")
    for name in res.nav:
        n, e, vc = (res.nav_array(name, f) for f in ("north_m", "east_m", "current_speed_mps"))
        ax0.plot(e, n, lw=1.0, label=name)
        ax1.plot(t, np.hypot(n - tn, e - te), lw=1.0, label=name)
        if np.isfinite(vc).any():
            ax2.plot(t, vc, lw=1.0, label=name)
    ax2.plot(t, res.column("current_speed_mps"), "k", lw=1.5, label="truth")
    # frame the truth: a strategy that runs away (INS alone) leaves the frame rather than squash it
    span = max(float(np.ptp(tn)), float(np.ptp(te)), 50.0)
    ax0.set_xlim(float(np.min(te)) - 0.3 * span, float(np.max(te)) + 0.3 * span)
    ax0.set_ylim(float(np.min(tn)) - 0.3 * span, float(np.max(tn)) + 0.3 * span)
    ax0.set_aspect("equal", adjustable="box")
    ax0.set_xlabel("east [m]")
    ax0.set_ylabel("north [m]")
    ax0.set_title("paths")
    ax1.set_yscale("log")
    ax1.set_xlabel("time [s]")
    ax1.set_ylabel("horizontal error against truth [m]")
    ax1.set_title("position error")
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel("current speed [m/s]")
    ax2.set_title("current speed estimate")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def mission_scenario(base: Scenario, path: str, cfg: Config) -> Scenario:
    """``base``'s environment flying the plan at ``path`` (``sim.scenarios.plan_scenario``)."""
    from app.mission import MissionError
    from sim.scenarios import plan_scenario

    try:
        return plan_scenario(base, path, cfg)
    except MissionError as e:
        raise ToolError(f"--mission {path}: {e}") from None


def build_scenario(args: argparse.Namespace, cfg: Config) -> Scenario:
    if args.scenario is None and args.mission is None:
        raise ToolError("give a scenario (" + ", ".join(sorted(SCENARIOS)) + ") or --mission FILE")
    try:
        sc = get_scenario(args.scenario or "S2", cfg)
    except KeyError as e:
        raise ToolError(str(e.args[0])) from None
    if args.mission is not None:
        sc = mission_scenario(sc, args.mission, cfg)
    if (args.rudder_deg is not None) and sc.schedule is None:
        raise ToolError(f"--rudder-deg contradicts scenario {sc.name}: it flies a mission, not an open-loop schedule")
    return sc.with_overrides(duration_s=args.duration_s, current_speed_mps=args.current_speed_mps,
                             current_dir_deg=args.current_dir_deg, rpm=args.rpm, rudder_deg=args.rudder_deg)


def decimation(res: RunResult, rate_hz: float) -> np.ndarray:
    step = max(1, round(1.0 / (rate_hz * res.dt_s)))
    return np.arange(0, len(res.truth), step)


def write_truth_csv(path: Path, res: RunResult, rate_hz: float) -> None:
    rows = res.truth[decimation(res, rate_hz)]
    with open(path, "w", newline="") as f:
        f.write(",".join(TRUTH_COLUMNS) + "\n")
        for row in rows:
            f.write(truth_csv_line(row))


def write_track_png(path: Path, res: RunResult, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n, e = res.column("north_m"), res.column("east_m")
    fig, ax = plt.subplots(figsize=(7, 7))
    ax.plot(e, n, lw=1.2, label="truth (NLDM)")
    ax.plot(e[0], n[0], "go", label="start")
    ax.plot(e[-1], n[-1], "rs", label="end")
    if res.gps:
        gn, ge = zip(*(res.origin.to_ned(f.lat_deg, f.lon_deg) for f in res.gps), strict=True)
        ax.plot(ge, gn, ".", ms=2, alpha=0.4, label="GPS fixes")
    vc = res.scenario.current_speed_mps
    if vc > 0:
        beta = math.radians(res.scenario.current_dir_deg)
        span = max(np.ptp(n), np.ptp(e), 10.0)
        L = 0.15 * span
        cx, cy = float(np.min(e)) + 0.1 * span, float(np.max(n)) - 0.1 * span
        ax.annotate("", xy=(cx + L * math.sin(beta), cy + L * math.cos(beta)), xytext=(cx, cy),
                    arrowprops={"arrowstyle": "->", "color": "tab:red", "lw": 2})
        ax.text(cx, cy - 0.03 * span, f"current {vc:.2f} m/s to {res.scenario.current_dir_deg:.0f} deg",
                color="tab:red", fontsize=9, va="top")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_tlog(path: Path, res: RunResult, cfg: Config, rate_hz: float) -> None:
    """Every sensor sample and command as the app logs it, and the truth as SIM_STATE."""
    from drivers.tlog import TlogWriter

    origin = res.origin
    keep = set(decimation(res, rate_hz).tolist())
    # merge the streams in time order; at equal times: truth, depth, gps, imu, command, nav
    with TlogWriter(path, origin=origin) as w:
        gi = di = 0
        gps, depth = res.gps, res.depth
        for k, imu in enumerate(res.imu):
            t = imu.t_s
            if k in keep:
                w.write_truth(_truth_from_row(res, k))
            # a step's inputs in the app recorder's order (drivers.tlog.TickStep): depth and fixes, the sample,
            # the command
            while di < len(depth) and depth[di].t_s <= t + 1e-9:
                w.write_depth(depth[di])
                di += 1
            while gi < len(gps) and gps[gi].t_s <= t + 1e-9:
                w.write_gps(gps[gi])
                gi += 1
            w.write_imu(imu)
            w.write_command(res.commands[k])
            for est in res.nav.values():
                if k < len(est) and k % 10 == 0:
                    w.write_nav(est[k])


def write_replay_files(out: Path, cfg: Config, sc: Scenario, args: argparse.Namespace, names: list[str]) -> None:
    """What ``hrc-auv replay`` needs beside run.tlog (``app.replay``): the estimators' config, their start,
    the calibration they were given."""
    from app.replay import CALIBRATION_FILE, CONFIG_FILE, NAV_START_FILE, write_nav_start
    from sim.harness import strategy_init

    (out / CONFIG_FILE).write_text(cfg.model_dump_json(indent=2) + "\n")
    if names:
        write_nav_start(out / NAV_START_FILE, strategy_init(sc, current_speed_mps=args.nav_vc0_mps,
                                                            current_dir_deg=args.nav_beta_c_deg))
    if args.calibration is not None:
        shutil.copyfile(args.calibration, out / CALIBRATION_FILE)


def _truth_from_row(res: RunResult, k: int):  # -> TruthSample
    from sim.truth import TruthSample

    r = res.truth[k]
    c = {name: float(r[i]) for i, name in enumerate(TRUTH_COLUMNS)}
    phi, th, psi = c["roll_rad"], c["pitch_rad"], c["heading_rad"]
    R = rotation_ned_from_body(phi, th, psi)
    vel = R @ np.array([c["u_mps"], c["v_mps"], c["w_mps"]])
    return TruthSample(
        t_s=c["t_s"], north_m=c["north_m"], east_m=c["east_m"], down_m=c["down_m"], roll_rad=phi,
        pitch_rad=th, heading_rad=psi, vel_ned_mps=vel, accel_ned_mps2=np.zeros(3),
        gyro_frd_radps=np.array([c["p_radps"], c["q_radps"], c["r_radps"]]),
        nu_r_mps=np.array([c["ur_mps"], c["vr_mps"], c["wr_mps"]]),
        current_ned_mps=np.array([c["current_north_mps"], c["current_east_mps"], 0.0]),
        wave_heading_rad=c["wave_heading_rad"], rudder_rad=c["rudder_rad"], stern_plane_rad=c["stern_plane_rad"],
        rpm=c["rpm"],
    )


def nav_metrics(res: RunResult) -> dict[str, dict[str, object]]:
    return {name: m.to_dict() for name, m in res.metrics().items()}


def summary(res: RunResult, wall_s: float) -> dict[str, object]:
    return {
        "scenario": res.scenario.name,
        "seed": res.seed,
        "sim_time_s": round(res.sim_time_s + res.dt_s, 6),
        "wall_time_s": round(wall_s, 3),
        "realtime_factor": round((res.sim_time_s + res.dt_s) / max(wall_s, 1e-9), 1),
        "distance_m": round(res.distance_m, 3),
    }


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config, profiles=args.profile)
    except ConfigError as e:
        raise ToolError(str(e)) from None
    _check_options(args, cfg)
    sc = build_scenario(args, cfg)
    names = nav_names(args)
    noise = None
    if args.calibration is not None:
        if "mains" not in names:
            raise ToolError("--calibration is for the MA-INS: add mains to --nav")
        from tools.calibrate import load_calibration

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
        write_replay_files(tmp, cfg, sc, args, names)
        info = summary(res, wall)
        if controller is not None:
            info["mission"] = mission_summary(controller)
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
        info["rerun"] = write_rerun(args.rerun, res, controller, f"simulate {sc.name}")
    if args.json:
        print(json.dumps(info))
    else:
        print_summary(info, res, out)
        if info.get("rerun"):
            print(f"{'rerun':>16}: {info['rerun']}")
    return 0


def write_rerun(target: object, res: RunResult, controller: MissionController | None, name: str) -> str:
    """The run as a rerun recording (``app.viz.log_run``); what became of it."""
    from app.viz import VizError, save_run
    from sim.world import TC

    t = res.column("t_s")
    n = len(t)
    depth = np.full(n, np.nan)
    if res.depth:
        td = np.array([d.t_s for d in res.depth])
        idx = np.searchsorted(td, t + 1e-9, side="right") - 1  # the last reading at or before each step
        vals = np.array([d.depth_m for d in res.depth])
        depth = np.where(idx >= 0, vals[np.clip(idx, 0, None)], np.nan)
    kw: dict[str, object] = {}
    events: list[tuple[float, str, str]] = []
    waypoints: tuple[object, ...] = ()
    if controller is not None:
        if len(controller.reference) == n:
            from app.mission import MissionState

            ref = np.array([r[1] for r in controller.reference])
            state = np.array([r[3] for r in controller.reference])  # the reference is only flown while RUNNING
            kw["heading_ref_rad"] = np.where(state == int(MissionState.RUNNING), ref, np.nan)
            kw["active_seq"] = np.array([r[4] for r in controller.reference])
        events = [(tr.t_s, f"mission: {tr}", "INFO") for tr in controller.log.transitions]
        events += [(rp.t_s, f"mission: item {rp.seq} {rp.outcome}", "INFO") for rp in controller.log.reports]
        waypoints = controller.mission.items
    truth = res.truth[:, [TC["t_s"], TC["north_m"], TC["east_m"], TC["current_speed_mps"]]]
    try:
        logger = save_run(target, list(res.nav), name=name, origin=res.origin, waypoints=waypoints, t_s=t,
                          nav=res.nav, heading_rad=[i.heading_rad for i in res.imu], commands=res.commands,
                          depth_m=depth, truth=truth, gps=res.gps, events=events, **kw)
    except VizError as e:
        print(f"hrc-auv simulate: warning: no rerun recording: {e}", file=sys.stderr)
        return f"failed: {e}"
    hold_if_serving(target, logger)
    return str(target)


def print_summary(info: dict[str, object], res: RunResult, out: Path) -> None:
    """The human-readable summary: the run, the mission's items, the navigation table."""
    from app.nav.metrics import metrics_table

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
    if res.nav:
        print("\nnavigation against truth:")
        print(metrics_table(list(res.metrics().values())))
    files = "truth.csv, track.png, run.tlog, summary.json" + (", nav.csv, nav.png" if res.nav else "")
    print(f"\n{'output':>16}: {out}/ ({files})")


def mission_summary(mc: MissionController) -> dict[str, object]:
    """The mission's outcome (``app.mission.mission_summary``) with what the guidance steered on."""
    from app.mission import mission_summary as summary_of

    return {"steer_on": mc.steer_on, **summary_of(mc.mission, mc.log, mc.warnings)}


def _run_with_progress(harness: Harness, quiet: bool) -> RunResult:
    if quiet or not sys.stderr.isatty():
        return harness.run()
    from tqdm import tqdm

    total = harness.scenario.duration_s
    with tqdm(total=round(total), unit="sim-s", desc=harness.scenario.name, leave=False) as bar:
        last = [0.0]

        def progress(t: float) -> None:
            bar.update(round(t - last[0]))
            last[0] = round(t)

        return harness.run(progress=progress)
