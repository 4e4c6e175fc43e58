"""The vehicle in software: the harness's world behind byte-exact twins of the MTi, the GPS and the autopilot.

The companion app runs against it unchanged.

``python -m sim.sitl [--scenario NAME] [--mission FILE | --no-mission] --speed 1|N|max ...`` builds the
``sim.world.World`` of one scenario and seed, at rest at the scenario's start (thruster off, no way on, at
the surface: a vehicle waiting for its mission; the app flies any mission, never this process), and puts
behind it an Xsens MTi on a pseudo-terminal (``sim.mti_emulator``), an NMEA GPS on another
(``sim.gps_emulator``; silent below the fix depth, as the sensor model says) and an ArduPilot-style
autopilot on UDP (``sim.autopilot_emulator``) whose clock is the simulated clock (RC_OVERRIDE_TIME runs in
simulated seconds at any speed) and whose PWM outputs, through the config's PWM maps, drive the plant.

One step k per AHRS period (``sim.dt_s``), in this order (the app's determinism relies on it):

    ws = world.sense()
    the GPS fix (if any) to the GPS pty, the depth (if any) as the autopilot's SCALED_PRESSURE
    the AHRS sample to the MTi pty (lockstep: held, and written with the period's others at its last sample)
    lockstep, at the last sample of a command period (``drivers.autopilot.command_period_index``):
        wait for the app's one answer to that sample (one RC_CHANNELS_OVERRIDE, or three DO_SET_SERVO),
        and take the autopilot's outputs as that answer left them, for the period
    world.set_command(the emulator's outputs now), world.record(row) when a truth row is due, world.advance()

Speeds. ``--speed max`` is lockstep: the clock advances past a command period's last sample only once the
app has answered it, so nothing waits on a timer and nothing is dropped, and a seed gives the same track
whatever the machine's load. The emulators' readers (the app's messages, the MTi handshake) run while the
SITL waits there, so what the app sends takes effect at a command-period boundary; a wall-clock safety net
(``--answer-timeout-s``, in lockstep minutes by default: longer than any stall of a live app) counts a missing
answer and goes on (the override timeout then neutralises the outputs, in simulated time). Such a timeout, a
stall of the SITL itself longer than the app's MTi silence timer, or a clock started without the app lets
the wall clock into the run: the summary's ``reproducible`` is then false and ``not_reproducible_because``
says which, when. In lockstep a command period's AHRS samples go to the pty in one write at its last sample
(``LOCKSTEP_ONE_WRITE``; the held frames go out first whenever a GPS fix or a depth is sent, so each link
carries the samples in step order): the app wakes once a period, not at each sample (docs/notes.md, The
SITL). ``--speed N`` paces
simulated time N times faster than the wall clock, on a schedule from the start (no drift), and waits for
nothing: the plant takes whatever PWM the emulator has.
Before the first step the SITL waits (``--start-timeout-s``) for the app to configure the MTi and to be
heard on the autopilot link, so the first samples reach it.

Faults (``--fault KIND@T[+DURATION][:ARG]``, ``sim/faults.py``): at the step of a fault's start or end the
twins are told (the MTi's cable pulled or put back, a power cycle, line noise, its clock moved; the GPS silent
or noisy; the autopilot's link cut), each is said on stdout (``{"event": "fault", ...}``, for ``hrc-auv sitl``,
which acts on gcs-loss and app-kill itself) and logged with what was measured about it (how long the app took
to have the MTi measuring again, how long until the thruster's output fell to trim) in the summary's
``faults``. A paced kind's window is flown at real time, in lockstep too (``sim/faults.py``).

Outputs in ``--out``: ``truth.csv`` (``drivers.vocab.truth_columns.TRUTH_COLUMNS``, repr-exact, the format of
``tools.runs.files.write_truth_csv``), ``sim.tlog`` (``drivers.tlog.TlogWriter``: SIM_STATE truth at the truth
rate, every sensor sample sent, and the plant command applied, as ACTUATOR_CONTROL_TARGET with the autopilot's
servo outputs as SERVO_OUTPUT_RAW, whenever it changes: it holds until the next, and the PWM gives it back
exactly) and ``summary.json``. Both streams are flushed about once a wall second, so a kill leaves them readable.
With ``--capture``, ``capture/`` too: what a boat's logger would have recorded (``sim/capture.py``: the MTi's
bytes and the GPS's NMEA as written to the ptys, a ground station's tlog and a DataFlash log of the autopilot),
on clocks the seed offsets (the summary's ``capture.clocks``; the GPS's UTC moved by the MTi's).
In lockstep the writing is queued and done while the SITL waits for the app's answers (it would otherwise
be idle there), in the order queued; whatever is left goes out at each flush.

Stdout is the interface for a parent process: one JSON object per line, flushed each,

    {"event": "ready", "mti": PATH, "gps": PATH, "autopilot": URI, "out": DIR, "pid": N}
    {"event": "start", "t_s": 0.0, "speed": "max"|N, "duration_s": S|null, "app_configured_mti": bool,
     "app_heard": bool, "waited_s": S}
    {"event": "progress", "t_s", "north_m", "east_m", "down_m", "heading_rad", "ground_speed_mps" (the truth),
     "speed" (as asked), "rtf" (simulated over wall seconds since the start), "answers", "answer_timeouts",
     "armed", "overrides" (RC_CHANNELS_OVERRIDEs taken), "pwm": {"thruster", "rudder", "stern_plane"},
     "answer_latency_us" (each answer's latency since the last progress line, us),
     "track" (the truth since the last progress line: [t_s, north_m, east_m] each simulated second)}
    {"event": "end", ...the summary}

about once a wall second for progress. It ends at ``--duration-s`` of simulated time, on SIGINT or SIGTERM
(at once: ptys closed, symlinks removed, outputs flushed, exit 0) or, with ``--stop-on-stdin-eof``, when
its stdin closes (a parent that dies takes the SITL with it). Exit 2: a refused option or a device that
cannot be set up.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import json
import math
import os
import signal
import socket
import sys
import tempfile
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass
from dataclasses import replace as dc_replace
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav2

import drivers  # noqa: F401  (sets MAVLINK20 before pymavlink's mavutil is imported)
from app.config import Config, ConfigError, load_config
from app.mission import MissionError
from drivers.autopilot import actuator_pwms, command_period_index
from drivers.mavlink_link import LinkError
from drivers.tlog import TlogWriter
from drivers.tlog import warm_up as warm_up_tlog
from drivers.uri import UriError, UriKind, parse_uri
from drivers.vocab.messages import ActuatorCommand
from drivers.vocab.truth_columns import TRUTH_COLUMNS, truth_csv_line
from sim.autopilot_emulator import AutopilotEmulator
from sim.capture import CAPTURE_DIR, CaptureClocks, CaptureWriter
from sim.faults import (
    KINDS,
    SAMPLE_TIME_WRAP_S,
    Fault,
    FaultError,
    FaultEvent,
    FaultPlan,
    kinds_table,
    parse_faults,
)
from sim.gps_emulator import GpsEmulator
from sim.mti_emulator import EmulatorState, MtiEmulator
from sim.scenarios import SCENARIOS, Scenario, get_scenario, plan_scenario, run_option_error
from sim.world import World

MAX_DURATION_S = 7 * 24 * 3600.0
MAX_SPEED = 1000.0
DEFAULT_LINK_DIR = Path(tempfile.gettempdir())
MTI_WAIT_POLL_S = 0.005  # while holding the clock for the MTi to measure again (lockstep)
GPS_POLL_S = 0.0002  # lockstep: between looks at whether the app has read a GPS epoch (reads take ~0.05 ms)
GPS_FIRST_LOOK_S = 0.5  # lockstep: the wait at the first epoch, the app's port not yet seen read: long enough
# for a loaded machine (the first epoch's order is a run's like any other's), under the app's 1 s MTi silence
# timer (an app without a GPS pays it once)
GPS_LOOK_S = 0.04  # lockstep: the wait for an app seen to stop reading the GPS port (its port closed)
GPS_READ_WAIT_S = 3.0  # lockstep: longest wait for an app that reads the port to read an epoch (a read takes well
# under 1 ms; 3 s outlasts the determinism test's 2.5 s SIGSTOP). Not the answer timeout: an app whose GPS port
# closed meanwhile (its driver reopening a port silent for its wall-clock stale timeout) reads nothing, and a
# longer wait would starve its AHRS too (a 6.5 s stall was seen); one such wait marks the app not reading
# --answer-timeout-s when not given, wall s. Lockstep: the wait is what makes a seed give one run, so it
# outlasts any stall of a live app: the numba compile of a cold cache (READY_TIMEOUT_S in tools/harness/sitl.py allows
# 120 s for the SITL's), a machine loaded many times over, a debugger's pause; only a dead or hung app should
# meet it. Paced: a real autopilot does not wait for its companion, 2 s only bounds the end's drain.
LOCKSTEP_ANSWER_TIMEOUT_S = 300.0
PACED_ANSWER_TIMEOUT_S = 2.0
# --start-timeout-s when not given, wall s: lockstep as long as an answer (a clock started without the app
# loses the first samples, a different run); paced a minute, the app's usual start-up with margin
LOCKSTEP_START_TIMEOUT_S = LOCKSTEP_ANSWER_TIMEOUT_S
PACED_START_TIMEOUT_S = 60.0
# after a timeout has been taken the run is no longer reproducible, and the app may be gone: later waits are
# the paced length, so a dead app does not hold every command period for the long one
AFTER_TIMEOUT_ANSWER_S = PACED_ANSWER_TIMEOUT_S
DRAIN_TIMEOUT_S = 2.0  # at the end: wall s to let the app read the samples left in the MTi pty
MAX_LISTED = 50  # sim times of timeouts and stalls listed in the summary (the counts are whole)
# lockstep: log writes queued for the answer waits; past this many (a fast app leaves no time) they are done
# at once (a few ms)
LOG_BACKLOG_MAX = 2000
START_POLL_S = 0.02
# lockstep: a command period's AHRS samples written to the pty together, at its last sample
LOCKSTEP_ONE_WRITE = True
# the truth's track on each progress line: one (t, north, east) per this many simulated s, so a watcher can
# hold an estimate of any time against the truth however fast the clock runs (a line per wall second is
# tens of simulated seconds apart in lockstep)
TRACK_PERIOD_S = 1.0
# the one default scenario whose environment --mission and --no-mission fly in (S2: the paper's mission)
DEFAULT_SCENARIO = "S2"


class SitlError(Exception):
    """A refused option or a device that cannot be set up: the message says which and why (exit 2)."""


# --------------------------------------------------------------------------------------------------
# Options
# --------------------------------------------------------------------------------------------------


def parse_speed(text: str) -> float | None:
    """``max`` (lockstep: None) or a pace factor in (0, MAX_SPEED]."""
    if text.strip().lower() == "max":
        return None
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: 'max' or a number of times real time") from None
    if not (0.0 < v <= MAX_SPEED) or not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text}: allowed (0, {MAX_SPEED:g}] times real time, or 'max'")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sim.sitl", description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="fault kinds (--fault KIND@T[+DURATION][:ARG]):\n" + kinds_table())
    what = p.add_argument_group("what to fly")
    what.add_argument("--scenario", default=None,
                      help="environment, start and (S2, S5) mission: " + ", ".join(sorted(SCENARIOS))
                      + f" (default {DEFAULT_SCENARIO}); open-loop ones only with --mission or --no-mission")
    plan = what.add_mutually_exclusive_group()
    plan.add_argument("--mission", type=Path, default=None, metavar="FILE",
                      help="a QGC .plan / WPL file the app flies: the SITL starts the vehicle at its home (else "
                      "its first item), heading down the first leg, in the scenario's environment")
    plan.add_argument("--no-mission", action="store_true",
                      help="the vehicle waits at the scenario's start for a ground station (runs until stopped "
                      "unless --duration-s)")
    what.add_argument("--seed", type=int, default=None, help="seed of the run's one generator (default: sim.seed)")
    what.add_argument("--current-speed-mps", type=float, default=None, help="mean current speed, m/s")
    what.add_argument("--current-dir-deg", type=float, default=None, help="current direction (flowing to), deg")
    what.add_argument("--sea-state", type=int, default=None, help="Douglas sea state 0-4")
    what.add_argument("--duration-s", type=float, default=None,
                      help="simulated seconds to run (default: the scenario's or mission's; --no-mission: none)")
    run = p.add_argument_group("how")
    run.add_argument("--speed", type=parse_speed, default=None, metavar="1|N|max",
                     help="N: paced N times real time; max: lockstep with the app (default max)")
    run.add_argument("--answer-timeout-s", type=float, default=None,
                     help="lockstep: wall seconds to wait for the app's answer before going on; one taken makes "
                     f"the run not reproducible (default {LOCKSTEP_ANSWER_TIMEOUT_S:g})")
    run.add_argument("--start-timeout-s", type=float, default=None,
                     help="wall seconds to wait for the app to configure the MTi before starting the clock "
                     f"anyway (default: lockstep {LOCKSTEP_START_TIMEOUT_S:g}, paced {PACED_START_TIMEOUT_S:g})")
    run.add_argument("--stop-on-stdin-eof", action="store_true",
                     help="end when stdin closes (a parent process that dies takes the SITL with it)")
    run.add_argument("--progress-interval-s", type=float, default=1.0,
                     help="wall seconds between progress lines and output flushes, (0.05, 1] (default %(default)s)")
    dev = p.add_argument_group("devices")
    dev.add_argument("--mti-link", type=Path, default=DEFAULT_LINK_DIR / "hrc-auv-mti",
                     help="symlink to the MTi pty the app opens (default %(default)s)")
    dev.add_argument("--gps-link", type=Path, default=DEFAULT_LINK_DIR / "hrc-auv-gps",
                     help="symlink to the GPS pty the app opens (default %(default)s)")
    dev.add_argument("--autopilot-listen", default=None, metavar="udpin:HOST:PORT",
                     help="the autopilot emulator's endpoint (default: links.autopilot_uri's udpout address, "
                     "as udpin)")
    dev.add_argument("--autopilot-param", action="append", default=[], metavar="NAME=VALUE",
                     help="start the autopilot emulator with an ArduPilot parameter set otherwise (repeatable; "
                     "SYSID_MYGCS, RC_OVERRIDE_TIME, SERVOn_FUNCTION/_MIN/_TRIM/_MAX), e.g. SERVO3_FUNCTION=0: "
                     "a misconfigured autopilot for hrc-auv doctor")
    out = p.add_argument_group("config and outputs")
    out.add_argument("--config", default=None, help="vehicle TOML (default config/hrc_auv.toml)")
    out.add_argument("--profile", action="append", default=[], help="config profile to layer (repeatable)")
    out.add_argument("--truth-rate-hz", type=float, default=100.0,
                     help="rows per simulated second in truth.csv (default %(default)s: every AHRS sample, so the "
                     "estimates are compared with the truth at each)")
    out.add_argument("--sim-state-rate-hz", type=float, default=10.0,
                     help="SIM_STATE truth records per simulated second in sim.tlog (default %(default)s)")
    out.add_argument("--log-samples", action="store_true",
                     help="also log every sensor sample sent in sim.tlog (the app's own tlog has them all)")
    out.add_argument("--out", type=Path, default=Path("out/sitl"), help="output folder (default %(default)s)")
    out.add_argument("--capture", action="store_true",
                     help="also write what a boat's logger would have recorded in OUT/capture/ (sim/capture.py): "
                     "the MTi's bytes, the GPS's NMEA, a ground station's tlog and a DataFlash log of the autopilot, "
                     "on clocks offset by the seed (said in the summary), for hrc-auv import")
    flt = p.add_argument_group("faults (sim/faults.py; simulated seconds; repeatable)")
    flt.add_argument("--fault", action="append", default=[], metavar="KIND@T[+DURATION][:ARG]",
                     help="inject a fault, e.g. mti-unplug@60+5, mti-garbage@30+60:0.001, clock-jump@90; kinds: "
                     + ", ".join(KINDS))
    return p


@dataclass(frozen=True)
class SitlOptions:
    scenario: str | None
    mission: Path | None
    no_mission: bool
    seed: int | None
    current_speed_mps: float | None
    current_dir_deg: float | None
    sea_state: int | None
    duration_s: float | None
    speed: float | None  # None: lockstep
    answer_timeout_s: float | None  # None: the speed's default (LOCKSTEP_/PACED_ANSWER_TIMEOUT_S)
    start_timeout_s: float | None  # None: the speed's default (LOCKSTEP_/PACED_START_TIMEOUT_S)
    stop_on_stdin_eof: bool
    progress_interval_s: float
    mti_link: Path
    gps_link: Path
    autopilot_listen: str | None
    config: str | None
    profiles: tuple[str, ...]
    truth_rate_hz: float
    out: Path
    sim_state_rate_hz: float = 10.0
    log_samples: bool = False
    faults: tuple[Fault, ...] = ()
    autopilot_params: tuple[tuple[str, float], ...] = ()  # --autopilot-param, in order
    capture: bool = False  # --capture: the recordings of a logger on the boat (sim/capture.py)

    @classmethod
    def from_args(cls, a: argparse.Namespace) -> SitlOptions:
        return cls(scenario=a.scenario, mission=a.mission, no_mission=a.no_mission, seed=a.seed,
                   current_speed_mps=a.current_speed_mps, current_dir_deg=a.current_dir_deg, sea_state=a.sea_state,
                   duration_s=a.duration_s, speed=a.speed, answer_timeout_s=a.answer_timeout_s,
                   start_timeout_s=a.start_timeout_s, stop_on_stdin_eof=a.stop_on_stdin_eof,
                   progress_interval_s=a.progress_interval_s, mti_link=a.mti_link, gps_link=a.gps_link,
                   autopilot_listen=a.autopilot_listen, config=a.config, profiles=tuple(a.profile),
                   truth_rate_hz=a.truth_rate_hz, out=a.out, sim_state_rate_hz=a.sim_state_rate_hz,
                   log_samples=a.log_samples, faults=parse_faults(a.fault),
                   autopilot_params=parse_autopilot_params(a.autopilot_param), capture=a.capture)

    @classmethod
    def parse(cls, argv: list[str]) -> SitlOptions:
        return cls.from_args(build_parser().parse_args(argv))

    @property
    def speed_label(self) -> str | float:
        return "max" if self.speed is None else self.speed

    @property
    def answer_wait_s(self) -> float:
        """Wall seconds to wait for an answer (``--answer-timeout-s`` or the speed's default)."""
        if self.answer_timeout_s is not None:
            return self.answer_timeout_s
        return LOCKSTEP_ANSWER_TIMEOUT_S if self.speed is None else PACED_ANSWER_TIMEOUT_S

    @property
    def start_wait_s(self) -> float:
        """Wall seconds to wait for the app before the clock starts (``--start-timeout-s`` or the default)."""
        if self.start_timeout_s is not None:
            return self.start_timeout_s
        return LOCKSTEP_START_TIMEOUT_S if self.speed is None else PACED_START_TIMEOUT_S


def parse_autopilot_params(items: list[str]) -> tuple[tuple[str, float], ...]:
    """``--autopilot-param NAME=VALUE`` items; SitlError naming the bad one (the emulator checks the name)."""
    out = []
    for item in items:
        name, sep, text = item.partition("=")
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not sep or not name.strip() or not math.isfinite(value):
            raise SitlError(f"--autopilot-param {item!r}: give NAME=VALUE with a finite number, e.g. "
                            "SERVO3_FUNCTION=53")
        out.append((name.strip().upper(), value))
    return tuple(out)


def check_options(o: SitlOptions, cfg: Config) -> None:
    """Refuse what the config's bounds or common sense refuse, naming the option and the range."""
    why = run_option_error(cfg, seed=o.seed, duration_s=o.duration_s, current_speed_mps=o.current_speed_mps,
                           current_dir_deg=o.current_dir_deg, max_duration_s=MAX_DURATION_S)
    if why is not None:
        raise SitlError(why)
    if o.sea_state is not None and not (0 <= o.sea_state <= 4):
        raise SitlError(f"--sea-state {o.sea_state}: allowed 0-4 (environment.waves.sea_state)")
    if o.answer_timeout_s is not None and not (0.0 < o.answer_timeout_s <= 3600.0):
        raise SitlError(f"--answer-timeout-s {o.answer_timeout_s}: allowed (0, 3600] s")
    if o.start_timeout_s is not None and not (0.0 <= o.start_timeout_s <= 3600.0):
        raise SitlError(f"--start-timeout-s {o.start_timeout_s}: allowed [0, 3600] s")
    if not (0.05 <= o.progress_interval_s <= 1.0):
        raise SitlError(f"--progress-interval-s {o.progress_interval_s}: allowed [0.05, 1] s")
    rate_max = 1.0 / cfg.sim.dt_s
    for opt, v in (("--truth-rate-hz", o.truth_rate_hz), ("--sim-state-rate-hz", o.sim_state_rate_hz)):
        if not (0.1 <= v <= rate_max):
            raise SitlError(f"{opt} {v}: allowed [0.1, {rate_max:g}] Hz")
    for opt, path in (("--mti-link", o.mti_link), ("--gps-link", o.gps_link)):
        # the emulators replace a stale symlink (a killed run's); anything else at the path is not theirs
        if path.is_symlink() and path.exists():
            raise SitlError(f"{opt} {path}: a symlink to a live pty ({os.readlink(path)}): is another SITL "
                            "running? Stop it, or remove the link")
        if path.exists() and not path.is_symlink():
            raise SitlError(f"{opt} {path}: exists and is not a symlink; give a free path")
        if not path.parent.is_dir():
            raise SitlError(f"{opt} {path}: no such folder {path.parent}")
    if o.mti_link.absolute() == o.gps_link.absolute():
        raise SitlError(f"--mti-link and --gps-link are the same path {o.mti_link}")
    if o.out.exists() and not o.out.is_dir():
        raise SitlError(f"--out {o.out}: exists and is not a folder")


def autopilot_listen_uri(o: SitlOptions, cfg: Config) -> str:
    """``--autopilot-listen``, or the udpin mirror of the app's ``links.autopilot_uri``."""
    text = o.autopilot_listen
    if text is None:
        app = parse_uri(cfg.links.autopilot_uri)
        if app.kind is not UriKind.UDPOUT:
            raise SitlError(f"give --autopilot-listen: links.autopilot_uri {cfg.links.autopilot_uri} is not a "
                            "udpout address the SITL could listen on (use --profile sitl)")
        text = f"udpin:{app.host}:{app.port}"
    try:
        parse_uri(text)
    except UriError as e:
        raise SitlError(f"--autopilot-listen {text}: {e}") from None
    return text


def mission_start(base: Scenario, path: Path, cfg: Config) -> Scenario:
    """``base``'s environment with the plan's start (``sim.scenarios.plan_scenario``: the rule of
    ``hrc-auv simulate --mission``, so both fly the same run). The waypoints are the app's to fly."""
    try:
        return plan_scenario(base, path, cfg)
    except (MissionError, OSError) as e:
        raise SitlError(f"--mission {path}: {e}") from None


def sitl_scenario(o: SitlOptions, cfg: Config) -> tuple[Scenario, float | None]:
    """The scenario the world is built from, and the simulated seconds to run (None: until stopped)."""
    try:
        sc = get_scenario(o.scenario or DEFAULT_SCENARIO, cfg)
    except KeyError as e:
        raise SitlError(str(e.args[0])) from None
    if o.mission is not None:
        sc = mission_start(sc, o.mission, cfg)
    elif o.no_mission:
        sc = dc_replace(sc, name=f"{sc.name} (no mission)", waypoints=(), schedule=None)
    elif sc.schedule is not None or not sc.waypoints:
        raise SitlError(f"scenario {sc.name} is an open-loop schedule, not a mission the app could fly; use S2, "
                        "S5 or --mission FILE, or --no-mission for its environment and start")
    sc = sc.with_overrides(current_speed_mps=o.current_speed_mps, current_dir_deg=o.current_dir_deg)
    if o.sea_state is not None:
        sc = dc_replace(sc, sea_state=o.sea_state)
    duration = o.duration_s if o.duration_s is not None else (None if o.no_mission else sc.duration_s)
    return sc, duration


def build_world(o: SitlOptions, cfg: Config) -> tuple[World, float | None]:
    """The SITL's world for these options (the parity test builds the same one in-process)."""
    sc, duration = sitl_scenario(o, cfg)
    try:
        return World(cfg, sc, seed=o.seed, at_rest=True), duration
    except ConfigError as e:
        raise SitlError(str(e)) from None


def warm_up(world: World) -> None:
    """Load the world's compiled functions (numba, from its cache: about 0.6 s on the first call) with one
    step of a throwaway twin, so the first paced steps are on time; the run's own generator is not touched. The
    tlog writer's packing kernel too (``drivers.tlog.warm_up``): compiled on a cold cache at the first log
    write, it stalled the clock for seconds."""
    twin = World(world.cfg, world.scenario, seed=world.seed, at_rest=True)
    twin.sense()
    twin.record(np.empty(len(TRUTH_COLUMNS)))
    twin.advance()
    warm_up_tlog()


# --------------------------------------------------------------------------------------------------
# Outputs
# --------------------------------------------------------------------------------------------------


class TruthCsv:
    """truth.csv as ``tools.runs.files.write_truth_csv`` writes it, streamed: lines are gathered and written
    whole at each flush, so a kill leaves a file that ends on a complete row."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._lines: list[str] = [",".join(TRUTH_COLUMNS) + "\n"]
        self.rows = 0

    def add(self, row: np.ndarray) -> None:
        self._lines.append(truth_csv_line(row))
        self.rows += 1

    def flush(self) -> None:
        if self._fd < 0 or not self._lines:
            return
        data = memoryview("".join(self._lines).encode())
        self._lines.clear()
        while data:
            n = os.write(self._fd, data)
            data = data[n:]

    def close(self) -> None:
        if self._fd >= 0:
            try:
                self.flush()
            finally:
                os.close(self._fd)
                self._fd = -1


def emit(obj: dict[str, Any]) -> None:
    """One JSON line on stdout, flushed: the interface for a parent process. A parent that stopped reading
    does not stop the run."""
    with contextlib.suppress(BrokenPipeError, ValueError):
        sys.stdout.write(json.dumps(obj) + "\n")
        sys.stdout.flush()


def warn(text: str) -> None:
    with contextlib.suppress(BrokenPipeError, ValueError):
        print(f"sitl: {text}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------------
# The process
# --------------------------------------------------------------------------------------------------


@dataclass
class Profile:
    """Wall seconds the step loop spent, by part (``hrc-auv bench sitl`` reads them from the summary)."""

    sense_s: float = 0.0  # environment, truth and sensor models (world.sense)
    gps_s: float = 0.0  # NMEA formatting and the GPS pty write
    depth_s: float = 0.0  # SCALED_PRESSURE packing and its UDP send
    mti_s: float = 0.0  # MTData2 (encode + pty write, split in the MTi emulator's counters)
    wait_s: float = 0.0  # lockstep: waiting for the app's answers; paced: sleeping to the schedule
    plant_s: float = 0.0  # PWM outputs to plant inputs, world.record, world.advance (the NLDM step)
    log_s: float = 0.0  # sim.tlog and truth.csv (in lockstep mostly written while waiting for the app)


class Sitl:
    """One SITL run: ``await Sitl(options, cfg).run()`` returns the summary."""

    def __init__(self, o: SitlOptions, cfg: Config) -> None:
        check_options(o, cfg)
        self.o = o
        self.listen_uri = autopilot_listen_uri(o, cfg)
        self.world, self.duration_s = build_world(o, cfg)
        warm_up(self.world)
        self.cfg = self.world.cfg
        ap_cfg = self.cfg.links.autopilot
        self.command_rate_hz = ap_cfg.command_rate_hz
        # one answer is one RC_CHANNELS_OVERRIDE, or one DO_SET_SERVO per actuator (as the driver sends them)
        self.messages_per_answer = 1 if ap_cfg.command_mode == "rc_override" else len(
            actuator_pwms(ActuatorCommand(t_s=0.0, thruster_rpm=0.0, rudder_rad=0.0, stern_plane_rad=0.0), ap_cfg))
        self.dt_s = self.world.dt_s
        self.n_steps = None if self.duration_s is None else round(self.duration_s / self.dt_s)
        self.truth_every = max(1, round(1.0 / (o.truth_rate_hz * self.dt_s)))
        self.sim_state_every = max(1, round(1.0 / (o.sim_state_rate_hz * self.dt_s)))
        self._due_sent: list[tuple[float, int]] = []  # (wall time written, the actuator message that answers)
        self._due_reported = 0  # how many of _due_sent the progress lines have reported the latency of
        self._t_s = 0.0  # the simulated clock: the time of the step being made
        self.mti = MtiEmulator(o.mti_link, source_rate_hz=self.cfg.sensors.ahrs.rate_hz)
        self.gps = GpsEmulator(o.gps_link)
        try:
            self.autopilot = AutopilotEmulator(ap_cfg, self.listen_uri, clock=self._sim_clock,
                                               pressure_on_telemetry=False, params=dict(o.autopilot_params))
        except LinkError as e:
            raise SitlError(f"--autopilot-listen {self.listen_uri}: {e}") from None
        except ValueError as e:  # a parameter the emulator does not serve
            raise SitlError(f"--autopilot-param: {e}") from None
        self.autopilot.actuator_times = []  # the answers' latency, in the summary
        # --capture: the logger's recordings (sim/capture.py); the MTi switched on at a UTC the seed picks, so
        # the GPS's UTC is moved by that much (the app places fixes by its own estimate of the UTC's offset)
        self.capture_clocks = (CaptureClocks.from_seed(self.world.seed, self.cfg.sensors.gps.utc_start_s,
                                                       self.gps.day) if o.capture else None)
        self.capture: CaptureWriter | None = None
        self.faults = FaultPlan(o.faults, self.dt_s)
        self.fault_log: list[dict[str, Any]] = []  # what was injected when, and what was measured about it
        self._pacing = False
        self._mti_return: tuple[float, int, dict[str, Any]] | None = None  # (wall, GoToMeasurement count, log entry)
        self._ap_cut: tuple[float, dict[str, Any]] | None = None  # (simulated start, log entry): neutral yet?
        self.profile = Profile()
        self.steps = 0
        self.due_samples = 0
        self.answer_timeouts = 0
        self.answer_timeout_t_s: list[float] = []  # the simulated times of the first MAX_LISTED of them
        self.unanswerable_t_s: list[float] = []  # likewise for the unanswerable samples
        # lockstep: spans of wall time the SITL itself did not write samples (not waiting for the app: the
        # machine or the SITL stalled) longer than the app's shortest silence timer (links.mti.stale_timeout_s):
        # the app may have taken the silence for a lost MTi, and the run may differ; (simulated s, wall s)
        self.stall_limit_s = self.cfg.links.mti.stale_timeout_s
        self.stalls = 0
        self.stall_list: list[tuple[float, float]] = []
        self.max_gap_s = 0.0  # the longest such span, lockstep
        self.samples_not_sent = 0  # AHRS samples the MTi emulator did not stream (not measuring, pty full)
        self._gps_read_by_app: bool | None = None  # lockstep: whether the app drains the GPS pty (_gps_taken)
        self.unanswerable = 0  # lockstep: due samples that could not go out within the timeout (not answered)
        self.corrupted_due = 0  # lockstep: due samples whose frame was corrupted (a fault): not waited for
        # lockstep: the actuator message count that answers the sample being waited for (0: none waited for);
        # at the end, a stop (the mission complete, Ctrl-C) may have cut that wait before the answer came
        self._answer_target = 0
        self.answered = 0  # lockstep: due samples whose answer came within the timeout
        self.stop_reason = ""
        self.started = False
        self.app_configured_mti = False
        self.app_heard = False
        self.start_wait_s = 0.0
        self.wall_start = math.nan
        self.wall_end = math.nan
        self.cpu_start = self.cpu_end = 0.0
        self.max_lag_s = 0.0
        self._task: asyncio.Task[Any] | None = None
        self._csv: TruthCsv | None = None
        self._tlog: TlogWriter | None = None
        self._last_sample: Any = None  # the last step's WorldSample (its truth built when a report needs it)
        self.track_every = max(1, round(TRACK_PERIOD_S / self.dt_s))
        self._track: list[list[float]] = []  # the truth's track since the last progress line
        # (write function, its arguments) in the order of the writes, done while waiting (lockstep)
        self._backlog: deque[tuple[Callable[..., None], tuple[Any, ...]]] = deque()

    def _sim_clock(self) -> float:
        return self._t_s

    # -- stopping ----------------------------------------------------------------------------------
    def request_stop(self, reason: str) -> None:
        """Stop at once (signal, stdin EOF): the run task is cancelled wherever it waits and cleans up."""
        if self.stop_reason:
            return
        self.stop_reason = reason
        if self._task is not None and not self._task.done():
            self._task.cancel()

    def _watch_stdin(self, loop: asyncio.AbstractEventLoop) -> None:
        fd = sys.stdin.fileno() if sys.stdin is not None else -1

        def readable() -> None:
            try:
                data = os.read(fd, 4096)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                data = b""
            if not data:
                loop.remove_reader(fd)
                self.request_stop("stdin EOF")

        try:
            loop.add_reader(fd, readable)
        except (OSError, ValueError) as e:  # a regular file or /dev/null cannot be watched
            warn(f"--stop-on-stdin-eof: stdin cannot be watched ({e}); ignored")

    # -- the run -----------------------------------------------------------------------------------
    async def run(self) -> dict[str, Any]:
        loop = asyncio.get_running_loop()
        self._task = asyncio.current_task()
        for sig, name in ((signal.SIGINT, "SIGINT"), (signal.SIGTERM, "SIGTERM")):
            loop.add_signal_handler(sig, self.request_stop, name)
        if self.o.stop_on_stdin_eof:
            self._watch_stdin(loop)
        try:
            await self._open()
            await self._wait_for_app()
            await self._steps()
            self.stop_reason = self.stop_reason or "duration"
        except asyncio.CancelledError:
            if not self.stop_reason:  # cancelled from outside (not our signal): let it through after cleanup
                raise
            task = asyncio.current_task()
            if task is not None:
                task.uncancel()
        except BaseException as e:
            self.stop_reason = f"error: {type(e).__name__}: {e}"
            raise
        finally:
            self._mark_end()
            await self._close()
            summary = self.summary()
            self._write_summary(summary)
            emit({"event": "end", **summary})
            # only now: a second Ctrl-C during the cleanup is ignored rather than cutting it short
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)
        return summary

    def _check_port_free(self) -> None:
        """pymavlink binds udpin with SO_REUSEADDR, so a second SITL on a port would share it silently: a
        plain bind, which the first one's socket refuses, finds out first."""
        u = parse_uri(self.listen_uri)
        if u.kind is not UriKind.UDPIN:
            return
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind((u.host, u.port))
            except OSError as e:
                raise SitlError(f"--autopilot-listen {self.listen_uri}: {e.strerror or e}: is another SITL (or "
                                "autopilot) listening there?") from None

    async def _open(self) -> None:
        o = self.o
        self._check_port_free()
        o.out.mkdir(parents=True, exist_ok=True)
        self._csv = TruthCsv(o.out / "truth.csv")
        self._tlog = TlogWriter(o.out / "sim.tlog", origin=self.world.origin)
        if self.capture_clocks is not None:
            try:
                self.capture = CaptureWriter(o.out / CAPTURE_DIR, self.capture_clocks,
                                             self.cfg.links.autopilot.emulator.sysid)
            except OSError as e:
                raise SitlError(f"--capture {o.out / CAPTURE_DIR}: {e}") from None
            self.mti.tee = self.capture.mti_bytes  # from the WakeUp at power-up on
            self.gps.tee = self.capture.gps_bytes
        try:
            await self.autopilot.start()  # first: a port in use then fails before any pty is made
            await self.mti.start()
            self.gps.open()
        except LinkError as e:
            raise SitlError(f"--autopilot-listen {self.listen_uri}: {e}") from None
        except OSError as e:
            raise SitlError(f"cannot set up the serial twins: {e}") from None
        emit({"event": "ready", "mti": str(o.mti_link), "gps": str(o.gps_link), "autopilot": self.listen_uri,
              "out": str(o.out), "pid": os.getpid()})

    async def _close(self) -> None:
        # each step on its own: one failing must not leave a pty, a symlink or a socket behind
        with contextlib.suppress(Exception):
            self.mti.close()
        with contextlib.suppress(Exception):
            self.gps.close()
        with contextlib.suppress(Exception):
            await self.autopilot.stop()
        with contextlib.suppress(Exception):
            self._write_backlog()
        if self._csv is not None:
            with contextlib.suppress(Exception):
                self._csv.close()
        if self._tlog is not None:
            with contextlib.suppress(Exception):
                self._tlog.close()
        if self.capture is not None:
            with contextlib.suppress(Exception):
                self.capture.close()

    async def _wait_for_app(self) -> None:
        """Hold the clock until the app has configured the MTi (GoToMeasurement) and been heard on the
        autopilot link (a udpin endpoint can send SCALED_PRESSURE only then), or the start timeout passes."""
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        deadline = t0 + self.o.start_wait_s
        gcs = self.cfg.links.autopilot.gcs_sysid
        while True:
            self.app_configured_mti = (self.mti.state is EmulatorState.MEASUREMENT
                                       and self.mti.stats.measurement_requests > 0)
            self.app_heard = self.autopilot.link.last_heard(gcs) is not None
            if (self.app_configured_mti and self.app_heard) or loop.time() >= deadline:
                break
            await asyncio.sleep(START_POLL_S)
        self.start_wait_s = loop.time() - t0
        if not (self.app_configured_mti and self.app_heard):
            missing = [w for w, ok in (("configured the MTi", self.app_configured_mti),
                                       (f"been heard on {self.listen_uri}", self.app_heard)) if not ok]
            warn(f"the app has not {' nor '.join(missing)} within {self.o.start_wait_s:g} s; starting the "
                 "clock anyway")
        # everything set up so far (numba, pymavlink, the config) is long-lived: out of the collector's sight, so
        # a full collection in the run is short (the first one otherwise took ~90 ms, a late paced sample)
        gc.freeze()
        self.started = True
        self.cpu_start = time.process_time()
        self.wall_start = time.monotonic()
        emit({"event": "start", "t_s": 0.0, "speed": self.o.speed_label, "duration_s": self.duration_s,
              "app_configured_mti": self.app_configured_mti, "app_heard": self.app_heard,
              "waited_s": round(self.start_wait_s, 3)})

    async def _steps(self) -> None:
        world, mti, gps, ap = self.world, self.mti, self.gps, self.autopilot
        csv, tlog = self._csv, self._tlog
        assert csv is not None and tlog is not None
        prof = self.profile
        pc = time.perf_counter
        mono = time.monotonic
        dt, n_steps, rate, every = self.dt_s, self.n_steps, self.command_rate_hz, self.truth_every
        state_every, log_samples = self.sim_state_every, self.o.log_samples
        lockstep = self.o.speed is None
        backlog = self._backlog
        put = backlog.append
        wall_per_step = 0.0 if lockstep else dt / self.o.speed
        interval = self.o.progress_interval_s
        row = np.empty(len(TRUTH_COLUMNS))
        wall0 = self.wall_start
        next_tick = wall0 + interval
        prev_period: int | None = None
        last_ours: tuple[int, int, int] | None = None
        held: tuple[int, ...] | None = None  # lockstep: the outputs at the app's last answer
        ap_cfg = self.cfg.links.autopilot
        ch_thr, ch_rud, ch_stern = ap_cfg.thruster.channel, ap_cfg.rudder.channel, ap_cfg.stern_plane.channel
        rpm = rudder = stern = 0.0
        pwm: tuple[int, ...] = ()
        k = 0
        base_lockstep = lockstep
        next_fault_k = self.faults.next_k
        pace_wall0, pace_k0 = 0.0, 0
        self._hold_samples(lockstep)
        free_from = wall0  # lockstep: when the SITL last stopped waiting for the app (or ended a step)
        stall_limit = self.stall_limit_s
        track_every = self.track_every
        cap = self.capture
        utc_shift = self.capture_clocks.mti_zero_after_s if self.capture_clocks is not None else 0.0
        emu_cfg = ap_cfg.emulator

        def every_of(rate_hz: float) -> int:
            return max(1, round(1.0 / (rate_hz * dt)))

        servo_every, att_every = every_of(emu_cfg.telemetry_rate_hz), every_of(emu_cfg.attitude_rate_hz)
        df_every, df_gps_every = every_of(emu_cfg.dataflash_rate_hz), every_of(emu_cfg.gps_rate_hz)
        fix_depth_m = self.cfg.sensors.gps.max_fix_depth_m
        origin = world.origin
        while n_steps is None or k < n_steps:
            t = k * dt
            if k >= next_fault_k:
                self._t_s = t
                self._apply_faults(self.faults.events_at(k))
                next_fault_k = self.faults.next_k
                pacing = self.faults.paced(k)
                if pacing != self._pacing:
                    # a paced window (sim/faults.py) is flown at real time, reading the outputs as they are
                    self._pacing = pacing
                    held = None
                    lockstep = base_lockstep and not pacing
                    self._hold_samples(lockstep)
                    if pacing:
                        pace_wall0, pace_k0 = mono(), k
                    elif not base_lockstep:  # back on the run's own schedule, from here
                        wall0 = mono() - k * wall_per_step
            if self._mti_return is not None:
                self._check_mti_return()
            if self._ap_cut is not None and last_ours is not None:
                self._check_neutral(t, last_ours[0])
            if not lockstep:
                a = pc()
                lag = mono() - ((pace_wall0 + (k - pace_k0) * dt) if self._pacing else (wall0 + k * wall_per_step))
                if lag < 0.0:
                    await asyncio.sleep(-lag)
                else:
                    self.max_lag_s = max(self.max_lag_s, lag)
                    await asyncio.sleep(0)  # behind the schedule: still let the readers run
                prof.wait_s += pc() - a
            self._t_s = t
            a = pc()
            ws = world.sense()
            b = pc()
            prof.sense_s += b - a
            period = command_period_index(t, rate, dt)
            due = period != prev_period
            prev_period = period
            if mti.hold and (ws.gps is not None or ws.depth is not None):
                # the held samples go out first: each line carries the samples in the order they were made
                self.samples_not_sent += mti.flush()
            if ws.gps is not None:
                fix = ws.gps
                if utc_shift:  # --capture: the MTi's zero at the seed's UTC (sim/capture.py)
                    fix = dc_replace(fix, utc_time_s=(fix.utc_time_s + utc_shift) % 86400.0)
                gps.send(fix)
                if lockstep:
                    await self._gps_taken()
                    free_from = mono()  # the wait was the app's time (a start-up, a stop), not a stall of ours
                if log_samples:
                    put((tlog.write_gps, (fix,)))
                c = pc()
                prof.gps_s += c - b
                b = c
            if ws.depth is not None:
                ap.send_scaled_pressure(ws.depth.depth_m)
                if log_samples:
                    put((tlog.write_depth, (ws.depth,)))
                c = pc()
                prof.depth_s += c - b
                b = c
            sent = mti.send_sample(ws.imu)
            if due and mti.hold:
                # the period's samples in one write, the one that asks for the answer last
                lost = mti.flush()
                if sent and lost:
                    sent = False
                    self.samples_not_sent += lost - 1  # this one is counted below
            if log_samples:
                put((tlog.write_imu, (ws.imu,)))
            truth_row = k % every == 0
            if k % state_every == 0:
                put((tlog.write_truth, (ws.truth,)))
            c = pc()
            prof.mti_s += c - b
            if due:
                self.due_samples += 1
                if sent:  # when the sample that asks for an answer left, and which message will answer it
                    self._due_sent.append((mono(), ap.actuator_messages + self.messages_per_answer))
                if lockstep:
                    logged = prof.log_s
                    sent, answered = await self._answer(ws.imu, sent)
                    free_from = mono()  # the wait was the app's time, not a stall of ours
                    if answered is not None:
                        held = answered
                    prof.wait_s += (pc() - c) - (prof.log_s - logged)  # the log written meanwhile is log_s's
            if not sent:
                self.samples_not_sent += 1
            a = pc()
            # lockstep: the outputs as the app's last answer left them, held over the period (what it sent after
            # the answer, an arm command, takes effect at the next answer: the same sample in every run);
            # paced, or when the app stops answering: the outputs now (the override timeout runs on them).
            # Only the plant's three outputs are read (a sixth of reading all 16); the command holds until
            # they change.
            if held is not None and lockstep:
                ours = (held[ch_thr - 1], held[ch_rud - 1], held[ch_stern - 1])
            else:
                ours = (ap.output_pwm(ch_thr, t), ap.output_pwm(ch_rud, t), ap.output_pwm(ch_stern, t))
            changed = ours != last_ours
            if changed:
                last_ours = ours
                pwm = held if held is not None and lockstep else ap.pwm_outputs(t)
                rpm, rudder, stern = ap.plant_inputs(pwm=pwm)
                world.set_command(rudder, stern, rpm)
            if changed:
                put((tlog.write_command, (ActuatorCommand(t_s=t, thruster_rpm=rpm, rudder_rad=rudder,
                                                          stern_plane_rad=stern, thruster_on=rpm != 0.0),)))
                # the outputs themselves as well, from which a replay recovers the commands exactly
                # (ACTUATOR_CONTROL_TARGET carries float32)
                put((tlog.write_message, (t, mav2.MAVLink_servo_output_raw_message(
                    int(t * 1e6) & 0xFFFFFFFF, 0, *pwm[:16]))))
            if cap is not None:
                # the autopilot's side as a ground station and its own log record it: the outputs in force
                # for this step, the attitude (its AHRS: the truth's) at its stream rates
                if k % servo_every == 0:
                    put((cap.servo, (t, pwm)))
                if k % df_every == 0:
                    put((cap.dataflash_outputs, (t, pwm)))
                if k % att_every == 0 or k % df_every == 0 or k % df_gps_every == 0:
                    tr = ws.truth
                    # the hull's yaw as any AHRS aboard sees it: the waves' part too (sim/sensors.py), without
                    # the MTi's compass deviation and noise
                    yaw = tr.heading_rad + tr.wave_heading_rad
                    if k % att_every == 0:
                        rates = tuple(float(x) for x in tr.gyro_frd_radps)
                        put((cap.attitude, (t, tr.roll_rad, tr.pitch_rad, yaw, rates)))
                    if k % df_every == 0:
                        put((cap.dataflash_attitude, (t, tr.roll_rad, tr.pitch_rad, yaw)))
                    if k % df_gps_every == 0:
                        lat, lon = origin.to_geodetic(tr.north_m, tr.east_m)
                        vn, ve = float(tr.vel_ned_mps[0]), float(tr.vel_ned_mps[1])
                        put((cap.dataflash_gps, (t, lat, lon, origin.alt_m - tr.down_m, math.hypot(vn, ve),
                                                 math.degrees(math.atan2(ve, vn)), tr.down_m < fix_depth_m)))
            if truth_row:
                world.record(row)
                put((csv.add, (row.copy(),)))
            world.advance()
            prof.plant_s += pc() - a
            if not lockstep or len(backlog) > LOG_BACKLOG_MAX:
                self._write_backlog()
            k += 1
            self.steps = k
            self._last_sample = ws
            if k % track_every == 0:
                tr = ws.truth
                self._track.append([round(tr.t_s, 3), round(tr.north_m, 3), round(tr.east_m, 3)])
            now = mono()
            if lockstep and (now - free_from > self.max_gap_s or now - free_from > stall_limit):
                self._gap(t, now - free_from, stall_limit)
            free_from = now
            if now >= next_tick:
                next_tick = now + interval
                self._tick(now)
        self._t_s = k * dt
        self.samples_not_sent += mti.flush()
        self._write_backlog()
        self._mark_end()
        if self.app_configured_mti:  # someone reads the pty
            await self._drain_mti()

    def _hold_samples(self, lockstep: bool) -> None:
        """Lockstep: the AHRS samples of a command period go to the pty in one write at its last sample (the app
        wakes once a period, not at every sample; LOCKSTEP_ONE_WRITE); paced: each at its step."""
        hold = lockstep and LOCKSTEP_ONE_WRITE
        if not hold:
            self.samples_not_sent += self.mti.flush()
        self.mti.hold = hold

    def _gap(self, t: float, gap_s: float, limit_s: float) -> None:
        """Lockstep: a span in which the SITL wrote nothing while not waiting for the app, the longest yet or
        one longer than the app's silence timer (counted, listed, the first said)."""
        self.max_gap_s = max(self.max_gap_s, gap_s)
        if gap_s <= limit_s:
            return
        self.stalls += 1
        if len(self.stall_list) < MAX_LISTED:
            self.stall_list.append((round(t, 3), round(gap_s, 3)))
        if self.stalls == 1:
            warn(f"the SITL stalled {gap_s:.2f} s (wall) at t_s={t:.2f}, longer than the app's MTi silence "
                 f"timeout ({limit_s:g} s): this run may not be reproducible")

    # -- faults (sim/faults.py) -----------------------------------------------------------------------
    def _apply_faults(self, events: list[FaultEvent]) -> None:
        mti, gps, ap, t = self.mti, self.gps, self.autopilot, self._t_s
        for ev in events:
            f, begin = ev.fault, ev.begin
            entry: dict[str, Any] = {"fault": f.text, "kind": f.kind, "begin": begin, "t_s": round(t, 3),
                                     "wall_s": round(time.monotonic() - self.wall_start, 3)}
            kind = f.kind
            if kind == "mti-unplug":
                if begin:
                    mti.unplug()
                else:
                    mti.plug()
                    self._mti_return = (time.monotonic(), mti.stats.measurement_requests, entry)
            elif kind == "mti-reboot" and begin:
                mti.power_cycle()
                self._mti_return = (time.monotonic(), mti.stats.measurement_requests, entry)
            elif kind == "mti-garbage":
                mti.corrupt_rate = f.arg if begin else 0.0
            elif kind == "gps-loss":
                gps.silent = begin
            elif kind == "gps-garbage":
                gps.corrupt_rate = f.arg if begin else 0.0
            elif kind == "autopilot-link-loss":
                ap.link_down = begin
                if begin:
                    self._ap_cut = (t, entry)
            elif kind == "clock-jump" and begin:
                if math.isfinite(f.arg):
                    jump = f.arg
                else:  # to 1 s before the 2^32-tick wrap: a jump, and the wrap a second later
                    jump = (SAMPLE_TIME_WRAP_S - 1.0 - (t + mti.clock_offset_s)) % SAMPLE_TIME_WRAP_S
                mti.clock_offset_s += jump
                entry["jump_s"] = round(jump, 4)
            self.fault_log.append(entry)
            emit({"event": "fault", **entry})

    def _check_mti_return(self) -> None:
        """After the MTi's cable went back in or it rebooted: how long the app took to have it measuring again
        (its GoToMeasurement), on the wall clock (the window is paced at real time)."""
        assert self._mti_return is not None
        wall, count, entry = self._mti_return
        if self.mti.stats.measurement_requests > count:
            entry["app_reconfigured_after_s"] = round(time.monotonic() - wall, 3)
            self._mti_return = None

    def _check_neutral(self, t: float, thruster_pwm: int) -> None:
        """After the autopilot link was cut: the simulated time until the thruster's output went to its trim
        (the autopilot's RC override timeout: no one commands it any more)."""
        assert self._ap_cut is not None
        t0, entry = self._ap_cut
        if thruster_pwm == self.cfg.links.autopilot.thruster.pwm_trim:
            entry["thruster_neutral_after_s"] = round(t - t0, 3)
            self._ap_cut = None

    def _mark_end(self) -> None:
        if math.isnan(self.wall_end):
            self.wall_end = time.monotonic()
            self.cpu_end = time.process_time()

    async def _drain_mti(self) -> None:
        """At the end of the run: give the app the samples still in the pty before it closes (a closing pty
        discards them), for at most the answer timeout."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + min(self.o.answer_wait_s, DRAIN_TIMEOUT_S)
        await asyncio.sleep(MTI_WAIT_POLL_S)  # a write reaches the reader's queue a moment later
        while self.mti.unread_bytes() > 0 and loop.time() < deadline:
            await asyncio.sleep(MTI_WAIT_POLL_S)

    async def _gps_taken(self) -> None:
        """Lockstep: hold the clock until the app has read the GPS epoch just written, before the AHRS sample of
        the same step goes out. The two arrive on two ptys, and nothing else orders them at the app: an app that
        read the sample first would place the fix one period late, in one run and not in another (the
        determinism test caught it). The count of unread bytes is exact (``pty_unread_bytes``: it runs the
        kernel's delivery first), so 0 means the app has them. Only while the app reads the port (it took an
        earlier epoch): at the first epoch a look of GPS_FIRST_LOOK_S; when it stopped reading, a short look
        only, which marks it reading again once it takes an epoch there. At most GPS_READ_WAIT_S."""
        dev = self.gps.device
        if not dev.is_open:
            return
        reading = self._gps_read_by_app
        limit = GPS_FIRST_LOOK_S if reading is None else GPS_READ_WAIT_S if reading else GPS_LOOK_S
        mono = time.monotonic
        t0 = mono()
        while dev.unread_bytes() > 0:
            if mono() - t0 > limit:
                self._gps_read_by_app = False
                return
            # short sleeps: the read is a few tens of microseconds away, and the clock waits on it
            await asyncio.sleep(GPS_POLL_S)
        self._gps_read_by_app = True

    async def _answer(self, imu: Any, sent: bool) -> tuple[bool, tuple[int, ...] | None]:
        """Lockstep: wait for the app's answer to this (last-of-period) sample: whether the sample went out, and
        the autopilot's outputs as the answer left them (None: no answer)."""
        mti, ap = self.mti, self.autopilot
        loop = asyncio.get_running_loop()
        timeout = self.o.answer_wait_s
        if self.answer_timeouts or self.unanswerable:
            timeout = min(timeout, AFTER_TIMEOUT_ANSWER_S)
        if not sent:
            # the app is (re)configuring the MTi, or nobody drains the pty (the app died): hold the clock at this
            # period's start until the sample goes out; one that cannot within the timeout is not answered
            deadline = loop.time() + timeout
            while True:
                if mti.plugged and mti.state is EmulatorState.MEASUREMENT:
                    sent = mti.send_sample(imu) and mti.flush() == 0
                if sent or loop.time() >= deadline:
                    break
                await asyncio.sleep(MTI_WAIT_POLL_S)
            if not sent:
                self.unanswerable += 1
                if len(self.unanswerable_t_s) < MAX_LISTED:
                    self.unanswerable_t_s.append(round(self._t_s, 3))
                if self.unanswerable == 1:
                    warn(f"the AHRS sample at t_s={self._t_s:.2f} could not go out within {timeout:g} s (the MTi is "
                         f"{mti.state.value}; is anyone reading {self.o.mti_link}?); going on. Further such samples "
                         "are counted in the summary")
                return False, None
        if mti.corrupt_rate > 0.0 and mti.last_corrupted:
            # line noise broke this sample's frame (an mti-garbage fault): the app never gets it, so nothing
            # answers it; waiting would only stall the clock (and trip the app's stale-stream timer)
            self.corrupted_due += 1
            return True, None
        # The app answers each due sample once; counting from now, the next answer is this sample's (after a
        # timeout a late answer may stand in for one period, then the count is in step again).
        target = ap.actuator_messages + self.messages_per_answer
        backlog, prof, pc = self._backlog, self.profile, time.perf_counter
        while backlog and ap.actuator_messages < target:
            # the log while the app works on the sample, one write at a time between looks at the socket
            a = pc()
            fn, args = backlog.popleft()
            fn(*args)
            prof.log_s += pc() - a
            await asyncio.sleep(0)
        self._answer_target = target
        outputs = await ap.wait_actuator_messages(target, timeout)
        self._answer_target = 0
        if outputs is not None:
            self.answered += 1
        else:
            self.answer_timeouts += 1
            if len(self.answer_timeout_t_s) < MAX_LISTED:
                self.answer_timeout_t_s.append(round(self._t_s, 3))
            if self.answer_timeouts == 1:
                warn(f"no answer from the app within {timeout:g} s to the AHRS sample at t_s={self._t_s:.2f} "
                     "(it went out); going on: the autopilot's override timeout neutralises the outputs; this run "
                     "is not reproducible. Further timeouts are counted in the summary")
        return True, outputs

    def _write_backlog(self) -> None:
        backlog = self._backlog
        if not backlog:
            return
        a = time.perf_counter()
        while backlog:
            fn, args = backlog.popleft()
            fn(*args)
        self.profile.log_s += time.perf_counter() - a

    def _tick(self, now: float) -> None:
        """About once a wall second: flush the outputs (a kill then leaves them readable) and report."""
        assert self._csv is not None and self._tlog is not None
        self._write_backlog()
        self._csv.flush()
        self._tlog.flush()
        if self.capture is not None:
            self.capture.flush()
        ts = self._last_sample.truth if self._last_sample is not None else None
        sim_s = self.steps * self.dt_s
        wall = max(now - self.wall_start, 1e-9)
        emit({"event": "progress", "t_s": round(ts.t_s, 3), "north_m": round(ts.north_m, 3),
              "east_m": round(ts.east_m, 3), "down_m": round(ts.down_m, 3), "heading_rad": round(ts.heading_rad, 5),
              "ground_speed_mps": round(math.hypot(float(ts.vel_ned_mps[0]), float(ts.vel_ned_mps[1])), 3),
              "speed": self.o.speed_label, "rtf": round(sim_s / wall, 2),
              "answers": self.autopilot.actuator_messages // self.messages_per_answer,
              "answer_timeouts": self.answer_timeouts, "answer_latency_us": self._window_latency_us(),
              "track": self._track, **self._autopilot_state()})
        self._track = []

    def _window_latency_us(self) -> list[int]:
        """The latency (as ``_latency``) of each answer that came since the last progress line, in whole us: a
        long run's latency per stretch of simulated time (``tools/harness/soak.py``: does it drift?), which the
        summary's percentiles over the whole run cannot show. About 20 numbers per simulated second."""
        times, due = self.autopilot.actuator_times, self._due_sent
        n = len(times) if times is not None else 0
        out: list[int] = []
        i = self._due_reported
        while i < len(due) and due[i][1] <= n:
            w, k = due[i]
            if times[k - 1] >= w:  # type: ignore[index]
                out.append(round(1e6 * (times[k - 1] - w)))  # type: ignore[index]
            i += 1
        self._due_reported = i
        return out

    def _autopilot_state(self) -> dict[str, Any]:
        """What the autopilot does: armed, the overrides it took, its three actuator outputs (PWM)."""
        ap = self.autopilot
        c = ap.cfg
        pwm = ap.pwm_outputs()
        return {"armed": ap.armed, "overrides": ap.stats.overrides_accepted,
                "pwm": {"thruster": pwm[c.thruster.channel - 1], "rudder": pwm[c.rudder.channel - 1],
                        "stern_plane": pwm[c.stern_plane.channel - 1]}}

    # -- the summary -------------------------------------------------------------------------------
    def _latency(self) -> dict[str, float | int] | None:
        """Wall time from writing each answer-asking AHRS sample to the pty to receiving the app's answer on
        the autopilot link: p50, p99, max in ms (paced runs: in lockstep the SITL itself is in the loop)."""
        times = self.autopilot.actuator_times
        if not times or not self._due_sent:
            return None
        lat = [times[k - 1] - w for w, k in self._due_sent if k <= len(times) and times[k - 1] >= w]
        if not lat:
            return None
        a = np.array(lat) * 1e3
        return {"n": len(lat), "p50": round(float(np.percentile(a, 50)), 3),
                "p99": round(float(np.percentile(a, 99)), 3), "max": round(float(a.max()), 3)}

    def summary(self) -> dict[str, Any]:
        o = self.o
        sim_s = self.steps * self.dt_s
        wall = (self.wall_end - self.wall_start) if self.started else 0.0
        rtf = sim_s / wall if wall > 0 else math.nan
        prof = asdict(self.profile)
        prof["other_s"] = wall - sum(prof.values()) if self.started else 0.0
        mst = self.mti.stats
        prof["mti_encode_s"], prof["mti_write_s"] = mst.encode_s, mst.write_s
        ap, link = self.autopilot, self.autopilot.link
        lockstep = o.speed is None
        kept_up = None if o.speed is None else bool(self.started and rtf >= 0.98 * o.speed)
        ts = self._last_sample.truth if self._last_sample is not None else None
        return {
            "reason": self.stop_reason,
            "scenario": self.world.scenario.name,
            "seed": self.world.seed,
            "mission": str(o.mission) if o.mission is not None else None,
            "no_mission": o.no_mission,
            "speed": o.speed_label,
            "duration_s": self.duration_s,
            "sim_time_s": round(sim_s, 6),
            "wall_time_s": round(wall, 3),
            "rtf": round(rtf, 3) if math.isfinite(rtf) else None,
            "kept_up": kept_up,  # paced: whether the speed asked was reached (rtf is the speed reached)
            "max_lag_s": round(self.max_lag_s, 4),
            "steps": self.steps,
            "step_us": round(1e6 * wall / self.steps, 1) if self.steps else None,
            # the process's CPU time over the run: below the wall time when it waited or the machine was busy
            "cpu_s": round(self.cpu_end - self.cpu_start, 3),
            "due_samples": self.due_samples,
            # lockstep: due samples answered in time; paced: the answers that came (the app's last neutral and
            # release at its stop among them)
            "answers_received": self.answered if lockstep else ap.actuator_messages // self.messages_per_answer,
            "answer_timeouts": self.answer_timeouts,
            "answer_timeout_s": o.answer_wait_s,
            "answer_timeout_t_s": self.answer_timeout_t_s,
            "unanswerable_t_s": self.unanswerable_t_s,
            "stalls": {"limit_s": self.stall_limit_s, "count": self.stalls, "max_gap_s": round(self.max_gap_s, 3),
                       "t_s_and_gap_s": self.stall_list},
            **self._reproducibility(),
            # a stop (the mission complete, Ctrl-C) came while the last due sample waited for its answer
            "answer_pending_at_stop": self._answer_target != 0,
            "answer_latency_ms": self._latency(),
            "unanswerable_samples": self.unanswerable,
            "corrupted_due_samples": self.corrupted_due,
            "samples_not_sent": self.samples_not_sent,
            "start_wait_s": round(self.start_wait_s, 3),
            "app_configured_mti": self.app_configured_mti,
            "app_heard": self.app_heard,
            "truth_rows": self._csv.rows if self._csv is not None else 0,
            "truth_rate_hz": o.truth_rate_hz,
            "final_truth": None if ts is None else {"t_s": ts.t_s, "north_m": ts.north_m, "east_m": ts.east_m,
                                                    "down_m": ts.down_m, "heading_rad": ts.heading_rad},
            "profile_s": {k: round(v, 4) for k, v in prof.items()},
            "mti": {"state": self.mti.state.value, **asdict(mst)},
            "gps": {"epochs_sent": self.gps.epochs_sent, "bytes_written": self.gps.device.bytes_written,
                    "dropped_bytes": self.gps.device.dropped_bytes, "epochs_silenced": self.gps.epochs_silenced,
                    "corrupted_epochs": self.gps.corrupted_epochs, "corrupted_bytes": self.gps.corrupted_bytes},
            "faults": self.fault_log,
            "mti_clock_offset_s": self.mti.clock_offset_s,
            # --capture: the recordings, their clocks (clocks.mti_zero_utc_s is hrc-auv import's --offset-s)
            "capture": self.capture.summary() if self.capture is not None else None,
            "autopilot": {"armed": ap.armed, **asdict(ap.stats), "received": link.stats.received,
                          "sent": link.stats.sent, "send_failures": link.stats.send_failures,
                          "bad_frames": link.stats.bad_frames},
            # the app's feed to the EKF (links.autopilot.nav_feed): origin, counts, arrivals in simulated s
            "nav_feed": ap.nav_feed.summary(),
            "heading_deviation_coeffs_rad": [float(v) for v in self.world.sensors.ahrs.deviation_coeffs_rad],
            "outputs": {"truth_csv": str(o.out / "truth.csv"), "tlog": str(o.out / "sim.tlog"),
                        "summary": str(o.out / "summary.json"),
                        "capture": str(o.out / CAPTURE_DIR) if self.capture is not None else None},
        }

    def _reproducibility(self) -> dict[str, Any]:
        """Whether another run of this seed gives this run again, and if not, why: lockstep holds unless the
        wall clock reached in (a timeout taken, a stall, the clock started without the app, a fault window
        flown at real time); a paced run never promises it."""
        o = self.o
        why: list[str] = []
        if o.speed is not None:
            why.append(f"paced (--speed {o.speed:g}): the plant takes whatever the app has sent by the wall clock")
        else:
            if self.started and not (self.app_configured_mti and self.app_heard):
                why.append(f"the clock started without the app (--start-timeout-s {o.start_wait_s:g} s)")
            if self.answer_timeouts:
                why.append(f"{self.answer_timeouts} answer timeout(s) of {o.answer_wait_s:g} s taken, at t_s "
                           + _times(self.answer_timeout_t_s, self.answer_timeouts))
            if self.unanswerable:
                why.append(f"{self.unanswerable} sample(s) that could not go out to the app in time, at t_s "
                           + _times(self.unanswerable_t_s, self.unanswerable))
            if self.stalls:
                why.append(f"{self.stalls} stall(s) of the SITL longer than the app's {self.stall_limit_s:g} s MTi "
                           f"silence timeout (longest {self.max_gap_s:.2f} s), at t_s "
                           + _times([t for t, _ in self.stall_list], self.stalls))
        paced = [f.text for f in o.faults if f.spec.paced]
        if paced and o.speed is None:
            why.append("fault windows flown at real time (sim/faults.py): " + ", ".join(paced))
        return {"reproducible": not why, "not_reproducible_because": why}

    def _write_summary(self, summary: dict[str, Any]) -> None:
        path = self.o.out / "summary.json"
        if not self.o.out.is_dir():
            return
        tmp = path.with_name(".summary.json.tmp")
        with contextlib.suppress(OSError):
            tmp.write_text(json.dumps(summary, indent=2) + "\n")
            os.replace(tmp, path)


def _times(listed: list[float], count: int) -> str:
    """Simulated times for a message: the first few, and how many more."""
    text = ", ".join(f"{t:.2f}" for t in listed[:5])
    return text + (f" and {count - 5} more" if count > 5 else "")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        o = SitlOptions.from_args(args)
    except (FaultError, SitlError) as e:
        print(f"sitl: {e}", file=sys.stderr)
        return 2
    try:
        cfg = load_config(o.config, profiles=list(o.profiles))
        sitl = Sitl(o, cfg)
    except (ConfigError, SitlError) as e:
        print(f"sitl: {e}", file=sys.stderr)
        return 2
    try:
        asyncio.run(sitl.run())
    except SitlError as e:
        print(f"sitl: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # a second Ctrl-C during the cleanup
        return 130
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
