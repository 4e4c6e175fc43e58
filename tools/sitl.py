"""``hrc-auv sitl``: the vehicle in software, flown by the app, as ArduPilot's SITL is by its autopilot.

Two processes, as on the vehicle: the SITL (``python -m sim.sitl``: the NLDM, the environment and the
sensor models behind an MTi and a GPS on pseudo-terminals and an autopilot on UDP) and the app
(``python -m app --profile sitl``, pointed at them; the same code as on the vehicle). This command starts
both, watches the app on a ground-station link of its own (and the truth on the SITL's progress lines),
shows a progress line, ends when the mission completes (plus ``--after-complete-s`` of simulated time, so a
submerged vehicle surfaces and gets its fixes), at ``--duration-s`` of simulated time, or on Ctrl-C, stops
both cleanly (the app first: it neutralises its outputs), and prints the mission's outcome and the
navigation metrics against the truth, the table ``hrc-auv simulate`` prints.

What is flown: ``--scenario S2|S5`` (its plan, loaded by the app as if uploaded, armed and started at once;
the circle manoeuvre first when CID_ENABLE is 1), ``--mission FILE`` (the same with any plan, in S2's sea
by default), or ``--no-mission`` (the vehicle waits disarmed at the surface for a ground station to upload a
mission, arm and start it: QGroundControl or MAVProxy on udp 14550, ``hrc-auv gcs fly``, MAVSDK).
Speeds: ``--speed 1`` real time, ``--speed N`` N times faster, ``--speed max`` lockstep (the SITL waits for
the app's answer to each command period: same seed, same run, whatever the load). The summary says whether
the run is reproducible: a WARNING names what let the wall clock in (an answer timeout taken, a stall of the
SITL, the app's own silence timers firing, a fault window flown at real time) and when.

Progress: on a terminal one line updated in place; in a pipe or a file a line per minute of simulated time
and at each change of the mission's state or item, nothing while nothing changes. The estimate's error is the
app's newest position (its GLOBAL_POSITION_INT, stamped in simulated time) against the truth's track at that
time. With ``--fault`` the summary ends on a table: per fault its window, what the vehicle said and did, and
how soon it had good data again (also ``summary.json``'s ``faults.table``).

Faults: ``--fault KIND@T[+DURATION][:ARG]`` (``sim/faults.py``; the fault table in docs/sitl.md) goes to the SITL;
two kinds are acted on here, when the SITL says they begin: ``gcs-loss`` (this command's own ground-station
link, then an allowed GCS at sysid 255 heartbeating, goes silent both ways for the window) and ``app-kill``
(SIGKILL, then the app started again as a boot would, in ``app-2/``). ``summary.json``'s ``faults`` holds the
SITL's log of them, what was measured here, and what each life of the app said and counted.

Outputs in ``--out``: ``app/`` (the app's run.tlog, config.json, params.toml, app.log), ``sim/`` (the
simulator's truth tlog sim.tlog, truth.csv), and beside them ``truth.csv``, ``nav.csv`` (every strategy's
estimate at the AHRS rate: ``hrc-auv simulate``'s columns), ``track.png``, ``nav.png``, ``summary.json``.
The app's live view is saved beside its tlog, ``app/run.rrd`` (``rerun out/sitl/app/run.rrd``), unless
``--rerun`` says otherwise (spawn, connect[=URL], serve, save=FILE, off); it holds what the app knows, not
the SITL's truth.
"""

from __future__ import annotations

import argparse
import bisect
import collections
import contextlib
import ctypes
import itertools
import json
import math
import os
import random
import selectors
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from tools.cli import ToolError
from tools.runs.jsonable import jsonable

if TYPE_CHECKING:
    from tools.gcs_client import GcsClient

STRATEGIES_ALL = ("mains", "baseline", "ins", "vdnm-open-loop")
DEFAULT_GCS = "udpout:127.0.0.1:14550"
READY_TIMEOUT_S = 120.0  # the SITL compiles the plant on a cold cache
STOP_TIMEOUT_S = 10.0
PROGRESS_PERIOD_S = 1.0  # wall s between updates of the progress line on a terminal
# in a pipe or a file: a progress line per this many simulated seconds (and at a change of the mission's state
# or item), none while nothing changes
PROGRESS_SIM_PERIOD_S = 60.0
TRACK_GAP_MAX_S = 2.0  # simulated s: the widest gap in the truth's track an estimate is interpolated across
TRACK_KEPT = 1800  # the truth's track points kept (one a simulated second: half an hour behind the SITL)
MISSION_SCENARIOS = ("S2", "S5", "a-to-e", "submerged")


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
    from app.viz import add_rerun_argument

    add_rerun_argument(p, default=None, extra="default save=OUT/app/run.rrd (the app's live view, beside its tlog)")
    p.set_defaults(func=run)


# --------------------------------------------------------------------------------------------------
# Processes
# --------------------------------------------------------------------------------------------------


EPHEMERAL_PORTS_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")
FREE_PORT_SPAN = 12_000  # the ports free_udp_port draws from: this many below the kernel's ephemeral range


