"""The soak: a long simulated mission in lockstep (10 h by default), with the figures that show the app
does not wear out: the covariance, the memory, the loop latency.

The two processes of ``hrc-auv sitl --speed max`` (the SITL and the app, started with ``tools.harness.sitl``'s own
command lines, so the app is the one ``hrc-auv sitl`` runs) fly a generated plan (``soak_plan``: laps of a
1000 m x 600 m box at the surface in S2's sea, enough of them to outlast ``--hours``), after the circle
manoeuvre, until ``--hours`` of simulated time. ``run_soak`` watches them instead of ``hrc-auv sitl``'s
watcher because it needs what that one does not keep: the app's PID (its memory) and each SITL progress
line (the answers' latency per stretch of simulated time, ``answer_latency_us``).

What is measured, and how:

- the covariance: the app runs with ``nav.spd_check_every = 1`` (``--spd-check-every``; the vehicle's 100 is a
  CPU saving, not a different filter), so every strategy's own Cholesky test runs on P after every sample and
  a failed one is repaired and flagged ``COVARIANCE_RESET`` on that sample's estimate, which the app's tlog
  holds for every sample. One pass over the tlog (``scan_nav_health``, compiled, in chunks: a 10 h log is a few GB)
  counts the flags and the non-finite or non-positive standard deviations per strategy. P is symmetric by
  construction (``app/nav/kfcore.py`` computes one triangle and mirrors it), so the Cholesky test is the
  whole SPD test. This is the app's own P on every sample, with no replay; a replay (``hrc-auv replay``)
  would give the same estimates bit for bit but holds every estimate in memory, too much for 10 h;
- the app's memory: VmRSS from ``/proc/PID/status`` every ``--sample-s`` wall seconds; start, end, growth,
  growth per simulated hour and the slope of a linear fit (MiB per simulated hour), over the samples after
  the mission's set-up: the circle manoeuvre and the filters' restart with the current it identified, where
  the app's memory grows once (its fixes, the heading bins, the strategies built again), end when the
  mission is first seen RUNNING (``setup_end_s``); the window starts ``--warmup-min`` simulated minutes
  after that (at most a fifth of what is left), so a run of any length measures the steady state. A run
  that never ends its set-up measures from ``--warmup-min`` after the start (at most a fifth of the run).
  The SITL's own RSS is shown beside it (not checked: it keeps every answer's time for its summary);
- the loop latency: the SITL's wall time from writing each answer-asking AHRS sample to the app's answer,
  per window of simulated time (an hour for runs of 2 h or more, else a quarter of the run): p50, p99, and
  the slope of each window's p50 and p99 against simulated time;
- the SITL's answer timeouts, the app's bus drops and dropped AHRS samples (its ``summary.json``), the tlog's
  size, the navigation error of the app's published estimate against the truth (as ``hrc-auv sitl``'s
  progress line: the estimate interpolated at the truth's time) at the end and its maximum.

Checks (exit 1 when one fails; the thresholds are options so that a test can make each fail): the mission
never aborts and is still flying at the end; 0 answer timeouts; 0 repairs and every standard deviation
finite and positive; 0 bus drops and 0 dropped AHRS samples; the RSS slope at most ``--max-rss-mib-per-h``;
the last window's p99 latency at most ``--max-latency-ratio`` times the first's (plus 1 ms: at a few ms a
ratio alone flags scheduling noise).

Outputs in ``--out`` (default ``out/soak``): ``soak.plan``, ``soak_profile.toml``, ``soak.json`` (everything
below, and the samples), ``soak.png`` (RSS, latency and navigation error against simulated time), and the
``hrc-auv sitl`` folder layout (``app/``, ``sim/``, ``app.log``, ``sim.log``).
"""

from __future__ import annotations

import collections
import contextlib
import json
import math
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.config import load_config
from app.mission_files import MissionPlan, waypoint, write_mission
from app.services.nav import TICK_CPU_READ_S, TICK_LONG_S
from drivers.mavlink_extra import mavlink as mav2
from drivers.tlog import ARRAY_NAV, ARRAY_NAV2, COMP_NAV_FIRST
from drivers.tlogscan import TlogScan, message_dtype, scan_tlog
from drivers.vocab.geo import Origin
from drivers.vocab.messages import NavHealth
from sim.scenarios import get_scenario
from tools.gcs.client import GcsClient, GcsError
from tools.harness.processes import (
    READY_TIMEOUT_S,
    HarnessError,
    JsonLines,
    free_udp_port,
    start_process,
    stop_process,
    wait_for_event,
)
from tools.harness.progress import error_at_truth
from tools.harness.sitl import SitlOptions, build_commands, origin_of
from tools.runs.jsonable import jsonable

