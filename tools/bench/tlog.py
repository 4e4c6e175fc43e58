"""Tlog speed: reading a run's tlog against pymavlink's reading of the same file, and the recorder's cost per
sample against packing the same records with pymavlink's message objects, each timed in the same run.

Reading. The log is the golden SITL log (tests/data/golden: 150 s at 100 Hz, the app's recorder) unless
``--log`` names another. Timed: ``drivers.tlogscan.scan_tlog`` (the compiled pass over the records and their
CRCs), ``drivers.tlog.read_tlog(steps=True)`` (the scan, every stream's columns and the replay's steps: what
``app.replay.load_run`` reads), the same and its objects built (every ``TickStep`` with its samples), and
``app.replay.load_run`` (the read and what sits beside the log: the figure ``hrc-auv bench replay`` prints),
each the median of ``--repeat`` runs; the reference is pymavlink's tlog reader (``mavutil.mavlink_connection``,
every message decoded), once. Figures are seconds per hour of 100 Hz data (the log's AHRS samples).

Recorder. The log's steps (each AHRS sample with its fixes, depths, command and every strategy's estimate, as
``app.services.recorder`` writes them) go through the recorder's writing of a step into a scratch tlog,
``--record-samples`` of them; the reference packs the same messages as pymavlink message objects (one per
message, ``msg.pack``), the way a recorder without ``drivers.tlog`` would. Figures are microseconds per sample.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav2

from app.replay import load_run
from app.services.bus import Bus
from app.services.recorder import Recorder
from drivers.tlog import COMP_SAMPLES, TLOG_SYSID, read_tlog
from drivers.tlogscan import scan_tlog
from tools.analysis.golden import GOLDEN, unpack
from tools.bench import BenchError, Say, option

AHRS_HZ = 100.0


@dataclass
class Options:
    """The bench's parameters (``hrc-auv bench tlog``'s options, by the same names)."""

    log: str | None = option(None, "a run's tlog (default: the golden SITL log)")
    repeat: int = option(3, "timed reads of each kind (the median reported)")
    record_samples: int = option(3000, "AHRS samples written in the recorder part (0: skip it)")


def _timed(fn: Callable[[], Any], repeat: int) -> tuple[float, float]:
    """Median wall and CPU (this process) seconds of ``repeat`` calls."""
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def _pymavlink_read(path: Path) -> int:
    conn = mavutil.mavlink_connection(str(path))
    n = 0
    try:
        while conn.recv_msg() is not None:
            n += 1
    finally:
        conn.close()
    return n


def run(opts: Options, say: Say, note: Say) -> int:
    if opts.repeat < 1:
        raise BenchError(f"repeat {opts.repeat}: must be at least 1")
    if opts.record_samples < 0:
        raise BenchError(f"record_samples {opts.record_samples}: must be 0 or more")
    with tempfile.TemporaryDirectory(prefix="hrc-auv-bench-tlog-") as tmp:
        log = unpack(GOLDEN, Path(tmp)) if opts.log is None else Path(opts.log)
        if not log.is_file():
            raise BenchError(f"log {log}: no such file")
        data = log.read_bytes()
        note("compiling / loading the scan ...")
        contents = read_tlog(log, steps=True)  # the compiled kernels load once, before any timing
        n_imu = len(contents.imu)
        if n_imu == 0:
            raise BenchError(f"log {log}: no AHRS samples (HIGHRES_IMU + ATTITUDE_QUATERNION)")
        hours = n_imu / AHRS_HZ / 3600.0
        scan_s = _timed(lambda: scan_tlog(data), opts.repeat)
        read_s = _timed(lambda: read_tlog(log, steps=True), opts.repeat)
        objects_s = _timed(lambda: list(read_tlog(log, steps=True).steps), opts.repeat)
        load_s = _timed(lambda: load_run(log), opts.repeat) if (log.parent / "config.json").is_file() else None
        note("pymavlink reading the same file ...")
        n_ref = 0

        def reference() -> None:
            nonlocal n_ref
            n_ref = _pymavlink_read(log)

        ref_s, ref_cpu_s = _timed(reference, 1)
        say(f"log {log.name}: {len(data) / 1e6:.1f} MB, {contents.records} records, {n_imu} AHRS samples "
            f"({n_imu / AHRS_HZ:.0f} s); pymavlink decoded {n_ref} messages")
        say(f"\n{'reading (median of ' + str(opts.repeat) + ')':<44} {'s per hour of data':>19} {'x pymavlink':>12}"
            f" {'CPU s per hour':>15}")
        rows = [("scan_tlog (records, CRCs)", scan_s), ("read_tlog(steps=True): columns", read_s),
                ("read_tlog + every step's objects", objects_s)]
        if load_s is not None:
            rows.append(("load_run (what bench replay's 'read' times)", load_s))
        rows.append(("pymavlink mavlink_connection (reference)", (ref_s, ref_cpu_s)))
        for name, (wall, cpu) in rows:
            say(f"{name:<44} {wall / hours:>19.2f} {wall / ref_s:>12.4f} {cpu / hours:>15.2f}")
        goal = read_s[0] / hours <= 3.0
        say(f"goal: read_tlog at most 3 s per hour of 100 Hz data: {'met' if goal else 'NOT met'} "
            f"({read_s[0] / hours:.2f} s wall, {read_s[1] / hours:.2f} s CPU)")
        if opts.record_samples:
            _bench_recorder(contents, opts.record_samples, Path(tmp), say, note)
    return 0


def _tick_records(contents: Any, n: int) -> list[Any]:
    """The log's first ``n`` steps as the recorder's ``TickRecord``s: two strategies' estimates each (the log's
    own and a copy named "baseline"), as the app logs every strategy at the AHRS rate."""
    by_t: dict[float, Any] = {e.t_s: e for e in contents.nav}
    out = []
    last = None
    for s in contents.steps:
        if s.command is None:
            continue
        est = by_t.get(s.imu.t_s, last)
        if est is None:
            continue
        last = est
        nav = {"mains": replace(est, t_s=s.imu.t_s, strategy="mains"),
               "baseline": replace(est, t_s=s.imu.t_s, strategy="baseline")}
        out.append(SimpleNamespace(imu=s.imu, gps=s.gps, depth=s.depth,
                                   out=SimpleNamespace(command=s.command, nav=nav)))
        if len(out) == n:
            break
    return out


def _bench_recorder(contents: Any, n: int, tmp: Path, say: Say, note: Say) -> None:
    recs = _tick_records(contents, n)
    if not recs:
        say("recorder: no steps with a command and an estimate in the log")
        return
    origin = contents.origin
    note("the recorder writing the log's steps ...")

    def ours() -> None:
        rec = Recorder(Bus(), tmp / "bench-recorder.tlog", origin)
        for r in recs:
            rec._write_step(r)
        rec.close()

    def reference() -> None:
        _pymavlink_pack(recs, tmp / "bench-reference.tlog")

    ours()
    ours_s, ours_cpu = (v / len(recs) for v in _timed(ours, 3))
    ref_s, ref_cpu = (v / len(recs) for v in _timed(reference, 3))
    say(f"\nrecorder, {len(recs)} samples (2 strategies; median of 3)   {'us per sample':>14} {'x pymavlink':>12}"
        f" {'CPU us':>8}")
    say(f"{'Recorder._write_step + close':<44} {ours_s * 1e6:>14.1f} {ours_s / ref_s:>12.3f} {ours_cpu * 1e6:>8.1f}")
    say(f"{'pymavlink message objects, packed (reference)':<44} {ref_s * 1e6:>14.1f} {1.0:>12.3f}"
        f" {ref_cpu * 1e6:>8.1f}")
    say(f"at 100 Hz: the recorder's writing {ours_cpu * AHRS_HZ * 100:.2f} % of a core in CPU "
        f"(the reference {ref_cpu * AHRS_HZ * 100:.2f} %)")


def _pymavlink_pack(recs: list[Any], path: Path) -> None:
    """The recorder's messages for ``recs`` as pymavlink message objects packed one by one (the same fields, no
    float32 remainders): what writing them without ``drivers.tlog``'s packer costs."""
    mav = mav2.MAVLink(None, srcSystem=TLOG_SYSID, srcComponent=COMP_SAMPLES)
    zeros = [0.0] * 58
    with open(path, "wb") as f:
        for k, r in enumerate(recs):
            s, c = r.imu, r.out.command
            us = 1_704_067_200_000_000 + round(s.t_s * 1e6 / 4) * 4
            ms = (us // 1000) % 2**32
            stamp = us.to_bytes(8, "big")
            msgs = []
            for d in r.depth:
                msgs.append(mav2.MAVLink_scaled_pressure_message(ms, 1013.25 + d.depth_m, 0.0, 0))
            for g in r.gps:
                msgs.append(mav2.MAVLink_debug_float_array_message(us, b"gps", 5, zeros))
                msgs.append(mav2.MAVLink_gps_raw_int_message(us, 3, round(g.lat_deg * 1e7), round(g.lon_deg * 1e7), 0,
                                                             100, 65535, 0, 0, 10))
            msgs.append(mav2.MAVLink_highres_imu_message(us, *s.accel_frd_mps2, *s.gyro_frd_radps, *s.mag_frd,
                                                         0.0, 0.0, 0.0, 0.0, 0x1FF, 0))
            msgs.append(mav2.MAVLink_attitude_message(ms, s.roll_rad, s.pitch_rad, s.heading_rad,
                                                      *s.gyro_frd_radps))
            msgs.append(mav2.MAVLink_debug_float_array_message(us, b"mti", 6, [*s.free_accel_ned_mps2, *zeros[3:]]))
            msgs.append(mav2.MAVLink_attitude_quaternion_message(ms, *s.quat_wxyz, *s.gyro_frd_radps, [0.0] * 4))
            msgs.append(mav2.MAVLink_debug_float_array_message(us, b"cmd", 7, zeros))
            msgs.append(mav2.MAVLink_actuator_control_target_message(
                us, 0, [c.rudder_rad, c.stern_plane_rad, c.thruster_rpm, 1.0, 0.0, 0.0, 0.0, 0.0]))
            for e in r.out.nav.values():
                if k % 10 == 0:
                    msgs.append(mav2.MAVLink_named_value_float_message(ms, b"cur_spd", e.current_speed_mps))
                    msgs.append(mav2.MAVLink_named_value_float_message(ms, b"cur_dir", e.current_dir_rad))
                msgs.append(mav2.MAVLink_debug_float_array_message(
                    us, b"nav", 4, [e.u_mps, e.v_mps, e.r_radps, e.heading_rad, *zeros[4:]]))
                if k % 10 == 0:
                    msgs.append(mav2.MAVLink_global_position_int_message(ms, 0, 0, 0, 0, 0, 0, 0, 0))
                msgs.append(mav2.MAVLink_local_position_ned_message(ms, e.north_m, e.east_m, e.down_m, 0.0, 0.0, 0.0))
            for m in msgs:
                f.write(stamp + m.pack(mav))