def _ephemeral_low() -> int:
    """The lowest port the kernel hands out to a bind to port 0 (Linux's default range starts at 32768)."""
    try:
        return int(EPHEMERAL_PORTS_FILE.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1, free now, for a process to bind later. Drawn below the kernel's ephemeral
    range: a port the kernel picked (bind to port 0) and we released goes back into that range, and every
    socket any process opens without a port (each MAVLink udpout, each client) can be given it before the
    process meant to bind it has started; a stolen port fails silently when both bind with SO_REUSEADDR,
    as pymavlink does (seen: a watcher that heard nothing for a whole run). Below the range only an explicit
    bind can take it."""
    hi = _ephemeral_low()
    lo = max(1024, hi - FREE_PORT_SPAN)
    draw = random.SystemRandom()
    for _ in range(100):
        port = draw.randrange(lo, hi)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # that span all taken: the kernel's pick
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Linux: the child gets SIGTERM when this process dies, however it dies (kill -9 included)."""
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def start_process(cmd: list[str], log_path: Path, *, stdout_pipe: bool) -> subprocess.Popen[bytes]:
    """A child in its own session (the terminal's Ctrl-C reaches only this command, which stops the children
    in order), its stderr to ``log_path``."""
    err = open(log_path, "wb")  # noqa: SIM115  (owned by the child's lifetime; closed with it)
    try:
        # stdin a pipe this process holds: a child that watches it (the SITL) ends when this process does
        return subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE if stdout_pipe else err,
                                stderr=err, start_new_session=True, preexec_fn=_die_with_parent)
    finally:
        err.close()


def stop_process(proc: subprocess.Popen[bytes] | None, timeout_s: float = STOP_TIMEOUT_S) -> int | None:
    """SIGINT, then SIGKILL if it does not end in ``timeout_s``; its exit status."""
    if proc is None:
        return None
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


@dataclass
class Progress:
    """What the progress line shows, from the SITL's truth and the app's telemetry."""

    started: bool = False  # the SITL's clock runs (its "start" event)
    t_s: float = 0.0
    rtf: float = math.nan
    truth_ne: tuple[float, float] | None = None
    state: str = "?"
    item: str = "-"
    est_error_m: float = math.nan
    complete_at_s: float | None = None
    events: list[dict[str, Any]] = field(default_factory=list)
    faults: FaultWatch | None = None


class Apps:
    """The app's process and, after an app-kill fault, its next lives: each in its own folder (app, app-2,
    ...), started as the vehicle's boot would start it again: no --mission, no --arm-and-start (the kept
    mission and parameters are loaded, disarmed)."""

    def __init__(self, cmd: list[str], out: Path) -> None:
        self.cmd = cmd
        self.out = out
        self.proc: subprocess.Popen[bytes] | None = None
        self.lives = 0
        self.name = "app"

    @property
    def run_dir(self) -> Path:
        return self.out / self.name

    def start(self) -> str:
        self.lives += 1
        self.name = "app" if self.lives == 1 else f"app-{self.lives}"
        cmd = self.cmd if self.lives == 1 else restart_command(self.cmd, self.run_dir)
        self.proc = start_process(cmd, self.out / f"{self.name}.log", stdout_pipe=False)
        return self.name

    def kill(self) -> None:
        """kill -9: no cleanup of any kind, as a crash or a watchdog reset."""
        if self.proc is not None and self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGKILL)
            self.proc.wait()


def restart_command(cmd: list[str], run_dir: Path) -> list[str]:
    """The app's command as a boot starts it again: without --mission FILE and --arm-and-start, its run folder
    (and live view) in ``run_dir``."""
    out: list[str] = []
    it = iter(cmd)
    for a in it:
        if a == "--mission":
            next(it, None)
        elif a == "--arm-and-start":
            continue
        elif a == "--out":
            next(it, None)
            out += ["--out", str(run_dir)]
        elif a == "--rerun":
            v = next(it, "")
            out += ["--rerun", f"save={run_dir / 'run.rrd'}" if v.startswith("save=") else v]
        else:
            out.append(a)
    return out


