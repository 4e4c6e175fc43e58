"""The sea-trial import (``tools.trials``) of an hour of recordings, against reading the app's own tlog of the
same run.

The recordings, made once per run in a temporary folder by the emulators' encoders: ``--duration-s`` of
the MTi at 100 Hz as the emulator streams it (MTData2, float32, UtcTime added, the configuration at its
head), the GPS emulator's NMEA at 1 Hz, and a ground-station tlog of SERVO_OUTPUT_RAW at 10 Hz. Timed:
``import_run`` on them (reading the three, aligning, writing run.tlog), each reader alone, and the
reference, ``drivers.tlog.read_tlog(run.tlog, steps=True)``: what the replay reads of a run the app
recorded, the same samples, fixes and commands. The figure is the import's time over the reference's
(the median of ``--repeats`` each), with the seconds beside it: wall and this process's CPU (the CPU
figures hold on a loaded machine, where the wall clock also counts the other processes' turns). And what a user
waits for: ``hrc-auv import`` on the same files as a process of its own (``python -m tools.cli import``: the
interpreter's start, the imports, the compiled kernels' load from numba's cache, the import itself), its wall
and CPU seconds, against the goal of an hour of recordings in at most ``GOAL_S``.
"""

# ruff: noqa: N999  (the bench is named as its subcommand, ``bench import``; loaded by importlib)
from __future__ import annotations

import math
import os
import resource
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, date, datetime
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav2

from app.config import load_config
from drivers.autopilot import command_to_pwm
from drivers.tlog import read_tlog
from drivers.vocab.geo import Origin
from drivers.xbus import IMU_XDIS, MID, ImuFrameEncoder, encode_frame, encode_output_configuration
from sim.gps_emulator import GpsEmulator, synthetic_fixes
from sim.mti_emulator import synthetic_samples
from tools.bench import BenchError, Say, option
from tools.trials.importer import import_run
from tools.trials.readers import read_autopilot_log, read_mti_capture, read_nmea_log

REPO = Path(__file__).resolve().parents[2]
GOAL_S = 10.0  # the budget: an hour of 100 Hz MTi data and 1 Hz NMEA imported in at most this, 2 cores
GOAL_DURATION_S = 3600.0
DAY = date(2024, 6, 1)
UTC0_S = 36000.0  # the MTi's first sample at 10:00 UTC
MTI_T0_S = 1000.0  # its clock then


@dataclass
class Options:
    """The bench's parameters (``hrc-auv bench import``'s options, by the same names)."""

    duration_s: float = option(3600.0, 'seconds of recordings (100 Hz MTi, 1 Hz NMEA, 10 Hz servo outputs)')
    repeats: int = option(3, 'timing repeats (the median is kept)')


def _utc_packet(utc_of_day_s: float) -> bytes:
    secs = math.floor(utc_of_day_s)
    h, rem = divmod(int(secs), 3600)
    m, s = divmod(rem, 60)
    return struct.pack(">HBIHBBBBBB", 0x1010, 12, round((utc_of_day_s - secs) * 1e9), DAY.year, DAY.month,
                       DAY.day, h, m, s, 0x07)


def write_recordings(folder: Path, duration_s: float) -> tuple[Path, Path, Path]:
    """mti.bin, gps.nmea, gcs.tlog of ``duration_s`` in ``folder``."""
    n = round(duration_s * 100)
    enc = ImuFrameEncoder(IMU_XDIS)
    out = bytearray(encode_frame(MID.SET_OUTPUT_CONFIGURATION_ACK,
                                 encode_output_configuration([(x, 100) for x in IMU_XDIS])))
    for k, s in zip(range(n), synthetic_samples(100.0, t0_s=MTI_T0_S), strict=False):
        frame = enc.encode(s, packet_counter=k)
        out += encode_frame(MID.MT_DATA2, frame[4:-1] + _utc_packet(UTC0_S - MTI_T0_S + s.t_s))
    mti = folder / "mti.bin"
    mti.write_bytes(bytes(out))
    emu = GpsEmulator("/nonexistent/bench-import", day=DAY)  # encode only: the pty is never opened
    fixes = zip(range(int(duration_s) + 1), synthetic_fixes(Origin(43.1, 5.9, 0.0), 1.0, UTC0_S), strict=False)
    gps = folder / "gps.nmea"
    gps.write_bytes(b"".join(emu.encode(f) for _, f in fixes))
    ap = load_config().links.autopilot
    mav = mav2.MAVLink(None, srcSystem=ap.target_sysid, srcComponent=1)
    pwm = [0] * 8
    pwm[ap.thruster.channel - 1] = command_to_pwm(600.0, ap.thruster)
    pwm[ap.rudder.channel - 1] = command_to_pwm(0.1, ap.rudder)
    pwm[ap.stern_plane.channel - 1] = command_to_pwm(0.0, ap.stern_plane)
    day_s = datetime(DAY.year, DAY.month, DAY.day, tzinfo=UTC).timestamp()
    tlog = folder / "gcs.tlog"
    with open(tlog, "wb") as f:
        for k in range(round(duration_s * 10) + 2):
            us = round((day_s + UTC0_S - 0.1 + 0.1 * k) * 1e6)
            f.write(struct.pack(">Q", us) + mav2.MAVLink_servo_output_raw_message(us & 0xFFFFFFFF, 0, *pwm).pack(mav))
    return mti, gps, tlog