BOX_NORTH_M = 1000.0
BOX_EAST_M = 600.0
BOX_OFFSET_M = 300.0  # the box's first corner north of the start: the first leg is never a short one
# the box's laps over the simulated time asked, at a ground speed no vehicle of this size beats (1.9 m/s
# through the water plus the 0.2 m/s current), so the mission is still flying when the time is up
LAP_SPEED_MPS = 2.5
COVARIANCE_RESET = int(NavHealth.COVARIANCE_RESET)
NAV_ARRAYS = (ARRAY_NAV, ARRAY_NAV2)  # health is data[6] in both
MAX_NAV = 16
MIB = 1024.0 * 1024.0


@dataclass
class SoakOptions:
    """What a soak flies and the limits its checks hold it to (the ``hrc-auv soak`` options, by the same names)."""

    hours: float = 10.0  # simulated hours flown
    seed: int = 1
    strategies: str = "mains,baseline"
    param: list[str] = field(default_factory=list)  # NAME=VALUE vehicle parameters for the run
    sample_s: float = 5.0  # wall seconds between RSS samples
    warmup_min: float = 10.0  # simulated minutes after the mission's set-up before the RSS window
    spd_check_every: int = 1  # the app's nav.spd_check_every for this run
    max_rss_mib_per_h: float = 1.0
    max_latency_ratio: float = 1.5
    out: str = "out/soak"
    no_plot: bool = False


class SoakError(HarnessError):
    """A soak the harness refuses: the parameter named, its value, what it must be."""


# --------------------------------------------------------------------------------------------------
# The plan
# --------------------------------------------------------------------------------------------------


def soak_plan(hours: float, cfg: Any) -> Any:
    """Laps of a box at the surface from S2's start, enough to outlast ``hours`` (``LAP_SPEED_MPS``)."""
    g = cfg.sensors.gps
    origin = Origin(g.origin_lat_deg, g.origin_lon_deg)
    start = get_scenario("S2", cfg).waypoints[0]
    n0, e0 = origin.to_ned(start.lat_deg, start.lon_deg)
    lap_m = 2.0 * (BOX_NORTH_M + BOX_EAST_M)
    laps = max(1, math.ceil(hours * 3600.0 * LAP_SPEED_MPS / lap_m))
    corners = ((BOX_OFFSET_M, 0.0), (BOX_OFFSET_M + BOX_NORTH_M, 0.0), (BOX_OFFSET_M + BOX_NORTH_M, BOX_EAST_M),
               (BOX_OFFSET_M, BOX_EAST_M))
    items = []
    for _ in range(laps):
        for dn, de in corners:
            lat, lon = origin.to_geodetic(n0 + dn, e0 + de)
            items.append(waypoint(len(items), lat, lon, 0.0))
    lat, lon = origin.to_geodetic(n0 + corners[0][0], e0)
    items.append(waypoint(len(items), lat, lon, 0.0))  # the box closed
    return MissionPlan(items=tuple(items), home_lat_deg=start.lat_deg, home_lon_deg=start.lon_deg)


# --------------------------------------------------------------------------------------------------
# The tlog pass: every estimate's health and standard deviations
# --------------------------------------------------------------------------------------------------


def _tlog_chunks(path: Path, chunk_bytes: int = 64 * 1024 * 1024) -> Iterator[TlogScan]:
    """The tlog's records in scans of about ``chunk_bytes`` (a 10 h log is a few GB): each scan goes up to
    where its complete records end, the next starts there. A chunk that ends inside damage (a record's start
    inside a damaged stretch is only a candidate, so the scanner's ``stop`` can lie past it) goes on from after
    the last record that checked (``end_of_good``) and reads what follows whole; a chunk without one goes on
    from its ``stop``."""
    with open(path, "rb") as f:
        carry = b""
        while True:
            block = f.read(chunk_bytes)
            buf = carry + block
            if not buf:
                return
            scan = scan_tlog(buf)
            yield scan
            if not block:
                return
            carry = buf[scan.end_of_good if len(scan) else scan.stop:]


def _nav_strategy_names(scan: TlogScan, names: dict[int, str]) -> None:
    """Component -> strategy, from the "nav strategy: NAME" STATUSTEXTs (written before each strategy's first
    estimate), into ``names``."""
    rows = scan.rows_of(mav2.MAVLINK_MSG_ID_STATUSTEXT)
    rows = rows[scan.compid[rows] >= COMP_NAV_FIRST]
    texts = scan.table(mav2.MAVLINK_MSG_ID_STATUSTEXT, rows)["text"].tolist()
    for comp, raw in zip(scan.compid[rows].tolist(), texts, strict=True):
        text = raw.split(b"\0", 1)[0].decode("utf-8", "replace")
        if text.startswith("nav strategy:"):
            names.setdefault(int(comp), text.split(":", 1)[1].strip())