@dataclass
class FaultWatch:
    """The faults that live outside the simulator (sim/faults.py: gcs-loss, app-kill), acted on when the SITL
    says they begin, and what is measured about them on the wall clock (their windows are flown at real time)."""

    gcs_cut: bool = False
    entries: list[dict[str, Any]] = field(default_factory=list)
    _gcs: dict[str, Any] | None = None
    _gcs_back: tuple[float, int, float] | None = None  # (wall, heartbeats, position time) at the link's return
    _restart: dict[str, Any] | None = None
    _restart_wall: float = math.nan
    _restart_hb0: int = 0
    _after_up: list[tuple[int, bool]] = field(default_factory=list)  # (thruster PWM, autopilot armed)
    _last_thruster_pwm: int | None = None

    def on_fault(self, obj: dict[str, Any], client: Any, apps: Apps) -> None:
        kind, begin = obj.get("kind"), bool(obj.get("begin"))
        st = client.state
        if kind == "gcs-loss":
            if begin:
                self.gcs_cut = True
                client.send_heartbeat = False
                self._gcs = {"fault": obj.get("fault"), "t_s": obj.get("t_s"), "state_before": st.state_name}
                self.entries.append(self._gcs)
            else:
                self.gcs_cut = False
                client.send_heartbeat = True
                pos_t = st.position.time_boot_s if st.position is not None else math.nan
                self._gcs_back = (time.monotonic(), st.heartbeats, pos_t)
        elif kind == "app-kill" and begin:
            from drivers.tlog import TlogError, read_tlog

            entry: dict[str, Any] = {"fault": obj.get("fault"), "t_s": obj.get("t_s"), "killed": apps.name,
                                     "state_before": st.state_name, "thruster_pwm_before": self._last_thruster_pwm}
            killed_dir = apps.run_dir
            read_at = time.monotonic()
            apps.kill()
            # the simulated time at the kill: the window runs at real time from the event (read here within a
            # poll, 0.1 s, of its emission)
            kill_t = float(obj.get("t_s", math.nan)) + (time.monotonic() - read_at)
            # the log as the kill left it: readable, and how much of the end is missing
            try:
                c = read_tlog(killed_dir / "run.tlog", streams=("imu",))
                last = c.imu[-1].t_s if c.imu else math.nan
                entry.update(tlog_readable=True, tlog_samples=len(c.imu), tlog_last_t_s=last,
                             killed_at_t_s=round(kill_t, 3), tlog_lost_s=round(max(0.0, kill_t - last), 3),
                             tlog_lost_resolution_s=0.1,  # the kill's time is known to a poll of the SITL's events
                             tlog_warnings=c.warnings[:3])
            except (OSError, TlogError) as e:
                entry.update(tlog_readable=False, tlog_error=str(e))
            client.drop_pending()  # the killed life's last words: from here every HEARTBEAT is the new life's
            entry["restarted_as"] = apps.start()
            self._restart, self._restart_wall, self._restart_hb0 = entry, time.monotonic(), st.heartbeats
            self.entries.append(entry)

    def on_client(self, client: Any) -> None:
        st = client.state
        if self._gcs_back is not None and self._gcs is not None:
            wall, hb, pos_t = self._gcs_back
            if "heartbeat_back_after_s" not in self._gcs and st.heartbeats > hb:
                self._gcs["heartbeat_back_after_s"] = round(time.monotonic() - wall, 3)
                self._gcs["state_after"] = st.state_name
            if ("telemetry_back_after_s" not in self._gcs and st.position is not None
                    and st.position.time_boot_s != pos_t):
                self._gcs["telemetry_back_after_s"] = round(time.monotonic() - wall, 3)
            if "heartbeat_back_after_s" in self._gcs and "telemetry_back_after_s" in self._gcs:
                self._gcs_back = None
        r = self._restart
        if r is not None and st.heartbeats > self._restart_hb0:
            if "up_after_s" not in r:
                r["up_after_s"] = round(time.monotonic() - self._restart_wall, 3)
                r["armed_when_up"] = st.armed
                r["state_when_up"] = st.state_name
            if st.mission_total is not None:
                r["mission_items_when_up"] = st.mission_total

    def on_progress(self, obj: dict[str, Any]) -> None:
        self._last_thruster_pwm = int(obj["pwm"]["thruster"])
        r = self._restart
        if r is not None and "up_after_s" in r:
            self._after_up.append((int(obj["pwm"]["thruster"]), bool(obj.get("armed"))))
            pwms = [p for p, _ in self._after_up]
            r["thruster_pwm_after_up"] = [min(pwms), max(pwms)]
            r["autopilot_armed_after_up"] = any(a for _, a in self._after_up)  # the last life's arming, kept
            r["autopilot_armed_at_end"] = self._after_up[-1][1]  # ... until the new life disarms it
            r["progress_lines_after_up"] = len(pwms)


class JsonLines:
    """The SITL's stdout: JSON lines read without blocking."""

    def __init__(self, stream: IO[bytes]) -> None:
        self.stream = stream
        os.set_blocking(stream.fileno(), False)
        self.buf = b""
        self.closed = False

    def read(self) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        try:
            chunk = os.read(self.stream.fileno(), 65536)
        except BlockingIOError:
            return out
        if not chunk:
            self.closed = True
        self.buf += chunk
        *lines, self.buf = self.buf.split(b"\n")
        for ln in lines:
            with contextlib.suppress(ValueError):
                obj = json.loads(ln)
                if isinstance(obj, dict):
                    out.append(obj)
        return out


# --------------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------------


def _scenario_name(args: argparse.Namespace) -> str:
    if args.scenario is not None:
        name = args.scenario
        if name.upper() not in ("S2", "S5") and name not in MISSION_SCENARIOS:
            raise ToolError(f"--scenario {name}: the SITL flies missions (S2, S5, --mission FILE or --no-mission); "
                            "open-loop scenarios (S1, S3, S4) fly in-process: hrc-auv simulate")
        return name
    return "S2"


