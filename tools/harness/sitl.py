"""One SITL run: the vehicle in software, flown by the app, as ArduPilot's SITL is by its autopilot.

Two processes, as on the vehicle: the SITL (``python -m sim.sitl``: the NLDM, the environment and the
sensor models behind an MTi and a GPS on pseudo-terminals and an autopilot on UDP) and the app
(``python -m app --profile sitl``, pointed at them; the same code as on the vehicle). ``run_sitl`` starts
both, watches the app on a ground-station link of its own (and the truth on the SITL's progress lines),
reports progress through a callback, ends when the mission completes (plus ``after_complete_s`` of simulated
time, so a submerged vehicle surfaces and gets its fixes), at ``duration_s`` of simulated time, or on Ctrl-C,
stops both cleanly (the app first: it neutralises its outputs), and returns the mission's outcome and the
navigation metrics against the truth (``summary_text`` renders them as ``hrc-auv simulate``'s table).

What is flown: ``scenario`` S2|S5 (its plan, loaded by the app as if uploaded, armed and started at once;
the circle manoeuvre first when CID_ENABLE is 1; the app with the scenario's profiles too: the paper's
guidance, as ``hrc-auv simulate S2`` flies it), ``mission`` FILE (the same with any plan, in S2's sea
by default, with the app's own guidance), or ``no_mission`` (the vehicle waits disarmed at the surface for a
ground station to upload a mission, arm and start it: QGroundControl or MAVProxy on udp 14550, ``hrc-auv gcs
fly``, MAVSDK).
Speeds: ``"1"`` real time, ``"N"`` N times faster, ``"max"`` lockstep (the SITL waits for the app's answer to
each command period: same seed, same run, whatever the load). The summary says whether the run is
reproducible: a warning names what let the wall clock in (an answer timeout taken, a stall of the SITL, the
app's own silence timers firing, a fault window flown at real time) and when.

Faults (``sim/faults.py``; the fault table in docs/sitl.md) go to the SITL; two kinds are acted on here,
when the SITL says they begin (``tools.harness.faults``): ``gcs-loss`` and ``app-kill``.

Outputs in ``out``: ``app/`` (the app's run.tlog, config.json, params.toml, app.log), ``sim/`` (the
simulator's truth tlog sim.tlog, truth.csv; with ``capture``, ``sim/capture/``: what a boat's logger would have
recorded, for ``hrc-auv import``, its clocks in ``sim/summary.json``), and beside them ``truth.csv``,
``nav.csv`` (every strategy's estimate at the AHRS rate: ``hrc-auv simulate``'s columns), ``track.png``,
``nav.png``, ``summary.json``. The app's live view is saved beside its tlog, ``app/run.rrd``, unless ``rerun``
says otherwise.
"""

from __future__ import annotations

import collections
import contextlib
import json
import math
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.config import load_config
from app.mission_files import MissionPlan, write_mission
from app.nav.metrics import metrics_table
from app.runlog import mission_outcome
from drivers.tlog import read_tlog
from drivers.vocab.geo import Origin
from drivers.vocab.truth_columns import TRUTH_COLUMNS
from sim.faults import FaultError, parse_faults
from sim.harness import RunResult
from sim.scenarios import get_scenario
from tools.gcs.client import GcsClient, GcsError
from tools.harness.faults import FaultWatch, fault_results, faults_text
from tools.harness.processes import (
    READY_TIMEOUT_S,
    Apps,
    HarnessError,
    JsonLines,
    free_udp_port,
    start_process,
    stop_process,
    wait_for_event,
)
from tools.harness.progress import TRACK_KEPT, Progress, error_on_track
from tools.runs.files import NAV_COLUMNS, write_nav_csv
from tools.runs.jsonable import jsonable
from tools.runs.simulate import write_nav_png, write_track_png

STRATEGIES_ALL = ("mains", "baseline", "ins", "vdnm-open-loop")
DEFAULT_GCS = "udpout:127.0.0.1:14550"
MISSION_SCENARIOS = ("S2", "S5", "a-to-e", "submerged")