def scan_nav_health(path: Path) -> dict[str, Any]:
    """Per strategy: estimates, COVARIANCE_RESET flags (the repairs), bad standard deviations, their range;
    from the tlog's nav DEBUG_FLOAT_ARRAYs (``drivers.tlogscan``: the records that check). ``skipped_bytes``:
    the bytes outside them (damage)."""
    dfa = mav2.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY
    head = message_dtype(dfa).fields["data"][1] + 4 * 7  # array_id and data[0..6]: std N, E at 4, 5, health at 6
    names: dict[int, str] = {}
    acc = np.zeros((MAX_NAV, 5))  # per component: estimates, repairs, bad std, min std, max std
    acc[:, 3], acc[:, 4] = math.inf, -math.inf
    size = path.stat().st_size
    in_records = 0
    for scan in _tlog_chunks(path):
        _nav_strategy_names(scan, names)
        in_records += int((scan.end - scan.start).sum())
        rows = scan.rows_of(dfa)
        comp = scan.compid[rows] - COMP_NAV_FIRST
        tab = scan.table(dfa, size=head)
        nav = (comp >= 0) & (comp < MAX_NAV) & np.isin(tab["array_id"], NAV_ARRAYS)
        comp, d = comp[nav], tab["data"][nav].astype(np.float64)
        for c in np.unique(comp).tolist():
            sel = comp == c
            std = d[sel][:, 4:6]
            good = (std > 0.0) & np.isfinite(std)
            acc[c, 0] += sel.sum()
            acc[c, 1] += ((d[sel][:, 6].astype(np.int64) & COVARIANCE_RESET) != 0).sum()
            acc[c, 2] += (~good).sum()
            if good.any():
                acc[c, 3], acc[c, 4] = min(acc[c, 3], std[good].min()), max(acc[c, 4], std[good].max())
    per: dict[str, Any] = {}
    for c in range(MAX_NAV):
        if acc[c, 0] == 0:
            continue
        name = names.get(COMP_NAV_FIRST + c, f"component {COMP_NAV_FIRST + c}")
        ok = math.isfinite(acc[c, 3])
        per[name] = {"estimates": int(acc[c, 0]), "repairs": int(acc[c, 1]), "bad_std": int(acc[c, 2]),
                     "std_min_m": float(acc[c, 3]) if ok else None, "std_max_m": float(acc[c, 4]) if ok else None}
    return {"strategies": per, "skipped_bytes": int(size - in_records), "tlog_bytes": int(size)}


# --------------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------------


@dataclass
class Samples:
    """What the watcher keeps: RSS samples, the latencies by progress line, the navigation error."""

    rss: list[tuple[float, float, float, float]] = field(default_factory=list)  # wall s, sim s, app, sitl KiB
    latency: list[tuple[float, np.ndarray]] = field(default_factory=list)  # sim s of the line, latencies us
    nav_err: list[tuple[float, float]] = field(default_factory=list)  # sim s, m
    states: collections.Counter[str] = field(default_factory=collections.Counter)  # mission states seen
    last_state: str = "?"
    armed: bool = False
    progress: dict[str, Any] = field(default_factory=dict)  # the last progress line
    end: dict[str, Any] | None = None  # the SITL's end event (its summary)
    stopped_by: str = ""
    setup_end_s: float | None = None  # sim s when the mission was first seen RUNNING: the set-up over


def rss_kib(pid: int) -> float:
    """VmRSS of a process, KiB (nan once it has gone)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return float(line.split()[1])
    except OSError:
        pass
    return math.nan


def sitl_options(opts: SoakOptions, out: Path, plan: Path) -> SitlOptions:
    """The SITL run the soak's processes are started for: the plan in lockstep for ``hours``, no live view."""
    # each RSS sample takes its simulated time from the SITL's last progress line (once a wall second by
    # default): at lockstep speed a wall second is tens of simulated seconds, so a short soak's fitted window
    # could hold samples of a single simulated time and no slope. The lines come as often as the samples
    # (within the SITL's allowed 0.05-1 s)
    return SitlOptions(mission=str(plan), speed="max", duration_s=opts.hours * 3600.0, seed=opts.seed,
                       strategies=opts.strategies, out=str(out), rerun="off", no_plot=True, param=list(opts.param),
                       # only the watcher's link: nothing goes to udp 14550 (a QGC of someone's) for hours
                       gcs=[], progress_interval_s=min(1.0, max(0.05, opts.sample_s)))


def check_options(opts: SoakOptions) -> None:
    """SoakError naming the parameter whose value the soak cannot take."""
    if not (opts.hours > 0 and math.isfinite(opts.hours)):
        raise SoakError(f"hours {opts.hours}: must be > 0")
    if not opts.sample_s > 0:
        raise SoakError(f"sample_s {opts.sample_s}: must be > 0")
    if opts.warmup_min < 0:
        raise SoakError(f"warmup_min {opts.warmup_min}: must be >= 0")
    if opts.spd_check_every < 1:
        raise SoakError(f"spd_check_every {opts.spd_check_every}: must be >= 1")