def build_commands(args: argparse.Namespace, out: Path, links_dir: Path, ap_port: int, mon_port: int,
                   plan: Path | None) -> tuple[list[str], list[str]]:
    py = sys.executable
    sim = [py, "-m", "sim.sitl", "--scenario", _scenario_name(args), "--speed", args.speed,
           "--mti-link", str(links_dir / "mti"), "--gps-link", str(links_dir / "gps"),
           "--autopilot-listen", f"udpin:127.0.0.1:{ap_port}", "--out", str(out / "sim"), "--stop-on-stdin-eof"]
    if plan is not None:
        sim += ["--mission", str(plan)]
    elif args.no_mission:
        sim += ["--no-mission"]
    for opt in ("seed", "current_speed_mps", "current_dir_deg", "sea_state", "duration_s"):
        v = getattr(args, opt)
        if v is not None:
            sim += [f"--{opt.replace('_', '-')}", str(v)]
    for f in getattr(args, "fault", []):
        sim += ["--fault", f]
    if getattr(args, "log_samples", False):
        sim += ["--log-samples"]
    if getattr(args, "answer_timeout_s", None) is not None:
        sim += ["--answer-timeout-s", repr(args.answer_timeout_s)]
    if getattr(args, "progress_interval_s", None) is not None:  # the soak's, to its RSS sampling
        sim += ["--progress-interval-s", repr(args.progress_interval_s)]
    speed = args.speed.strip().lower()
    scale = 1.0 if speed == "max" else float(speed)
    app = [py, "-m", "app", "--profile", "sitl", "--mti", f"serial:{links_dir / 'mti'}:115200",
           "--gps", f"serial:{links_dir / 'gps'}:4800", "--autopilot", f"udpout:127.0.0.1:{ap_port}",
           "--gcs", f"udpout:127.0.0.1:{mon_port}", "--out", str(out / "app"), "--strategies", args.strategies,
           "--param-file", str(out / "params.toml"), "--time-scale", repr(scale)]
    for g in (args.gcs if args.gcs is not None else [DEFAULT_GCS]):
        app += ["--gcs", g]
    for prm in args.param:
        app += ["--param", prm]
    if plan is not None:
        app += ["--mission", str(plan), "--arm-and-start"]
    rerun = getattr(args, "rerun", None)
    app += ["--rerun", str(rerun) if rerun is not None else f"save={out / 'app' / 'run.rrd'}"]
    return sim, app


def _check(args: argparse.Namespace) -> None:
    s = args.speed.strip().lower()
    if s != "max":
        try:
            v = float(s)
        except ValueError:
            raise ToolError(f"--speed {args.speed}: 1, a number N > 0 or max") from None
        if not (v > 0 and math.isfinite(v)):
            raise ToolError(f"--speed {args.speed}: must be > 0")
    if args.duration_s is not None and not args.duration_s > 0:
        raise ToolError(f"--duration-s {args.duration_s}: must be > 0")
    if args.after_complete_s < 0:
        raise ToolError(f"--after-complete-s {args.after_complete_s}: must be >= 0")
    ato = getattr(args, "answer_timeout_s", None)
    if ato is not None and not (0.0 < ato <= 3600.0):
        raise ToolError(f"--answer-timeout-s {ato}: allowed (0, 3600] s")
    from sim.faults import FaultError, parse_faults

    try:
        parse_faults(getattr(args, "fault", []))
    except FaultError as e:
        raise ToolError(str(e)) from None
    bad = [s for s in args.strategies.split(",") if s.strip() not in STRATEGIES_ALL]
    if bad:
        raise ToolError(f"--strategies {args.strategies}: unknown {', '.join(bad)}; known {', '.join(STRATEGIES_ALL)}")


def _plan_file(args: argparse.Namespace, out: Path) -> Path | None:
    """The plan the app flies: --mission as given, a scenario's as a file (S5 re-depthed), none for --no-mission."""
    if args.no_mission:
        return None
    if args.mission is not None:
        p = Path(args.mission)
        if not p.is_file():
            raise ToolError(f"--mission {p}: no such file")
        return p.resolve()
    from app.config import load_config
    from app.mission_files import MissionPlan, write_mission
    from sim.scenarios import get_scenario

    cfg = load_config()
    try:
        sc = get_scenario(_scenario_name(args), cfg)
    except KeyError as e:
        raise ToolError(str(e.args[0])) from None
    plan = out / "mission.plan"
    write_mission(plan, MissionPlan(items=sc.waypoints))
    return plan.resolve()


WAITING_LINE = "waiting for the vehicle (the SITL holds its clock until the app has configured the MTi)"


class ProgressPrinter:
    """The progress line on ``stream``. On a terminal one line, updated in place about once a wall second; in a
    pipe or a file one line per PROGRESS_SIM_PERIOD_S of simulated time and one at each change of the mission's
    state or item, none while nothing changes (waiting for the vehicle: one line)."""

    def __init__(self, stream: IO[str], tty: bool, sim_period_s: float = PROGRESS_SIM_PERIOD_S) -> None:
        self.stream = stream
        self.tty = tty
        self.sim_period_s = sim_period_s
        self._last_wall = -math.inf
        self._next_t_s = 0.0  # a pipe: the next line once the clock passes this
        self._last_key: tuple[str, str] | None = None
        self._waiting_said = False
        self._on_screen = False

    def _write(self, text: str) -> None:
        with contextlib.suppress(BrokenPipeError, ValueError):
            self.stream.write(text)
            self.stream.flush()

    def update(self, p: Progress, now: float) -> None:
        if self.tty:
            if now - self._last_wall < PROGRESS_PERIOD_S:
                return
            self._last_wall = now
            # \r to the line's start, ESC[K clears what a longer line left on the right
            self._write("\r" + (_line(p) if p.started else WAITING_LINE) + "\x1b[K")
            self._on_screen = True
            return
        if not p.started:
            if not self._waiting_said:
                self._waiting_said = True
                self._write(WAITING_LINE + "\n")
            return
        key = (p.state, p.item)
        if p.t_s >= self._next_t_s or key != self._last_key:
            self._last_key = key
            self._next_t_s = (math.floor(p.t_s / self.sim_period_s) + 1.0) * self.sim_period_s
            self._write(_line(p) + "\n")

    def close(self) -> None:
        """A terminal's line is left as it stands, the cursor on the next line."""
        if self.tty and self._on_screen:
            self._on_screen = False
            self._write("\n")