@dataclass
class SitlOptions:
    """What a SITL run flies and how (the ``hrc-auv sitl`` options, by the same names)."""

    scenario: str | None = None  # S2 (a-to-e) or S5 (submerged): its plan is flown
    mission: str | None = None  # a QGC .plan / WPL file (S2's sea)
    no_mission: bool = False  # wait disarmed at the surface for a ground station
    seed: int | None = None
    current_speed_mps: float | None = None
    current_dir_deg: float | None = None
    sea_state: int | None = None
    speed: str = "1"  # "1", "N" or "max"
    duration_s: float | None = None  # simulated time at most
    after_complete_s: float = 60.0  # simulated time flown on after COMPLETE
    gcs: list[str] | None = None  # the app's ground-station links (None: DEFAULT_GCS; [] none)
    param: list[str] = field(default_factory=list)  # NAME=VALUE vehicle parameters for the run
    strategies: str = ",".join(STRATEGIES_ALL)
    out: str = "out/sitl"
    no_plot: bool = False
    fault: list[str] = field(default_factory=list)  # KIND@T[+DURATION][:ARG]
    answer_timeout_s: float | None = None
    log_samples: bool = False
    capture: bool = False  # the SITL also writes a boat logger's recordings in out/sim/capture (sim/capture.py)
    rerun: str | None = None  # the app's live view (None: save beside its tlog)
    progress_interval_s: float | None = None  # the SITL's progress lines, wall s (the soak's, to its sampling)


def scenario_name(opts: SitlOptions) -> str:
    """The scenario whose sea (and, unless ``mission`` says otherwise, plan) is flown: S2 by default."""
    if opts.scenario is not None:
        name = opts.scenario
        if name.upper() not in ("S2", "S5") and name not in MISSION_SCENARIOS:
            raise HarnessError(f"scenario {name!r}: the SITL flies missions (S2, S5, a mission file or no_mission); "
                               "open-loop scenarios (S1, S3, S4) fly in-process: hrc-auv simulate")
        return name
    return "S2"


def build_commands(opts: SitlOptions, out: Path, links_dir: Path, ap_port: int, mon_port: int,
                   plan: Path | None) -> tuple[list[str], list[str]]:
    """The SITL's and the app's command lines for a run in ``out`` (the links in ``links_dir``)."""
    py = sys.executable
    sim = [py, "-m", "sim.sitl", "--scenario", scenario_name(opts), "--speed", opts.speed,
           "--mti-link", str(links_dir / "mti"), "--gps-link", str(links_dir / "gps"),
           "--autopilot-listen", f"udpin:127.0.0.1:{ap_port}", "--out", str(out / "sim"), "--stop-on-stdin-eof"]
    if plan is not None:
        sim += ["--mission", str(plan)]
    elif opts.no_mission:
        sim += ["--no-mission"]
    for opt in ("seed", "current_speed_mps", "current_dir_deg", "sea_state", "duration_s"):
        v = getattr(opts, opt)
        if v is not None:
            sim += [f"--{opt.replace('_', '-')}", str(v)]
    for f in opts.fault:
        sim += ["--fault", f]
    if opts.log_samples:
        sim += ["--log-samples"]
    if opts.capture:
        sim += ["--capture"]
    if opts.answer_timeout_s is not None:
        sim += ["--answer-timeout-s", repr(opts.answer_timeout_s)]
    if opts.progress_interval_s is not None:  # the soak's, to its RSS sampling
        sim += ["--progress-interval-s", repr(opts.progress_interval_s)]
    speed = opts.speed.strip().lower()
    scale = 1.0 if speed == "max" else float(speed)
    app = [py, "-m", "app", "--profile", "sitl", "--mti", f"serial:{links_dir / 'mti'}:115200",
           "--gps", f"serial:{links_dir / 'gps'}:4800", "--autopilot", f"udpout:127.0.0.1:{ap_port}",
           "--gcs", f"udpout:127.0.0.1:{mon_port}", "--out", str(out / "app"), "--strategies", opts.strategies,
           "--param-file", str(out / "params.toml"), "--time-scale", repr(scale)]
    for prof in scenario_profiles(opts):  # S2's and S5's own plan: the paper's guidance, as in-process
        app += ["--profile", prof]
    for g in (opts.gcs if opts.gcs is not None else [DEFAULT_GCS]):
        app += ["--gcs", g]
    for prm in opts.param:
        app += ["--param", prm]
    if plan is not None:
        app += ["--mission", str(plan), "--arm-and-start"]
    rerun = opts.rerun
    app += ["--rerun", str(rerun) if rerun is not None else f"save={out / 'app' / 'run.rrd'}"]
    return sim, app