def run_soak(opts: SoakOptions, on_progress: Callable[[Samples], None] | None = None) -> dict[str, Any]:
    """Fly the soak (module docstring); its figures and checks (also in ``out/soak.json``, with the samples,
    and ``out/soak.png``). ``on_progress`` gets the samples on every pass of the watch."""
    check_options(opts)
    out = Path(opts.out)
    if out.exists() and not out.is_dir():
        raise SoakError(f"out {out}: exists and is not a folder")
    for stale in ("app", "sim"):  # a run of its own: no tlog, and no persisted parameters, of an earlier one
        shutil.rmtree(out / stale, ignore_errors=True)
    (out / "params.toml").unlink(missing_ok=True)
    (out / "sim").mkdir(parents=True, exist_ok=True)
    cfg = load_config()
    plan = (out / "soak.plan").resolve()
    write_mission(plan, soak_plan(opts.hours, cfg))
    profile = (out / "soak_profile.toml").resolve()
    profile.write_text("# hrc-auv soak: the covariance tested at every sample (tools/harness/soak.py)\n"
                       f"[nav]\nspd_check_every = {opts.spd_check_every}\n")
    wall0 = time.monotonic()
    s = _fly(opts, out, plan, profile, on_progress)
    wall_s = time.monotonic() - wall0
    info = figures(opts, out, s, wall_s)
    info["checks"] = checks(opts, info)
    info["passed"] = all(c["ok"] for c in info["checks"])
    (out / "soak.json").write_text(json.dumps(jsonable({**info, "samples": _samples_dict(s)}), indent=2) + "\n")
    if not opts.no_plot:
        with contextlib.suppress(Exception):  # a plot is for people: its failure must not hide the figures
            plot(out / "soak.png", s, info)
    return info


def _fly(opts: SoakOptions, out: Path, plan: Path, profile: Path,
         on_progress: Callable[[Samples], None] | None) -> Samples:
    links_dir = Path(tempfile.mkdtemp(prefix="hrc-auv-soak-"))
    ap_port, mon_port = free_udp_port(), free_udp_port()
    sim_cmd, app_cmd = build_commands(sitl_options(opts, out, plan), out, links_dir, ap_port, mon_port, plan)
    app_cmd += ["--profile", str(profile)]  # layered over the sitl profile
    origin = origin_of(load_config())
    s = Samples()
    sim = app = None
    duration_s = opts.hours * 3600.0
    truth_due: list[tuple[float, float, float]] = []
    estimates: collections.deque[tuple[float, float, float]] = collections.deque(maxlen=400)
    # the watcher's socket bound before the processes start (tools/harness/sitl.py says why)
    client = GcsClient(f"udpin:127.0.0.1:{mon_port}", source_system=250)
    try:
        sim = start_process(sim_cmd, out / "sim.log", stdout_pipe=True)
        assert sim.stdout is not None
        lines = JsonLines(sim.stdout)
        wait_for_event(lines, sim, "ready", READY_TIMEOUT_S, out / "sim.log")
        app = start_process(app_cmd, out / "app.log", stdout_pipe=False)
        next_rss = time.monotonic()
        with client:
            while not s.stopped_by:
                for obj in lines.read():
                    ev = obj.get("event")
                    if ev == "progress":
                        s.progress = obj
                        t = float(obj.get("t_s", 0.0))
                        lat = obj.get("answer_latency_us")
                        if lat:
                            s.latency.append((t, np.asarray(lat, dtype=np.int64)))
                        truth_due.append((t, float(obj["north_m"]), float(obj["east_m"])))
                    elif ev == "end":
                        s.end = obj
                        s.stopped_by = "duration"
                if client.state.sysid is None:
                    with contextlib.suppress(GcsError):
                        client.connect(timeout_s=0.1)
                client.poll(0.1)
                st = client.state
                if st.mission_state is not None:
                    s.last_state, s.armed = st.mission_state.name, st.armed
                    s.states[s.last_state] += 1
                    if s.setup_end_s is None and s.last_state == "RUNNING":
                        # the newest simulated time known here: the last progress line's or the last position's
                        # (the SITL's navigation time is its simulated time)
                        s.setup_end_s = max(float(s.progress.get("t_s", 0.0)),
                                            st.position.time_boot_s if st.position is not None else 0.0)
                while st.positions:  # every report, not the newest per poll: at x30 a poll is 3 simulated s
                    pos = st.positions.popleft()
                    if not estimates or estimates[-1][0] != pos.time_boot_s:
                        estimates.append((pos.time_boot_s, *origin.to_ned(pos.lat_deg, pos.lon_deg)))
                while truth_due and estimates and estimates[-1][0] >= truth_due[0][0]:
                    t_due = truth_due[0][0]
                    err = error_at_truth(truth_due[:1], estimates)
                    truth_due.pop(0)
                    if err is not None:
                        s.nav_err.append((t_due, err))
                now = time.monotonic()
                if now >= next_rss:
                    next_rss = now + opts.sample_s
                    s.rss.append((now, float(s.progress.get("t_s", 0.0)), rss_kib(app.pid), rss_kib(sim.pid)))
                if not s.stopped_by and app.poll() is not None:
                    s.stopped_by = f"app exited ({app.returncode})"
                if not s.stopped_by and sim.poll() is not None:
                    time.sleep(0.1)
                    for obj in lines.read():
                        if obj.get("event") == "end":
                            s.end, s.stopped_by = obj, "duration"
                    if not s.stopped_by:
                        s.stopped_by = f"sim exited ({sim.returncode})"
                if on_progress is not None:
                    on_progress(s)
    except KeyboardInterrupt:
        s.stopped_by = "interrupted"
    finally:
        client.close()  # closed again by its with-block when that ran: harmless
        stop_process(app)  # the app first: it neutralises its outputs and writes its summary.json
        stop_process(sim)
        shutil.rmtree(links_dir, ignore_errors=True)
    if s.end is None and (out / "sim" / "summary.json").is_file():
        with contextlib.suppress(ValueError):
            s.end = json.loads((out / "sim" / "summary.json").read_text())
    if s.stopped_by == "duration" and s.end is not None and s.end.get("sim_time_s", 0.0) < duration_s - 1.0:
        s.stopped_by = f"sim ended early ({s.end.get('reason')})"
    return s