def _line(p: Progress) -> str:
    err = f"{p.est_error_m:6.1f} m" if math.isfinite(p.est_error_m) else "     - "
    rtf = f"x{p.rtf:5.1f}" if math.isfinite(p.rtf) else "x  -  "
    return f"t={p.t_s:8.1f} s {rtf} real time  {p.state:<10} item {p.item:<7} estimate vs truth {err}"


def run(args: argparse.Namespace) -> int:
    _check(args)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ToolError(f"--out {out}: exists and is not a folder")
    for sub in ("app", "sim"):
        if (out / sub).exists():
            shutil.rmtree(out / sub)
    out.mkdir(parents=True, exist_ok=True)
    plan = _plan_file(args, out)
    links_dir = Path(tempfile.mkdtemp(prefix="hrc-auv-sitl-"))
    ap_port, mon_port = free_udp_port(), free_udp_port()
    sim_cmd, app_cmd = build_commands(args, out, links_dir, ap_port, mon_port, plan)
    (out / "sim").mkdir(exist_ok=True)
    # the watcher's socket is bound now, before the processes start: a port found free and bound only after
    # the SITL's start-up could be taken meanwhile by another process (pymavlink binds with SO_REUSEADDR, so
    # nothing fails: the watcher then hears nothing; seen with two test workers)
    client = _watcher(args, mon_port)
    sitl = None
    apps = Apps(app_cmd, out)
    prog = Progress()
    stopped_by = "end"
    tty = sys.stderr.isatty() and not args.json
    try:
        sitl = start_process(sim_cmd, out / "sim.log", stdout_pipe=True)
        assert sitl.stdout is not None
        lines = JsonLines(sitl.stdout)
        ready = _wait_for(lines, sitl, "ready", READY_TIMEOUT_S, out / "sim.log")
        apps.start()
        if not args.json:
            print(f"SITL ready (MTi {ready.get('mti')}, GPS {ready.get('gps')}, autopilot {ready.get('autopilot')}); "
                  f"app started; ground stations: {', '.join(args.gcs or [DEFAULT_GCS])}", file=sys.stderr)
        stopped_by = _watch(args, lines, sitl, apps, client, prog, tty)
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
        info.update(_results(args, out, plan))
    except (OSError, ValueError) as e:
        info["error"] = f"no results: {e}"
    if args.fault:
        info["faults"] = _fault_results(out, prog)
    (out / "summary.json").write_text(json.dumps(jsonable(info, drop_private=True), indent=2) + "\n")
    if args.json:
        print(json.dumps(jsonable(info, drop_private=True)))
    else:
        _print(info)
    failed = stopped_by in ("app exited", "sim exited") or "error" in info
    return 1 if failed else 0


def _wait_for(lines: JsonLines, proc: subprocess.Popen[bytes], event: str, timeout_s: float,
              log_path: Path) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    sel = selectors.DefaultSelector()
    sel.register(lines.stream, selectors.EVENT_READ)
    try:
        while time.monotonic() < deadline:
            sel.select(0.2)
            for obj in lines.read():
                if obj.get("event") == event:
                    return obj
            if proc.poll() is not None or lines.closed:
                tail = log_path.read_text(errors="replace")[-2000:] if log_path.exists() else ""
                raise ToolError(f"the SITL exited (status {proc.poll()}) before it was ready:\n{tail}")
    finally:
        sel.close()
    raise ToolError(f"the SITL was not ready within {timeout_s:g} s (see {log_path})")


def _watcher(args: argparse.Namespace, mon_port: int) -> GcsClient:
    """The watcher's link to the app's ground-station port. With a gcs-loss fault the watcher is the ground
    station whose link is cut: an allowed sysid (255, as QGroundControl), heartbeating; otherwise a silent
    observer (250, not allowed to command)."""
    from tools.gcs_client import GcsClient

    gcs_faults = any(f.startswith("gcs-loss@") for f in args.fault)
    return GcsClient(f"udpin:127.0.0.1:{mon_port}", source_system=255 if gcs_faults else 250)


def _watch(args: argparse.Namespace, lines: JsonLines, sitl: subprocess.Popen[bytes],
           apps: Apps, client: GcsClient, prog: Progress, tty: bool) -> str:
    from app.config import load_config
    from tools.gcs_client import GcsError

    origin = _origin(load_config())
    seen_flying = False
    # the truth comes as a track, a point each simulated second, on the SITL's progress lines (about one a wall
    # second); the estimate with the ground station's telemetry (a few a wall second, so in lockstep tens of
    # simulated seconds apart): the error is the newest estimate's against the truth at its time
    track: collections.deque[tuple[float, float, float]] = collections.deque(maxlen=TRACK_KEPT)
    estimates: collections.deque[tuple[float, float, float]] = collections.deque(maxlen=400)
    faults = prog.faults = FaultWatch()
    printer = ProgressPrinter(sys.stderr, tty) if not args.json else None
    with client, contextlib.ExitStack() as stack:
        if printer is not None:
            stack.callback(printer.close)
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
            if prog.complete_at_s is not None and prog.t_s >= prog.complete_at_s + args.after_complete_s:
                return "mission complete"
            if apps.proc is not None and apps.proc.poll() is not None:
                return "app exited"
            if sitl.poll() is not None:
                time.sleep(0.05)
                if any(o.get("event") == "end" for o in lines.read()):
                    return "duration"
                return "sim exited"
            if printer is not None:
                printer.update(prog, time.monotonic())