def check_options(opts: SitlOptions) -> None:
    """HarnessError naming the parameter whose value the run cannot take."""
    s = opts.speed.strip().lower()
    if s != "max":
        try:
            v = float(s)
        except ValueError:
            raise HarnessError(f"speed {opts.speed!r}: 1, a number N > 0 or max") from None
        if not (v > 0 and math.isfinite(v)):
            raise HarnessError(f"speed {opts.speed!r}: must be > 0")
    if opts.duration_s is not None and not opts.duration_s > 0:
        raise HarnessError(f"duration_s {opts.duration_s}: must be > 0")
    if opts.after_complete_s < 0:
        raise HarnessError(f"after_complete_s {opts.after_complete_s}: must be >= 0")
    ato = opts.answer_timeout_s
    if ato is not None and not (0.0 < ato <= 3600.0):
        raise HarnessError(f"answer_timeout_s {ato}: allowed (0, 3600] s")
    try:
        parse_faults(opts.fault)
    except FaultError as e:
        raise HarnessError(str(e)) from None
    bad = [s for s in opts.strategies.split(",") if s.strip() not in STRATEGIES_ALL]
    if bad:
        raise HarnessError(f"strategies {opts.strategies!r}: unknown {', '.join(bad)}; "
                           f"known {', '.join(STRATEGIES_ALL)}")


def scenario_profiles(opts: SitlOptions) -> tuple[str, ...]:
    """The config profiles the app flies the scenario's own plan with (``sim.scenarios.Scenario.profiles``: S2
    and S5 the paper's guidance); none for a plan of the user's (``mission``) or one a ground station uploads."""
    if opts.no_mission or opts.mission is not None:
        return ()
    try:
        return get_scenario(scenario_name(opts), load_config()).profiles
    except KeyError as e:
        raise HarnessError(str(e.args[0])) from None


def plan_file(opts: SitlOptions, out: Path) -> Path | None:
    """The plan the app flies: ``mission`` as given, a scenario's as a file (S5 re-depthed), none for
    ``no_mission``."""
    if opts.no_mission:
        return None
    if opts.mission is not None:
        p = Path(opts.mission)
        if not p.is_file():
            raise HarnessError(f"mission {p}: no such file")
        return p.resolve()
    cfg = load_config()
    try:
        sc = get_scenario(scenario_name(opts), cfg)
    except KeyError as e:
        raise HarnessError(str(e.args[0])) from None
    plan = out / "mission.plan"
    write_mission(plan, MissionPlan(items=sc.waypoints))
    return plan.resolve()


def run_sitl(opts: SitlOptions, *, on_ready: Callable[[dict[str, Any]], None] | None = None,
             on_progress: Callable[[Progress, float], None] | None = None,
             on_stop: Callable[[], None] | None = None) -> dict[str, Any]:
    """Fly one run (module docstring); its summary (also written to ``out/summary.json``). ``on_ready`` gets the
    SITL's ready event once the app is started, ``on_progress`` the progress and the wall clock on every pass of
    the watch, ``on_stop`` is called when the watch ends (a terminal's line closed)."""
    check_options(opts)
    out = Path(opts.out)
    if out.exists() and not out.is_dir():
        raise HarnessError(f"out {out}: exists and is not a folder")
    for sub in ("app", "sim"):
        if (out / sub).exists():
            shutil.rmtree(out / sub)
    out.mkdir(parents=True, exist_ok=True)
    plan = plan_file(opts, out)
    links_dir = Path(tempfile.mkdtemp(prefix="hrc-auv-sitl-"))
    ap_port, mon_port = free_udp_port(), free_udp_port()
    sim_cmd, app_cmd = build_commands(opts, out, links_dir, ap_port, mon_port, plan)
    (out / "sim").mkdir(exist_ok=True)
    # the watcher's socket is bound now, before the processes start: a port found free and bound only after
    # the SITL's start-up could be taken meanwhile by another process (pymavlink binds with SO_REUSEADDR, so
    # nothing fails: the watcher then hears nothing; seen with two test workers)
    client = watcher(opts, mon_port)
    sitl = None
    apps = Apps(app_cmd, out)
    prog = Progress()
    stopped_by = "end"
    try:
        sitl = start_process(sim_cmd, out / "sim.log", stdout_pipe=True)
        assert sitl.stdout is not None
        lines = JsonLines(sitl.stdout)
        ready = wait_for_event(lines, sitl, "ready", READY_TIMEOUT_S, out / "sim.log")
        apps.start()
        if on_ready is not None:
            on_ready(ready)
        try:
            stopped_by = _watch(opts, lines, sitl, apps, client, prog, on_progress)
        finally:
            if on_stop is not None:
                on_stop()
    except KeyboardInterrupt:
        stopped_by = "interrupted"
    finally:
        client.close()
        app_rc = stop_process(apps.proc)
        sim_rc = stop_process(sitl)
        shutil.rmtree(links_dir, ignore_errors=True)
    info: dict[str, Any] = {"stopped_by": stopped_by, "app_exit": app_rc, "sim_exit": sim_rc, "out": str(out),
                            "app_lives": apps.lives}
    try:
        info.update(_results(opts, out, plan))
    except (OSError, ValueError) as e:
        info["error"] = f"no results: {e}"
    if opts.fault:
        info["faults"] = fault_results(out, prog.faults.entries if prog.faults is not None else [])
    (out / "summary.json").write_text(json.dumps(jsonable(info, drop_private=True), indent=2) + "\n")
    return info