def _median(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """The median wall and CPU seconds of ``repeats`` calls."""
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def _cli_median(args: list[str], repeats: int) -> tuple[float, float]:
    """The median wall and CPU (the child's user and system) seconds of ``repeats`` runs of ``hrc-auv`` with
    ``args`` as a process of its own."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])])}
    wall, cpu = [], []
    for _ in range(repeats):
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "tools.cli", *args], capture_output=True, text=True, env=env,
                              timeout=600, check=False)
        wall.append(time.perf_counter() - t0)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
        if proc.returncode != 0:
            raise BenchError(f"hrc-auv {' '.join(args)}: exit {proc.returncode}: {proc.stderr[-2000:]}")
    return statistics.median(wall), statistics.median(cpu)


def run(opts: Options, say: Say, note: Say) -> int:
    if not opts.duration_s >= 10.0:
        raise BenchError(f"duration_s {opts.duration_s!r}: 10 s or more expected")
    if opts.repeats < 1:
        raise BenchError(f"repeats {opts.repeats!r}: 1 or more expected")
    with tempfile.TemporaryDirectory(prefix="bench-import-") as tmp:
        d = Path(tmp)
        note(f"writing {opts.duration_s:g} s of recordings")
        mti, gps, tlog = write_recordings(d, opts.duration_s)
        cfg = load_config()
        note("timing")
        # once untimed: the compiled kernels (the tlog writer's and scan's) load from numba's cache in a process's
        # first call, a constant of about a second that is not the import's per-sample work
        res = import_run(mti, gps, d / "run", autopilot_path=tlog)
        read_tlog(res.log_path, steps=True)
        wall, cpu = _median(lambda: import_run(mti, gps, d / "run", autopilot_path=tlog), opts.repeats)
        ref_wall, ref_cpu = _median(lambda: read_tlog(res.log_path, steps=True), opts.repeats)
        parts = {
            "read the MTi capture": _median(lambda: read_mti_capture(mti, rate_hz=cfg.sensors.ahrs.rate_hz),
                                            opts.repeats),
            "read the NMEA log": _median(lambda: read_nmea_log(gps), opts.repeats),
            "read the autopilot tlog": _median(lambda: read_autopilot_log(tlog, cfg.links.autopilot), opts.repeats),
        }
        say(f"import of {opts.duration_s:g} s ({res.samples} MTi samples, {res.fixes} fixes, "
            f"{mti.stat().st_size / 1e6:.1f} MB of Xbus), medians of {opts.repeats}: {wall:.2f} s wall, "
            f"{cpu:.2f} s CPU; reading its run.tlog (the reference): {ref_wall:.2f} s wall, {ref_cpu:.2f} s CPU; "
            f"ratio {wall / ref_wall:.2f} wall, {cpu / ref_cpu:.2f} CPU")
        for name, (w, c) in parts.items():
            say(f"  {name}: {w:.2f} s wall, {c:.2f} s CPU ({c / ref_cpu:.2f} of the reference's CPU)")
        rest_w, rest_c = wall - sum(w for w, _ in parts.values()), cpu - sum(c for _, c in parts.values())
        say(f"  align and write run.tlog (the rest): {rest_w:.2f} s wall, {rest_c:.2f} s CPU "
            f"({rest_c / ref_cpu:.2f} of the reference's CPU)")
        note("timing hrc-auv import as a process")
        cli_wall, cli_cpu = _cli_median(["import", "--mti", str(mti), "--gps", str(gps), "--autopilot", str(tlog),
                                         "-o", str(d / "run-cli")], opts.repeats)
        if (d / "run-cli" / "run.tlog").read_bytes() != res.log_path.read_bytes():
            raise BenchError("hrc-auv import as a process wrote another run.tlog than import_run")
        goal = ""
        if opts.duration_s == GOAL_DURATION_S:
            goal = f"; goal {GOAL_S:g} s: {'met' if cli_wall <= GOAL_S else 'missed'}"
        say(f"hrc-auv import as a process (start-up, imports, kernels' load included), median of {opts.repeats}: "
            f"{cli_wall:.2f} s wall, {cli_cpu:.2f} s CPU; ratio {cli_wall / ref_wall:.2f} wall, "
            f"{cli_cpu / ref_cpu:.2f} CPU to the reference{goal}")
    return 0