def _fault_results(out: Path, prog: Progress) -> dict[str, Any]:
    """What each fault did, from both sides: the SITL's log of them (and its twins' counters), what the
    watcher measured (gcs-loss, app-kill), and what the app said (its failsafes and link events) and counted."""
    from app.runlog import mission_outcome
    from drivers.tlog import TlogError, read_tlog

    res: dict[str, Any] = {"watch": prog.faults.entries if prog.faults is not None else []}
    sim_summary = out / "sim" / "summary.json"
    if sim_summary.exists():
        s = json.loads(sim_summary.read_text())
        res["sim"] = s.get("faults", [])
        res["twins"] = {"mti": {k: s.get("mti", {}).get(k) for k in ("corrupted_frames", "corrupted_bytes",
                                                                      "samples_unplugged", "power_ups", "plugs")},
                        "gps": {k: s.get("gps", {}).get(k) for k in ("epochs_silenced", "corrupted_epochs",
                                                                      "corrupted_bytes")},
                        "autopilot": {"dropped_link_down": s.get("autopilot", {}).get("dropped_link_down")},
                        "answer_timeouts": s.get("answer_timeouts")}
    lives: list[tuple[str, Any]] = []  # (life, its log's contents)
    for d in sorted(out.glob("app*/")):
        app: dict[str, Any] = {}
        with contextlib.suppress(OSError, TlogError):
            c = read_tlog(d / "run.tlog", streams=("imu", "gps", "texts"))
            outcome = mission_outcome(c.texts)
            app["events"] = outcome.events
            lives.append((d.name, c))
            app["transitions"] = outcome.transitions
        if (d / "summary.json").exists():
            a = json.loads((d / "summary.json").read_text())
            app["counters"] = {k: a.get(k) for k in ("mti", "gps", "ahrs_failsafes", "autopilot_failsafes",
                                                     "state", "imu_dropped")}
        res[d.name] = app
    res["table"] = fault_table(res.get("sim", []), res["watch"], res, lives)
    return res


# after a fault's end, what the vehicle says and does this long (simulated s) is still put down to it
FAULT_AFTERMATH_S = 10.0
# what the app says is stamped with its newest sample's time, which stands still while the MTi is away: a text
# stamped this much (simulated s) before a fault's start can be the fault's
FAULT_STAMP_SLACK_S = 0.5
# the words that tie what the app says to a fault of each kind (its texts name the device or link)
FAULT_WORDS: dict[str, tuple[str, ...]] = {
    "mti-unplug": ("AHRS", "MTi"), "mti-reboot": ("AHRS", "MTi"), "mti-garbage": ("AHRS", "MTi"),
    "clock-jump": ("AHRS", "MTi", "clock", "timeline"), "gps-loss": ("GPS",), "gps-garbage": ("GPS",),
    "autopilot-link-loss": ("autopilot",), "gcs-loss": ("gcs", "ground"), "app-kill": (),
}


def fault_table(sim: list[dict[str, Any]], watch: list[dict[str, Any]], res: dict[str, Any],
                lives: list[tuple[str, Any]]) -> list[dict[str, Any]]:
    """One row per fault injected: what, when (simulated s), what the vehicle said (its STATUSTEXT warnings and
    link events) and did (its state's transitions) from the fault's start to FAULT_AFTERMATH_S after its end,
    and how long after the end it had good data again (the first AHRS sample or valid fix it logged, the
    outputs neutral, the ground station's heartbeat back, the app up again)."""
    from app.runlog import mission_outcome

    begins = [e for e in sim if e.get("begin")]
    ends = {e["fault"]: e for e in sim if not e.get("begin")}
    watched = {str(e.get("fault")): e for e in watch}
    said: list[tuple[float, str, str]] = []  # (t_s, life, text)
    did: list[tuple[float, str, str]] = []
    for life, c in lives:
        o = mission_outcome(c.texts)
        said += [(float(e["t_s"]), life, str(e["text"])) for e in o.events]
        did += [(float(t["t_s"]), life, f"{t['from']} -> {t['to']}: {t['reason']}") for t in o.transitions]
    rows = []
    for b in begins:
        text, kind, t0 = str(b["fault"]), str(b["kind"]), float(b["t_s"])
        end = ends.get(text)
        t1 = float(end["t_s"]) if end is not None else None
        until = (t1 if t1 is not None else math.inf) + FAULT_AFTERMATH_S

        words = FAULT_WORDS.get(kind, ())

        def within(items: list[tuple[float, str, str]], lo: float = t0 - FAULT_STAMP_SLACK_S, hi: float = until,
                   words: tuple[str, ...] = words, kind: str = kind) -> list[str]:
            # an app-kill's are the new life's words; the others' those naming their device or link
            return [f"t={t:.1f} {'' if life == 'app' else life + ': '}{x}" for t, life, x in sorted(items)
                    if lo <= t <= hi and (life != "app" if kind == "app-kill" else
                                          not words or any(w.lower() in x.lower() for w in words))]

        row: dict[str, Any] = {"fault": text, "kind": kind, "begin_t_s": t0, "end_t_s": t1,
                               "said": within(said), "did": within(did, words=())}
        row["recovered"] = _recovery(kind, b, end, watched.get(text), res, lives, t1)
        rows.append(row)
    return rows