def run_failed(info: dict[str, Any]) -> bool:
    """A run whose app or SITL exited on its own, or that has no results (``hrc-auv sitl`` exits 1)."""
    return info.get("stopped_by") in ("app exited", "sim exited") or "error" in info


def watcher(opts: SitlOptions, mon_port: int) -> GcsClient:
    """The watcher's link to the app's ground-station port. With a gcs-loss fault the watcher is the ground
    station whose link is cut: an allowed sysid (255, as QGroundControl), heartbeating; otherwise a silent
    observer (250, not allowed to command)."""
    gcs_faults = any(f.startswith("gcs-loss@") for f in opts.fault)
    return GcsClient(f"udpin:127.0.0.1:{mon_port}", source_system=255 if gcs_faults else 250)


def _watch(opts: SitlOptions, lines: JsonLines, sitl: subprocess.Popen[bytes], apps: Apps, client: GcsClient,
           prog: Progress, on_progress: Callable[[Progress, float], None] | None) -> str:
    origin = origin_of(load_config())
    seen_flying = False
    # the truth comes as a track, a point each simulated second, on the SITL's progress lines (about one a wall
    # second); the estimate with the ground station's telemetry (a few a wall second, so in lockstep tens of
    # simulated seconds apart): the error is the newest estimate's against the truth at its time
    track: collections.deque[tuple[float, float, float]] = collections.deque(maxlen=TRACK_KEPT)
    estimates: collections.deque[tuple[float, float, float]] = collections.deque(maxlen=400)
    faults = prog.faults = FaultWatch()
    with client:
        while True:
            for obj in lines.read():
                ev = obj.get("event")
                if ev == "progress":
                    prog.started = True
                    prog.t_s = float(obj.get("t_s", prog.t_s))
                    prog.rtf = float(obj.get("rtf", math.nan))
                    prog.truth_ne = (float(obj["north_m"]), float(obj["east_m"]))
                    pts = obj.get("track") or [[prog.t_s, *prog.truth_ne]]
                    track.extend((float(t), float(n), float(e)) for t, n, e in pts)
                    faults.on_progress(obj)
                elif ev == "start":
                    prog.started = True
                elif ev == "fault":
                    faults.on_fault(obj, client, apps)
                elif ev == "end":
                    return "duration"
            if faults.gcs_cut:
                client.drop_pending()  # the radio is down: nothing arrives, nothing goes out
                time.sleep(0.1)
                continue
            if client.state.sysid is None:
                with contextlib.suppress(GcsError):
                    client.connect(timeout_s=0.1)  # the app's first heartbeat: from then on its state
            client.poll(0.1)
            faults.on_client(client)
            st = client.state
            if st.mission_state is not None:
                prog.state = st.mission_state.name
                if prog.state in ("CURRENT_ID", "RUNNING"):
                    seen_flying = True
                if prog.state == "COMPLETE" and seen_flying and prog.complete_at_s is None:
                    prog.complete_at_s = prog.t_s
            if st.mission_seq is not None:
                prog.item = f"{st.mission_seq}/{st.mission_total}" if st.mission_total else str(st.mission_seq)
            if st.position is not None and (not estimates or estimates[-1][0] != st.position.time_boot_s):
                estimates.append((st.position.time_boot_s, *origin.to_ned(st.position.lat_deg, st.position.lon_deg)))
            err = error_on_track(track, estimates)
            if err is not None:
                prog.est_error_m = err
            if prog.complete_at_s is not None and prog.t_s >= prog.complete_at_s + opts.after_complete_s:
                return "mission complete"
            if apps.proc is not None and apps.proc.poll() is not None:
                return "app exited"
            if sitl.poll() is not None:
                time.sleep(0.05)
                if any(o.get("event") == "end" for o in lines.read()):
                    return "duration"
                return "sim exited"
            if on_progress is not None:
                on_progress(prog, time.monotonic())