# --------------------------------------------------------------------------------------------------
# Figures and checks
# --------------------------------------------------------------------------------------------------


def _fit_slope(x: np.ndarray, y: np.ndarray) -> float | None:
    if x.size < 2 or np.ptp(x) <= 0:
        return None
    return float(np.polyfit(x, y, 1)[0])


def latency_windows(lat: list[tuple[float, np.ndarray]], duration_s: float) -> tuple[float, list[dict[str, Any]]]:
    """The latencies by window of simulated time (each progress line's go to the window of its time)."""
    win = 3600.0 if duration_s >= 7200.0 else duration_s / 4.0
    n_win = max(1, math.ceil(duration_s / win - 1e-9))
    buckets: list[list[np.ndarray]] = [[] for _ in range(n_win)]
    for t, a in lat:
        # a line reports the answers since the one before: they belong to the stretch just ended
        buckets[min(n_win - 1, max(0, int((t - 1e-6) // win)))].append(a)
    rows = []
    for i, b in enumerate(buckets):
        if not b:
            continue
        a = np.concatenate(b) / 1e3
        rows.append({"from_h": round(i * win / 3600.0, 4), "to_h": round(min((i + 1) * win, duration_s) / 3600.0, 4),
                     "n": int(a.size), "p50_ms": round(float(np.percentile(a, 50)), 3),
                     "p99_ms": round(float(np.percentile(a, 99)), 3), "max_ms": round(float(a.max()), 3)})
    return win, rows


def figures(opts: SoakOptions, out: Path, s: Samples, wall_s: float) -> dict[str, Any]:
    duration_s = opts.hours * 3600.0
    end = s.end or {}
    info: dict[str, Any] = {"hours": opts.hours, "seed": opts.seed, "strategies": opts.strategies,
                            "stopped_by": s.stopped_by, "wall_s": round(wall_s, 1),
                            "sim_time_s": end.get("sim_time_s"), "rtf": end.get("rtf"),
                            "answers": end.get("answers_received"), "due_samples": end.get("due_samples"),
                            "answer_timeouts": end.get("answer_timeouts"),
                            "unanswerable_samples": end.get("unanswerable_samples"),
                            "latency_whole_run_ms": end.get("answer_latency_ms"),
                            "mission": {"final_state": s.last_state, "armed_at_end": s.armed,
                                        "states_seen": sorted(s.states)}}
    app_summary = out / "app" / "summary.json"
    a: dict[str, Any] = {}
    if app_summary.is_file():
        with contextlib.suppress(ValueError):
            a = json.loads(app_summary.read_text())
    info["app"] = {"bus_drops": sum(a.get("bus_drops", {}).values()) if "bus_drops" in a else None,
                   "bus_drops_by_topic": a.get("bus_drops"), "imu_dropped": a.get("imu_dropped"),
                   "samples": a.get("samples"), "tick_max_ms": a.get("tick_max_ms"), "cpu_s": a.get("cpu_s"),
                   "tick_max_at_s": a.get("tick_max_at_s"), "tick_max_state": a.get("tick_max_state"),
                   "tick_max_send_ms": a.get("tick_max_send_ms"), "send_max_ms": a.get("send_max_ms"),
                   "ticks_long": a.get("ticks_long"), "tick_max_cpu_ms": a.get("tick_max_cpu_ms"),
                   "tick_cpu_max_ms": a.get("tick_cpu_max_ms"),
                   "exit_status": a.get("status")}
    tlog = out / "app" / "run.tlog"
    if tlog.is_file():
        t0 = time.monotonic()
        info["covariance"] = scan_nav_health(tlog)
        info["covariance"]["scan_s"] = round(time.monotonic() - t0, 1)
        info["covariance"]["spd_check_every"] = opts.spd_check_every
        info["tlog_mib"] = round(tlog.stat().st_size / MIB, 1)
    info["memory"] = memory_figures(s.rss, s.setup_end_s, duration_s, opts.warmup_min)
    # windows over the time flown (a run cut short, Ctrl-C, still compares whole windows)
    flown_s = float(end.get("sim_time_s") or duration_s) or duration_s
    win, rows = latency_windows(s.latency, min(duration_s, flown_s))
    lat: dict[str, Any] = {"window_h": round(win / 3600.0, 4), "windows": rows}
    if rows:
        mid = np.array([(w["from_h"] + w["to_h"]) / 2.0 for w in rows])
        whole = [w for w in rows if w["to_h"] - w["from_h"] >= 0.5 * win / 3600.0] or rows
        lat.update({"first": whole[0], "last": whole[-1],
                    "p50_slope_ms_per_h": _round(_fit_slope(mid, np.array([w["p50_ms"] for w in rows])), 4),
                    "p99_slope_ms_per_h": _round(_fit_slope(mid, np.array([w["p99_ms"] for w in rows])), 4)})
    info["latency"] = lat
    if s.nav_err:
        e = np.array(s.nav_err)
        info["nav_error_m"] = {"final": round(float(e[-1, 1]), 2), "at_h": round(float(e[-1, 0]) / 3600.0, 3),
                               "max": round(float(e[:, 1].max()), 2), "median": round(float(np.median(e[:, 1])), 2)}
    return info


def memory_figures(rss: list[tuple[float, float, float, float]], setup_end_s: float | None, duration_s: float,
                   warmup_min: float) -> dict[str, Any]:
    """The app's RSS figures over the samples (wall s, sim s, app KiB, SITL KiB) from ``warmup_min`` after the
    set-up's end (at most a fifth of the time left; from the start when the set-up never ended) to the end."""
    base_s = setup_end_s if setup_end_s is not None else 0.0
    from_s = base_s + min(warmup_min * 60.0, max(duration_s - base_s, 0.0) / 5.0)
    r = np.array([x for x in rss if x[1] >= from_s and math.isfinite(x[2])]).reshape(-1, 4)
    mem: dict[str, Any] = {"setup_end_s": setup_end_s, "warmup_s": from_s - base_s, "from_s": from_s,
                           "samples": int(r.shape[0])}
    if r.shape[0] >= 2:
        t_h, app_mib, sim_mib = r[:, 1] / 3600.0, r[:, 2] / 1024.0, r[:, 3] / 1024.0
        span_h = float(t_h[-1] - t_h[0])
        mem.update({"start_mib": round(float(app_mib[0]), 2), "end_mib": round(float(app_mib[-1]), 2),
                    "max_mib": round(float(app_mib.max()), 2),
                    "growth_mib": round(float(app_mib[-1] - app_mib[0]), 2), "span_h": round(span_h, 3),
                    "growth_mib_per_h": round(float(app_mib[-1] - app_mib[0]) / span_h, 3) if span_h > 0 else None,
                    "slope_mib_per_h": _round(_fit_slope(t_h, app_mib), 3),
                    "sitl_start_mib": round(float(sim_mib[0]), 2), "sitl_end_mib": round(float(sim_mib[-1]), 2),
                    "sitl_slope_mib_per_h": _round(_fit_slope(t_h, sim_mib), 3)})
    return mem


def _round(v: float | None, nd: int) -> float | None:
    return None if v is None else round(v, nd)


def checks(opts: SoakOptions, info: dict[str, Any]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []

    def check(name: str, ok: bool, value: Any, limit: str) -> None:
        out.append({"check": name, "ok": bool(ok), "value": value, "limit": limit})

    m = info["mission"]
    check("ran the full time", info["stopped_by"] == "duration", info["stopped_by"], "duration")
    check("mission flying at the end, never aborted",
          m["final_state"] in ("CURRENT_ID", "RUNNING") and m["armed_at_end"] and "ABORT" not in m["states_seen"],
          m["final_state"], "CURRENT_ID or RUNNING, no ABORT")
    check("answer timeouts", info.get("answer_timeouts") == 0, info.get("answer_timeouts"), "0")
    cov = info.get("covariance", {}).get("strategies", {})
    names = [n.strip() for n in opts.strategies.split(",") if n.strip()]
    for n in names:
        c = cov.get(n)
        check(f"{n}: covariance repairs", c is not None and c["repairs"] == 0 and c["estimates"] > 0,
              None if c is None else c["repairs"], "0")
        check(f"{n}: std finite and > 0", c is not None and c["bad_std"] == 0, None if c is None else c["bad_std"],
              "0")
    app = info["app"]
    check("bus drops", app.get("bus_drops") == 0, app.get("bus_drops"), "0")
    check("AHRS samples dropped", app.get("imu_dropped") == 0, app.get("imu_dropped"), "0")
    slope = info["memory"].get("slope_mib_per_h")
    check("app RSS slope, MiB per sim h", slope is not None and slope <= opts.max_rss_mib_per_h, slope,
          f"<= {opts.max_rss_mib_per_h:g}")
    lat = info["latency"]
    if "first" in lat:
        first, last = lat["first"]["p99_ms"], lat["last"]["p99_ms"]
        lim = opts.max_latency_ratio * first + 1.0
        check("latency p99, last window vs first", last <= lim, last, f"<= {lim:.2f} ms")
    else:
        check("latency p99, last window vs first", False, None, "windows measured")
    return out


# --------------------------------------------------------------------------------------------------
# Output
# --------------------------------------------------------------------------------------------------


def _fmt(v: Any, unit: str = "") -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:g}{unit}"
    return f"{v}{unit}"


def _cpu_ms(v: Any) -> str:
    """A step's CPU time as the app read it: only for steps longer than TICK_CPU_READ_S in wall time (None or 0:
    under that threshold)."""
    if v is None:
        return f"under {1e3 * TICK_CPU_READ_S:g} ms"
    return f"{v:g} ms"


def table(info: dict[str, Any]) -> str:
    mem, lat, cov = info["memory"], info["latency"], info.get("covariance", {})
    rows: list[tuple[str, str]] = [
        ("simulated", f"{_fmt(info.get('sim_time_s'))} s ({info['hours']:g} h asked) in {info['wall_s']:g} s wall, "
                      f"x{_fmt(info.get('rtf'))}; stopped by {info['stopped_by']}"),
        ("mission", f"{info['mission']['final_state']} at the end (armed {info['mission']['armed_at_end']}); "
                    f"states seen {', '.join(info['mission']['states_seen'])}"),
        ("answers", f"{_fmt(info.get('answers'))} of {_fmt(info.get('due_samples'))} command periods, "
                    f"timeouts {_fmt(info.get('answer_timeouts'))}"),
    ]
    for name, c in cov.get("strategies", {}).items():
        rows.append((f"covariance {name}", f"{c['estimates']} estimates, Cholesky every "
                     f"{cov.get('spd_check_every')} sample(s): repairs {c['repairs']}, bad std {c['bad_std']}, "
                     f"std {_fmt(_round(c['std_min_m'], 3))}..{_fmt(_round(c['std_max_m'], 3))} m"))
    setup = mem.get("setup_end_s")
    after = (f"the set-up (RUNNING at {setup / 3600.0:.3g} h) + {mem['warmup_s'] / 60.0:.3g} min"
             if setup is not None else f"{mem['warmup_s'] / 60.0:.3g} min (the set-up never ended)")
    rows.append(("app RSS", f"{_fmt(mem.get('start_mib'))} -> {_fmt(mem.get('end_mib'))} MiB from "
                 f"{mem['from_s'] / 3600.0:.3g} h, after {after} (max {_fmt(mem.get('max_mib'))}): growth "
                 f"{_fmt(mem.get('growth_mib'))} MiB over {_fmt(mem.get('span_h'))} h = "
                 f"{_fmt(mem.get('growth_mib_per_h'))} MiB/h; fit slope "
                 f"{_fmt(mem.get('slope_mib_per_h'))} MiB/h ({mem['samples']} samples)"))
    rows.append(("SITL RSS", f"{_fmt(mem.get('sitl_start_mib'))} -> {_fmt(mem.get('sitl_end_mib'))} MiB, slope "
                 f"{_fmt(mem.get('sitl_slope_mib_per_h'))} MiB/h (not checked)"))
    if "first" in lat:
        f, la = lat["first"], lat["last"]
        rows.append(("latency first window", f"{f['from_h']:g}-{f['to_h']:g} h: p50 {f['p50_ms']:g} ms, p99 "
                     f"{f['p99_ms']:g} ms, max {f['max_ms']:g} ms (n {f['n']})"))
        rows.append(("latency last window", f"{la['from_h']:g}-{la['to_h']:g} h: p50 {la['p50_ms']:g} ms, p99 "
                     f"{la['p99_ms']:g} ms, max {la['max_ms']:g} ms (n {la['n']})"))
        rows.append(("latency slope", f"p50 {_fmt(lat.get('p50_slope_ms_per_h'))} ms/h, p99 "
                     f"{_fmt(lat.get('p99_slope_ms_per_h'))} ms/h over {len(lat['windows'])} windows of "
                     f"{lat['window_h']:g} h"))
    whole = info.get("latency_whole_run_ms") or {}
    if whole:
        rows.append(("latency whole run", f"p50 {whole.get('p50')} ms, p99 {whole.get('p99')} ms, max "
                     f"{whole.get('max')} ms (n {whole.get('n')})"))
    app = info["app"]
    rows.append(("app", f"bus drops {_fmt(app.get('bus_drops'))}, AHRS samples dropped {_fmt(app.get('imu_dropped'))},"
                 f" samples {_fmt(app.get('samples'))}, tick max {_fmt(app.get('tick_max_ms'))} ms, CPU "
                 f"{_fmt(app.get('cpu_s'))} s"))
    if app.get("tick_max_at_s") is not None:
        # when the longest step was, and how much of it the command's send took (a wait for a core once the send
        # woke the SITL, on a busy machine), beside the count of steps over the bound
        rows.append(("app longest step", f"{_fmt(app.get('tick_max_ms'))} ms at {_fmt(app.get('tick_max_at_s'))} s "
                     f"({app.get('tick_max_state')}), of which the command's send {_fmt(app.get('tick_max_send_ms'))}"
                     f" ms, CPU {_cpu_ms(app.get('tick_max_cpu_ms'))}; longest send {_fmt(app.get('send_max_ms'))} ms;"
                     f" most CPU in a step {_cpu_ms(app.get('tick_cpu_max_ms') or None)}; steps over "
                     f"{1e3 * TICK_LONG_S:g} ms: {_fmt(app.get('ticks_long'))}"))
    rows.append(("tlog", f"{_fmt(info.get('tlog_mib'))} MiB (scanned in {_fmt(cov.get('scan_s'))} s, "
                 f"{_fmt(cov.get('skipped_bytes'))} bytes skipped)"))
    ne = info.get("nav_error_m")
    if ne:
        rows.append(("nav error (published vs truth)", f"final {ne['final']:g} m at {ne['at_h']:g} h, median "
                     f"{ne['median']:g} m, max {ne['max']:g} m"))
    w = max(len(k) for k, _ in rows)
    lines = [f"\nsoak: {info['hours']:g} h simulated, seed {info['seed']}, strategies {info['strategies']}"]
    lines += [f"  {k:<{w}}  {v}" for k, v in rows]
    lines.append("\nchecks:")
    for c in info["checks"]:
        lines.append(f"  {'ok  ' if c['ok'] else 'FAIL'}  {c['check']}: {_fmt(c['value'])} ({c['limit']})")
    lines.append(f"\n{'PASSED' if info['passed'] else 'FAILED'}")
    return "\n".join(lines)


def _samples_dict(s: Samples) -> dict[str, Any]:
    return {"rss": [{"wall_s": round(w, 2), "sim_s": t, "app_kib": a, "sitl_kib": b} for w, t, a, b in s.rss],
            "latency_lines": [{"sim_s": t, "n": int(a.size), "p50_us": float(np.percentile(a, 50)),
                               "p99_us": float(np.percentile(a, 99))} for t, a in s.latency],
            "nav_error": [{"sim_s": t, "m": round(e, 3)} for t, e in s.nav_err]}


def plot(path: Path, s: Samples, info: dict[str, Any]) -> None:
    # matplotlib only when a figure is drawn: choosing its file backend is a process-wide side effect that an
    # importer of the soak's checks (the tests) must not get
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # (the extra, once its backend is chosen)

    fig, ax = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    r = np.array([x for x in s.rss if math.isfinite(x[2])]).reshape(-1, 4)
    if r.size:
        ax[0].plot(r[:, 1] / 3600.0, r[:, 2] / 1024.0, label="app")
        ax[0].plot(r[:, 1] / 3600.0, r[:, 3] / 1024.0, label="SITL", alpha=0.6)
        if info["memory"].get("setup_end_s") is not None:
            ax[0].axvline(info["memory"]["setup_end_s"] / 3600.0, color="grey", ls="--", label="set-up end")
        ax[0].axvline(info["memory"]["from_s"] / 3600.0, color="grey", ls=":", label="RSS window start")
    ax[0].set_ylabel("RSS, MiB")
    ax[0].legend(loc="best")
    ax[0].set_title(f"soak: {info['hours']:g} h simulated in lockstep, seed {info['seed']} "
                    f"({'passed' if info['passed'] else 'FAILED'})")
    if s.latency:
        t = np.array([x[0] for x in s.latency]) / 3600.0
        ax[1].plot(t, [np.percentile(a, 50) / 1e3 for _, a in s.latency], lw=0.6, label="p50 per progress line")
        ax[1].plot(t, [np.percentile(a, 99) / 1e3 for _, a in s.latency], lw=0.6, label="p99 per progress line")
        for w in info["latency"]["windows"]:
            ax[1].hlines(w["p99_ms"], w["from_h"], w["to_h"], color="k", lw=1.5)
        ax[1].set_yscale("log")
    ax[1].set_ylabel("answer latency, ms")
    ax[1].legend(loc="best", title="black: p99 per window")
    if s.nav_err:
        e = np.array(s.nav_err)
        ax[2].plot(e[:, 0] / 3600.0, e[:, 1], lw=0.6)
    ax[2].set_ylabel("nav error (published), m")
    ax[2].set_xlabel("simulated time, h")
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