def _first_after(ts: list[float], t: float) -> float | None:
    i = bisect.bisect_right(ts, t)
    return ts[i] if i < len(ts) else None


def _recovery(kind: str, begin: dict[str, Any], end: dict[str, Any] | None, watched: dict[str, Any] | None,
              res: dict[str, Any], lives: list[tuple[str, Any]], t_end: float | None) -> str:
    """How long after the fault's end the vehicle had good data again, in words, from what was measured."""
    c = lives[0][1] if lives else None
    if kind in ("mti-unplug", "mti-reboot"):
        at = t_end if kind == "mti-unplug" else float(begin["t_s"])
        if at is None:
            return "never (for good)"
        m = (end if kind == "mti-unplug" else begin) or {}
        first = _first_after([s.t_s for s in c.imu], at) if c is not None else None
        parts = []
        if "app_reconfigured_after_s" in m:
            parts.append(f"MTi configured again {m['app_reconfigured_after_s']:.2f} s (wall) after")
        if first is not None:
            parts.append(f"first AHRS sample {first - at:.2f} s after")
        return "; ".join(parts) or "no AHRS sample since"
    if kind == "gps-loss":
        if t_end is None:
            return "never (for good)"
        first = _first_after([f.t_s for f in c.gps if f.valid], t_end) if c is not None else None
        return f"first valid fix {first - t_end:.2f} s after the end" if first is not None else "no valid fix since"
    if kind == "autopilot-link-loss":
        n = begin.get("thruster_neutral_after_s")
        txt = f"thruster at trim {n:.2f} s after the cut" if n is not None else "thruster never at trim"
        return txt + ("" if t_end is not None else "; link cut for good")
    if kind == "gcs-loss" and watched is not None:
        hb = watched.get("heartbeat_back_after_s")
        return f"heartbeat back {hb:.2f} s (wall) after the end" if hb is not None else "heartbeat not back"
    if kind == "app-kill" and watched is not None:
        up = watched.get("up_after_s")
        return (f"{watched.get('restarted_as')} up {up:.2f} s (wall) after the kill, {watched.get('state_when_up')}"
                if up is not None else "not up again")
    if kind in ("mti-garbage", "gps-garbage"):
        tw = res.get("twins", {}).get("mti" if kind == "mti-garbage" else "gps", {})
        n = tw.get("corrupted_frames" if kind == "mti-garbage" else "corrupted_epochs")
        return f"no outage: {n} corrupted {'frames' if kind == 'mti-garbage' else 'epochs'}, skipped"
    if kind == "clock-jump":
        tl = ((res.get("app") or {}).get("counters") or {}).get("mti", {}) or {}
        t = tl.get("timeline") or {}
        return f"timeline mended (jumps {t.get('jumps')}, wraps {t.get('wraps')}, backward {t.get('backward_jumps')})"
    return "-"


def error_on_track(track: collections.deque[tuple[float, float, float]],
                   estimates: collections.deque[tuple[float, float, float]]) -> float | None:
    """The newest estimate's horizontal error against the truth's track interpolated at its time (None: the
    track does not reach it yet, or has a gap wider than TRACK_GAP_MAX_S there)."""
    if not track or not estimates:
        return None
    times = [p[0] for p in track]
    for te, ne, ee in reversed(estimates):
        i = bisect.bisect_left(times, te)
        if i < len(times) and times[i] == te:
            return math.hypot(ne - track[i][1], ee - track[i][2])
        if 0 < i < len(times):
            (t0, n0, e0), (t1, n1, e1) = track[i - 1], track[i]
            if t1 - t0 > TRACK_GAP_MAX_S:
                return None
            w = (te - t0) / (t1 - t0)
            return math.hypot(ne - (n0 + w * (n1 - n0)), ee - (e0 + w * (e1 - e0)))
        if i == 0:  # older than the track kept: so is every estimate before it
            return None
    return None


def faults_text(table: list[dict[str, Any]]) -> str:
    """The fault table for a terminal: per fault its window, then what the vehicle said and did, and how it
    recovered."""
    lines = []
    for r in table:
        end = ("for good" if r["end_t_s"] is None else "(at once)" if r["end_t_s"] == r["begin_t_s"]
               else f"until t={r['end_t_s']:.1f} s")
        lines.append(f"  {r['fault']}: t={r['begin_t_s']:.1f} s {end}")
        for label, items in (("said", r["said"]), ("did", r["did"])):
            shown = items[:6] + ([f"... {len(items) - 6} more"] if len(items) > 6 else [])
            lines.append(f"    {label:<9} " + ("nothing" if not shown else shown[0]))
            lines += [f"    {'':<9} {x}" for x in shown[1:]]
        lines.append(f"    {'recovered':<9} {r['recovered']}")
    return "\n".join(lines)


def _error_at_truth(truth_due: list[tuple[float, float, float]],
                    estimates: collections.deque[tuple[float, float, float]]) -> float | None:
    """The estimate's error at the newest truth point the estimates have passed (interpolated between the two
    estimates around it); the points used are dropped from ``truth_due``."""
    err = None
    while truth_due and estimates and estimates[-1][0] >= truth_due[0][0]:
        t, tn, te = truth_due.pop(0)
        for (t0, n0, e0), (t1, n1, e1) in itertools.pairwise(estimates):
            if t0 <= t <= t1 and t1 - t0 <= 5.0:
                w = (t - t0) / (t1 - t0) if t1 > t0 else 0.0
                err = math.hypot(n0 + w * (n1 - n0) - tn, e0 + w * (e1 - e0) - te)
                break
    return err