# --------------------------------------------------------------------------------------------------
# Results: the app's estimates against the SITL's truth
# --------------------------------------------------------------------------------------------------


def _results(opts: SitlOptions, out: Path, plan: Path | None) -> dict[str, Any]:
    """The run's outcome from its logs: the SITL's summary, the mission, every strategy against the truth."""
    truth_path = out / "sim" / "truth.csv"
    truth = np.loadtxt(truth_path, delimiter=",", skiprows=1, ndmin=2)
    if truth.shape[1] != len(TRUTH_COLUMNS) or truth.shape[0] == 0:
        raise ValueError(f"{truth_path}: no truth rows")
    shutil.copyfile(truth_path, out / "truth.csv")
    contents = read_tlog(out / "app" / "run.tlog", streams=("nav", "gps", "texts"))
    nav = contents.nav_by_strategy()
    cfg = load_config()
    dt = cfg.sim.dt_s
    sc = get_scenario(scenario_name(opts), cfg)
    sc = sc.with_overrides(current_speed_mps=opts.current_speed_mps, current_dir_deg=opts.current_dir_deg)
    info: dict[str, Any] = {"scenario": sc.name if plan is None or opts.scenario else f"mission:{plan.name}",
                            "seed": opts.seed, "speed": opts.speed, "app_warnings": contents.warnings[:5]}
    sim_summary = out / "sim" / "summary.json"
    if sim_summary.exists():
        s = json.loads(sim_summary.read_text())
        info["sim"] = {k: s.get(k) for k in ("sim_time_s", "wall_time_s", "rtf", "answers_received",
                                             "answer_timeouts", "answer_pending_at_stop", "due_samples", "steps",
                                             "seed", "answer_timeout_s", "answer_timeout_t_s", "stalls",
                                             "reproducible", "not_reproducible_because", "capture") if k in s}
        if s.get("speed") == "max" and not opts.fault:
            why = _app_wall_clock_reasons(out)
            if why:
                info["sim"]["reproducible"] = False
                info["sim"]["not_reproducible_because"] = [*s.get("not_reproducible_because", []), *why]
        if info.get("seed") is None:
            info["seed"] = s.get("seed")
    info["mission"] = _mission_outcome(contents)
    if not nav:
        info["nav"] = {}
        return info
    # the estimates on the truth's sample grid (both on the AHRS timeline, one row per 0.01 s)
    k_truth = np.rint(truth[:, 0] / dt).astype(np.int64)
    per: dict[str, dict[int, Any]] = {name: {round(e.t_s / dt): e for e in ests} for name, ests in nav.items()}
    common = [i for i, k in enumerate(k_truth) if all(k in m for m in per.values())]
    if not common:
        raise ValueError("no truth row has every strategy's estimate (did navigation start?)")
    rows = truth[common]
    res = RunResult(scenario=sc, seed=opts.seed or cfg.sim.seed, dt_s=dt, truth=rows,
                    origin=contents.origin or origin_of(cfg), gps=[f for f in contents.gps if f.valid],
                    nav={name: [m[int(k)] for k in k_truth[common]] for name, m in per.items()})
    write_nav_csv(out / "nav.csv", res, 1.0 / dt)
    assert NAV_COLUMNS  # nav.csv has simulate's columns
    if not opts.no_plot:
        write_track_png(out / "track.png", res, f"SITL {info['scenario']}: the truth")
        write_nav_png(out / "nav.png", res, f"SITL {info['scenario']}: the app's navigation against truth")
    info["sim_time_s"] = float(rows[-1, 0])
    info["distance_m"] = round(res.distance_m, 2)
    info["nav"] = {name: m.to_dict() for name, m in res.metrics().items()}
    info["_metrics"] = list(res.metrics().values())
    return info


def _app_wall_clock_reasons(out: Path) -> list[str]:
    """Lockstep without faults: the app's own wall-clock timers that fired (a silent stream taken for a lost
    device, a failsafe); nothing in a lockstep run should trip them, so one that did may have changed it."""
    path = out / "app" / "summary.json"
    if not path.exists():
        return []
    a = json.loads(path.read_text())
    mti = a.get("mti") or {}
    fired = {"MTi silence timeouts (the MTi configured again)": mti.get("stale_timeouts"),
             "AHRS failsafes": a.get("ahrs_failsafes"), "autopilot link failsafes": a.get("autopilot_failsafes")}
    return [f"the app's wall clock reached in: {n} {what}" for what, n in fired.items() if n]


def origin_of(cfg: Any) -> Origin:
    """The mission origin of a config (the GPS's origin)."""
    g = cfg.sensors.gps
    return Origin(g.origin_lat_deg, g.origin_lon_deg)


def _mission_outcome(contents: Any) -> dict[str, Any]:
    """Items and transitions as the app logged them (its STATUSTEXT lines: app.runlog)."""
    d = mission_outcome(contents.texts).to_dict()
    return {k: d[k] for k in ("final_state", "items", "transitions", "current_ids")}



def summary_text(info: dict[str, Any]) -> str:
    """The run's summary for a terminal: the SITL's speed and reproducibility, the mission, the navigation
    against the truth, the fault table, the outputs."""
    lines: list[str] = []
    lines.append(f"\nSITL run ({info.get('stopped_by')}): {info.get('scenario', '?')}, seed {info.get('seed')}, "
          f"speed {info.get('speed')}")
    sim = info.get("sim") or {}
    if sim:
        lines.append(f"  simulated {sim.get('sim_time_s')} s in {sim.get('wall_time_s')} s wall (x{sim.get('rtf')}); "
              f"answers {sim.get('answers_received')} of {sim.get('due_samples')} command periods, "
              f"timeouts {sim.get('answer_timeouts')}")
        if sim.get("reproducible") is False:
            for why in sim.get("not_reproducible_because") or []:
                lines.append(f"  WARNING: not reproducible: {why}")
        elif sim.get("reproducible"):
            lines.append("  reproducible: no wall-clock timeout or stall reached the run (same seed, same run)")
    m = info.get("mission") or {}
    lines.append(f"\nmission ({m.get('final_state')}):")
    for it in m.get("items", []):
        closest = "-" if it["closest_m"] is None else f"{it['closest_m']:.1f} m"
        lines.append(f"  item {it['seq']:>2} {it['outcome']:<9} t = {it['t_s']:>8.1f} s  closest {closest}")
    if info.get("_metrics"):
        lines.append("\nnavigation against truth:")
        lines.append(metrics_table(info["_metrics"]))
    cap = (info.get("sim") or {}).get("capture")
    if cap:
        c = cap["clocks"]
        lines.append(f"\ncapture: {cap['folder']}/ (mti.xbus, gps.nmea, autopilot.tlog, autopilot.bin): the MTi's zero "
                     f"at {c['mti_zero_utc']} (--offset-s {c['mti_zero_utc_s']:.2f}), the autopilot booted "
                     f"{c['autopilot_boot_s']:.3f} s before it")
    table = (info.get("faults") or {}).get("table")
    if table:
        lines.append("\nfaults:")
        lines.append(faults_text(table))
    if "error" in info:
        lines.append(f"\n{info['error']}")
    out = info.get("out")
    lines.append(f"\noutputs: {out}/ (app/run.tlog: the app's log; sim/sim.tlog: the truth; truth.csv, nav.csv, "
          "track.png, nav.png, summary.json)")
    rrd = Path(str(out)) / "app" / "run.rrd"
    if rrd.exists():
        lines.append(f"live view: rerun {rrd}")
    return "\n".join(lines)