# --------------------------------------------------------------------------------------------------
# Results: the app's estimates against the SITL's truth
# --------------------------------------------------------------------------------------------------


def _results(args: argparse.Namespace, out: Path, plan: Path | None) -> dict[str, Any]:
    from app.config import load_config
    from drivers.tlog import read_tlog
    from sim.harness import RunResult
    from sim.scenarios import get_scenario
    from sim.world import TRUTH_COLUMNS
    from tools.runs.files import NAV_COLUMNS, write_nav_csv
    from tools.runs.simulate import write_nav_png, write_track_png

    truth_path = out / "sim" / "truth.csv"
    truth = np.loadtxt(truth_path, delimiter=",", skiprows=1, ndmin=2)
    if truth.shape[1] != len(TRUTH_COLUMNS) or truth.shape[0] == 0:
        raise ValueError(f"{truth_path}: no truth rows")
    shutil.copyfile(truth_path, out / "truth.csv")
    contents = read_tlog(out / "app" / "run.tlog", streams=("nav", "gps", "texts"))
    nav = contents.nav_by_strategy()
    cfg = load_config()
    dt = cfg.sim.dt_s
    sc = get_scenario(_scenario_name(args), cfg)
    sc = sc.with_overrides(current_speed_mps=args.current_speed_mps, current_dir_deg=args.current_dir_deg)
    info: dict[str, Any] = {"scenario": sc.name if plan is None or args.scenario else f"mission:{plan.name}",
                            "seed": args.seed, "speed": args.speed, "app_warnings": contents.warnings[:5]}
    sim_summary = out / "sim" / "summary.json"
    if sim_summary.exists():
        s = json.loads(sim_summary.read_text())
        info["sim"] = {k: s.get(k) for k in ("sim_time_s", "wall_time_s", "rtf", "answers_received",
                                             "answer_timeouts", "answer_pending_at_stop", "due_samples", "steps",
                                             "seed", "answer_timeout_s", "answer_timeout_t_s", "stalls",
                                             "reproducible", "not_reproducible_because") if k in s}
        if s.get("speed") == "max" and not getattr(args, "fault", []):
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
    res = RunResult(scenario=sc, seed=args.seed or cfg.sim.seed, dt_s=dt, truth=rows,
                    origin=contents.origin or _origin(cfg), gps=[f for f in contents.gps if f.valid],
                    nav={name: [m[int(k)] for k in k_truth[common]] for name, m in per.items()})
    write_nav_csv(out / "nav.csv", res, 1.0 / dt)
    assert NAV_COLUMNS  # nav.csv has simulate's columns
    if not args.no_plot:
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


def _origin(cfg: Any) -> Any:
    from drivers.vocab.geo import Origin

    g = cfg.sensors.gps
    return Origin(g.origin_lat_deg, g.origin_lon_deg)


def _mission_outcome(contents: Any) -> dict[str, Any]:
    """Items and transitions as the app logged them (its STATUSTEXT lines: app.runlog)."""
    from app.runlog import mission_outcome

    d = mission_outcome(contents.texts).to_dict()
    return {k: d[k] for k in ("final_state", "items", "transitions", "current_ids")}



def _print(info: dict[str, Any]) -> None:
    from app.nav.metrics import metrics_table

    print(f"\nSITL run ({info.get('stopped_by')}): {info.get('scenario', '?')}, seed {info.get('seed')}, "
          f"speed {info.get('speed')}")
    sim = info.get("sim") or {}
    if sim:
        print(f"  simulated {sim.get('sim_time_s')} s in {sim.get('wall_time_s')} s wall (x{sim.get('rtf')}); "
              f"answers {sim.get('answers_received')} of {sim.get('due_samples')} command periods, "
              f"timeouts {sim.get('answer_timeouts')}")
        if sim.get("reproducible") is False:
            for why in sim.get("not_reproducible_because") or []:
                print(f"  WARNING: not reproducible: {why}")
        elif sim.get("reproducible"):
            print("  reproducible: no wall-clock timeout or stall reached the run (same seed, same run)")
    m = info.get("mission") or {}
    print(f"\nmission ({m.get('final_state')}):")
    for it in m.get("items", []):
        closest = "-" if it["closest_m"] is None else f"{it['closest_m']:.1f} m"
        print(f"  item {it['seq']:>2} {it['outcome']:<9} t = {it['t_s']:>8.1f} s  closest {closest}")
    if info.get("_metrics"):
        print("\nnavigation against truth:")
        print(metrics_table(info["_metrics"]))
    table = (info.get("faults") or {}).get("table")
    if table:
        print("\nfaults:")
        print(faults_text(table))
    if "error" in info:
        print(f"\n{info['error']}")
    out = info.get("out")
    print(f"\noutputs: {out}/ (app/run.tlog: the app's log; sim/sim.tlog: the truth; truth.csv, nav.csv, "
          "track.png, nav.png, summary.json)")
    rrd = Path(str(out)) / "app" / "run.rrd"
    if rrd.exists():
        print(f"live view: rerun {rrd}")
