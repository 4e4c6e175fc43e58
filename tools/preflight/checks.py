"""The doctor's checks: before a dive, open every configured device and link the way the app does and say in
rows whether the vehicle is ready, each row OK / WARN / FAIL with what was measured and, for what is wrong,
the fix in words (``hrc-auv doctor`` prints them as one table).

Rows (each check has its own timeout; they run side by side, the whole within about 15 s):

* the app itself: ``hrc-auv run`` must not be running on the same ports (the doctor would configure the MTi
  under it): the process holding one of them, or the systemd unit, is named; and that app (the holder found
  in /proc by its command line and open ports, or the unit's main process) has its CPU sampled over
  ``APP_CPU_WINDOW_S`` against the budget (``app_cpu_row``);
* MTi (``drivers/mti.py``, the app's own driver): the port, the configuration handshake (product code,
  firmware), the output rate measured on the device's clock (SampleTimeFine) against ``sensors.ahrs.rate_hz``
  and samples lost (PacketCounter gaps), the StatusWord (self-test, filter valid, clipping);
* GPS (``drivers/gps.py``): NMEA sentences seen (good and bad), the fix (quality, satellites, HDOP), the fix rate
  against ``sensors.gps.rate_hz``;
* autopilot (``drivers/mavlink_link.py``, as the GCS sysid the app sends from): HEARTBEAT, firmware
  (AUTOPILOT_VERSION, else the heartbeat's autopilot type), armed state, and the parameters the app relies on
  (ArduPilot's), read with PARAM_REQUEST_READ: for each actuator SERVOn_FUNCTION = RCINn (51 + n - 1) or
  RCPassThru (1) with n = its channel (DO_SET_SERVO mode: a function DO_SET_SERVO works on), SERVOn_TRIM = the
  config's pwm_trim (the autopilot's neutral when the overrides end) and SERVOn_MIN/MAX not inside the config's
  range (it would clip); RC_OVERRIDE_TIME > 0 (0 turns the overrides off, -1 never times them out: the
  last failsafe gone) and as the config's ``links.autopilot.emulator.override_timeout_s``; SYSID_MYGCS (or
  MAV_GCS_SYSID) = ``links.autopilot.gcs_sysid`` (ArduPilot takes overrides from that sysid only);
* ground stations: each link opens, the sysids the app accepts commands from, the signing key loads; and no
  other component heartbeats on them under the app's identity (``tools.preflight.identity``: ArduSub's
  default, system 1 component 1, is the app's too);
* clock: the kernel's NTP synchronisation flag (adjtimex, what timedatectl reads), else the system clock
  against the GPS's UTC;
* the log folder (``log.runs_dir``): writable, the runs there against ``log.max_total_mib``, the free space.

A FAIL row means not ready; WARN rows are said, not fatal (``hrc-auv doctor`` exits 1 on a FAIL only).
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import ctypes.util
import itertools
import math
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import drivers  # noqa: F401  (first: it sets MAVLINK20=1, which pymavlink's mavutil reads when imported)

# isort: split
from pymavlink.dialects.v20 import ardupilotmega as mav2

from app.log_cap import MIB, run_folders
from drivers.gps import GpsDevice
from drivers.mavlink_link import LinkError, MavlinkLink
from drivers.mavlink_signing import MavlinkSigning, SigningKeyError
from drivers.mti import MtiDevice, MtiEventKind
from drivers.uri import parse_uri
from tools.preflight.identity import DOCTOR_HEARTBEAT, IDENTITY_LISTEN_S, Heard, identity_rows
from tools.preflight.rows import FAIL, OK, WARN, Row

TOTAL_TIMEOUT_S = 15.0  # the whole doctor
MTI_TIMEOUT_S = 8.0  # open + the configuration handshake (3 tries of 0.5 s per step) + the measuring window
MTI_MEASURE_S = 2.0  # samples measured after the first one: 200 at 100 Hz, the rate to 0.5 %
GPS_TIMEOUT_S = 8.0
GPS_FIXES = 3  # fixes wanted for the rate (2 intervals: 2 s at 1 Hz; UTC stamps make it exact)
AUTOPILOT_TIMEOUT_S = 9.0
HEARTBEAT_WAIT_S = 3.5  # three 1 Hz heartbeats missed (links.autopilot.link_timeout_s's rule)
VERSION_WAIT_S = 1.0
PARAM_TRIES = 3
PARAM_WAIT_S = 0.5  # per try, all the parameters asked at once
CLOCK_TOLERANCE_S = 10.0  # run folder names and log times; a board without RTC is hours or days off, not seconds
MIN_FREE_MIB = 200.0  # about an hour of tlog (make soak: ~190 MiB/h with mains + baseline)
RATE_TOLERANCE = 0.01  # the MTi's rate on its own clock: it is exact when configured (1 %)
GPS_RATE_TOLERANCE = 0.1
APP_CPU_WINDOW_S = 3.0  # the running app's CPU sampled over this: 300 samples at 100 Hz, 300 CPU ticks at 100 Hz
# the app at 100 Hz with mains and baseline, the recorder and one GCS link, on the project's 2-core x86 machine;
# another computer's own budget is 1.5x its bare MTi loop (``hrc-auv bench app`` there: the ratio it prints)
APP_CPU_BUDGET_PCT = 3.0

# ArduPilot's SERVOn_FUNCTION values the app relies on (ArduPilot's SRV_Channel: k_rcin1 = 51 ... k_rcin16 = 66)
FUNCTION_DISABLED = 0
FUNCTION_RC_PASSTHRU = 1
FUNCTION_RCIN1 = 51
DO_SET_SERVO_FUNCTIONS = frozenset({0, 1, 22, 23, *range(51, 67)})

# Xsens StatusWord bits (MT Low-Level Communication Protocol, StatusWord 0xE020)
STATUS_SELFTEST = 1 << 0
STATUS_FILTER_VALID = 1 << 1
STATUS_CLIP_FLAGS = 0x1FF << 8  # acc X-Z, gyr X-Z, mag X-Z
STATUS_CLIPPING = 1 << 19

STA_UNSYNC = 0x0040  # adjtimex status: the kernel clock is not synchronised (linux/timex.h)
TIME_ERROR = 5


def function_name(func: int) -> str:
    if func == FUNCTION_DISABLED:
        return "Disabled"
    if func == FUNCTION_RC_PASSTHRU:
        return "RCPassThru"
    if FUNCTION_RCIN1 <= func < FUNCTION_RCIN1 + 16:
        return f"RCIN{func - FUNCTION_RCIN1 + 1}"
    return f"function {func}"


def mib(n_bytes: float) -> str:
    return f"{n_bytes / 2**30:.1f} GiB" if n_bytes >= 2**30 else f"{n_bytes / 2**20:.1f} MiB"


# --------------------------------------------------------------------------------------------------
# The app on the same ports
# --------------------------------------------------------------------------------------------------


def _is_app(argv: list[str]) -> bool:
    """``hrc-auv run``, ``python -m tools.cli run`` or ``python -m app``."""
    for i, a in enumerate(argv):
        nxt = argv[i + 1] if i + 1 < len(argv) else ""
        if a == "-m" and nxt == "app":
            return True
        if (a.endswith("hrc-auv") or a == "tools.cli") and nxt == "run":
            return True
    return False


def app_holders(paths: list[str]) -> list[tuple[int, str]]:
    """(pid, command line) of the app processes that hold one of ``paths`` open (from /proc; processes of
    other users are seen only with the rights to)."""
    wanted = set()
    for p in paths:
        with contextlib.suppress(OSError):
            wanted.add(os.path.realpath(p))
    out: list[tuple[int, str]] = []
    if not wanted:
        return out
    me = os.getpid()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == me:
            continue
        try:
            argv = (d / "cmdline").read_bytes().decode(errors="replace").split("\0")
            if not _is_app(argv):
                continue
            for fd in (d / "fd").iterdir():
                with contextlib.suppress(OSError):
                    if os.readlink(fd) in wanted:
                        out.append((int(d.name), " ".join(a for a in argv if a)))
                        break
        except OSError:
            continue
    return out


def cpu_seconds(pid: int) -> float | None:
    """The CPU (user + system, every thread) a process has used, from /proc/PID/stat; None when it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) ": state is fields[0], utime fields[11]
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def app_cpu_row(pid: int, cpu_s: float, wall_s: float, budget_pct: float = APP_CPU_BUDGET_PCT) -> Row:
    """The running app's CPU over a window, in % of one core, against the budget."""
    pct = 100.0 * cpu_s / wall_s
    value = (f"pid {pid}: {pct:.1f} % of one core over {wall_s:.1f} s (budget {budget_pct:g} % at 100 Hz on a 2-core "
             "x86; elsewhere 1.5x the bare MTi loop of `hrc-auv bench app`)")
    if pct <= budget_pct:
        return Row("app CPU", OK, value)
    return Row("app CPU", WARN, value, "on a slower computer run `hrc-auv bench app` there: the app is within its "
               "budget at most 1.5x the bare MTi loop it prints; else profile it (py-spy dump --pid)")


async def app_cpu_rows(apps: list[tuple[int, str]], window_s: float = APP_CPU_WINDOW_S) -> list[Row]:
    """A row per app process ``apps`` (pid, command line): its CPU sampled over ``window_s``."""
    if not apps:
        return []
    t0 = time.monotonic()
    before = {pid: cpu_seconds(pid) for pid, _ in apps}
    await asyncio.sleep(window_s)
    wall = time.monotonic() - t0
    rows = []
    for pid, _cmd in apps:
        a, b = before[pid], cpu_seconds(pid)
        if a is None or b is None:
            continue  # it stopped meanwhile
        rows.append(app_cpu_row(pid, b - a, wall))
    return rows


def unit_active(name: str = "hrc-auv") -> bool | None:
    """Whether the systemd unit is running (None: no systemd here)."""
    if shutil.which("systemctl") is None or not Path("/run/systemd/system").is_dir():
        return None
    try:
        r = subprocess.run(["systemctl", "is-active", "--quiet", name], timeout=2.0, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return r.returncode == 0


def unit_pid(name: str = "hrc-auv") -> int | None:
    """The systemd unit's main process (None: not running, or no systemd here)."""
    if shutil.which("systemctl") is None or not Path("/run/systemd/system").is_dir():
        return None
    try:
        r = subprocess.run(["systemctl", "show", "--property", "MainPID", "--value", name], timeout=2.0,
                           check=False, capture_output=True, text=True)
    except (OSError, subprocess.TimeoutExpired):
        return None
    pid = r.stdout.strip()
    return int(pid) if pid.isdigit() and int(pid) > 0 else None


def app_ports(cfg: Any) -> list[str]:
    """The configured serial ports the app opens (the MTi's, the GPS's, the autopilot's when serial)."""
    return [u.path for u in (parse_uri(cfg.links.mti_uri), parse_uri(cfg.links.gps_uri),
                             parse_uri(cfg.links.autopilot_uri)) if u.is_serial]


def running_apps(holders: list[tuple[int, str]]) -> list[tuple[int, str]]:
    """This vehicle's app processes: those holding its ports, and the systemd unit's main process."""
    out = list(holders)
    pid = unit_pid() if unit_active() else None
    if pid is not None and pid not in {p for p, _ in out}:
        out.append((pid, "hrc-auv.service"))
    return out


def check_app(cfg: Any, holders: list[tuple[int, str]] | None = None) -> Row:
    holders = app_holders(app_ports(cfg)) if holders is None else holders
    active = unit_active()
    if holders:
        pid, cmd = holders[0]
        return Row("app not running", FAIL, f"pid {pid} holds the ports: {cmd[:80]}",
                   "stop it first (sudo systemctl stop hrc-auv, or Ctrl-C), then run the doctor again")
    if active:
        return Row("app not running", FAIL, "hrc-auv.service is active",
                   "sudo systemctl stop hrc-auv, run the doctor, then sudo systemctl start hrc-auv")
    return Row("app not running", OK, "no hrc-auv run on these ports" + (
        "" if active is None else "; hrc-auv.service inactive"))


# --------------------------------------------------------------------------------------------------
# MTi
# --------------------------------------------------------------------------------------------------


async def _drain(dev: Any, gen: Any, timeout_s: float, enough: Any) -> None:
    """Read a device's stream until ``enough(item)`` says so or ``timeout_s`` passes; the device closed after."""
    try:
        async with asyncio.timeout(timeout_s):
            async for item in gen:
                if enough(item):
                    break
    except TimeoutError:
        pass
    finally:
        dev.close()
        with contextlib.suppress(Exception):
            await gen.aclose()


async def check_mti(cfg: Any) -> list[Row]:
    uri = cfg.links.mti_uri
    dev = MtiDevice(cfg.links.mti_uri, cfg.links.mti, output_rate_hz=cfg.sensors.ahrs.rate_hz)
    port = dev.port
    rate = dev.output_rate_hz
    if not os.path.exists(port):
        return [Row("MTi found", FAIL, f"{port}: no such device",
                    "plug the MTi's USB converter in; `ls -l /dev/hrc-auv-mti` should point at a ttyUSB; see "
                    "config/deploy/99-hrc-auv.rules (Xsens 2639:0301) and `udevadm info` on the adapter")]
    problems: list[str] = []

    def on_event(ev: Any) -> None:
        if ev.kind in (MtiEventKind.OPEN_FAILED, MtiEventKind.CONFIG_FAILED, MtiEventKind.DEVICE_ERROR):
            problems.append(f"{ev.kind.value}: {ev.detail}")

    dev.on_event = on_event
    samples: list[Any] = []
    wall: list[float] = []

    def enough(s: Any) -> bool:
        samples.append(s)
        wall.append(time.monotonic())
        return wall[-1] - wall[0] >= MTI_MEASURE_S

    await _drain(dev, dev.samples(), MTI_TIMEOUT_S, enough)
    rows = [Row("MTi found", OK, f"{port} ({uri})")]
    info = dev.info
    if info is None or not samples:
        why = problems[-1] if problems else f"no answer to GoToConfig at {dev.uri.baudrate} Bd"
        if info is not None:
            why = f"configured ({info.product_code}) but no MTData2 within {MTI_TIMEOUT_S:g} s"
        rows.append(Row("MTi configured", FAIL, why,
                        f"check the baud rate ({dev.uri.baudrate} in links.mti_uri, the MTi's default 115200), the "
                        "cable and the MTi's power; another program may hold the port (MT Manager)"))
        return rows
    rows.append(Row("MTi configured", OK, f"{info.product_code} #{info.device_id:08X} fw {info.firmware}, "
                    f"{rate} Hz, {dev.uri.baudrate} Bd"))
    rows.append(mti_rate_row(samples, wall, rate))
    rows.append(mti_status_row(samples))
    return rows


def mti_rate_row(samples: list[Any], wall: list[float], rate_hz: float) -> Row:
    n = len(samples)
    if n < 3:
        return Row("MTi rate", FAIL, f"{n} samples only", "the MTi stops after configuring: power-cycle it")
    span_dev = samples[-1].t_s - samples[0].t_s
    dev_hz = (n - 1) / span_dev if span_dev > 0 else math.nan
    rx_hz = (n - 1) / (wall[-1] - wall[0]) if wall[-1] > wall[0] else math.nan
    lost = 0
    for a, b in itertools.pairwise(samples):
        lost += max(0, ((b.packet_counter - a.packet_counter) & 0xFFFF) - 1)
    value = f"{dev_hz:.1f} Hz on its clock ({rate_hz} Hz configured), {rx_hz:.1f} Hz received, {lost} lost"
    if not (abs(dev_hz - rate_hz) <= RATE_TOLERANCE * rate_hz):
        return Row("MTi rate", FAIL, value, f"the MTi does not output {rate_hz} Hz: check sensors.ahrs.rate_hz "
                   "and that no other program reconfigures it; power-cycle it")
    if lost or not (abs(rx_hz - rate_hz) <= 0.05 * rate_hz):
        return Row("MTi rate", WARN, value, "samples lost or late on the way: a 115200 Bd link carries 100 Hz "
                   "of this output; check the USB cable and the companion's load")
    return Row("MTi rate", OK, value)


def mti_status_row(samples: list[Any]) -> Row:
    last = samples[-1].status_word
    clipped = any(s.status_word & (STATUS_CLIP_FLAGS | STATUS_CLIPPING) for s in samples)
    parts = [f"0x{last:08X}", "self-test passed" if last & STATUS_SELFTEST else "SELF-TEST FAILED",
             "filter valid" if last & STATUS_FILTER_VALID else "filter not valid", "clipping" if clipped else
             "no clipping"]
    value = ", ".join(parts)
    if not last & STATUS_SELFTEST:
        return Row("MTi status", FAIL, value, "the MTi failed its self-test: power-cycle it; if it stays, the unit "
                   "needs service")
    if not last & STATUS_FILTER_VALID:
        return Row("MTi status", WARN, value, "orientation not valid yet: keep the vehicle still for ~10 s, away "
                   "from steel, and run the doctor again")
    if clipped:
        return Row("MTi status", WARN, value, "a sensor hit its range while measuring (a knock?): keep the vehicle "
                   "still and run the doctor again")
    return Row("MTi status", OK, value)


# --------------------------------------------------------------------------------------------------
# GPS
# --------------------------------------------------------------------------------------------------


@dataclass
class GpsResult:
    rows: list[Row]
    clock_offset_s: float = math.nan  # system clock minus the GPS's UTC (nan: not measured)


async def check_gps(cfg: Any) -> GpsResult:
    # the wall clock as the driver's timeline: its offset estimate (the minimum over epochs of reception
    # time minus the receiver's UTC) is then the system clock's error against GPS time
    dev = GpsDevice(cfg.links.gps_uri, time.time, cfg.links.gps)
    port = dev.port
    if not os.path.exists(port):
        return GpsResult([Row("GPS sentences", FAIL, f"{port}: no such device",
                              "plug the GPS's USB serial adapter in; `ls -l /dev/hrc-auv-gps` should point at a "
                              "ttyUSB: fill the GPS rule of config/deploy/99-hrc-auv.rules from `udevadm info`")])
    fixes: list[Any] = []

    def enough_fixes(f: Any) -> bool:
        fixes.append(f)
        return len(fixes) >= GPS_FIXES

    await _drain(dev, dev.fixes(), GPS_TIMEOUT_S, enough_fixes)
    c = dev.stats.nmea
    types = ",".join(sorted(dev.combiner.expected_types())) or "-"
    value = f"{c.good} good ({types}), {c.bad_checksum} bad checksum, {dev.stats.bytes_received} bytes"
    rows: list[Row] = []
    if c.good == 0:
        fix = (f"bytes but no NMEA: the baud rate is likely wrong ({dev.uri.baudrate} in links.gps_uri)"
               if dev.stats.bytes_received else f"nothing from {port} in {GPS_TIMEOUT_S:g} s: check the wiring "
               f"and the receiver's power; `cat {port}` should print $GPGGA lines")
        return GpsResult([Row("GPS sentences", FAIL, value, fix)])
    bad = c.bad_checksum + c.truncated + c.malformed
    rows.append(Row("GPS sentences", WARN if bad > 0.05 * (c.good + bad) else OK, value,
                    "many damaged sentences: check the cable and the ground" if bad > 0.05 * (c.good + bad) else ""))
    valid = [f for f in fixes if f.valid]
    if not valid:
        rows.append(Row("GPS fix", FAIL, f"{len(fixes)} epochs, no valid fix",
                        "put the antenna in the open (out of the water, sky in view) and wait for a fix: navigation "
                        "starts at the first one and a mission start is refused until then"))
    else:
        f = valid[-1]
        rows.append(Row("GPS fix", OK, f"quality {f.fix_quality}, {f.num_sats} sats, HDOP {f.hdop:.1f}, "
                        f"{f.lat_deg:.6f} {f.lon_deg:.6f}"))
    utcs = [f.utc_time_s for f in fixes if math.isfinite(f.utc_time_s)]
    want = cfg.sensors.gps.rate_hz
    if len(utcs) >= 2 and utcs[-1] > utcs[0]:
        hz = (len(utcs) - 1) / (utcs[-1] - utcs[0])
        ok = abs(hz - want) <= GPS_RATE_TOLERANCE * want
        rows.append(Row("GPS rate", OK if ok else WARN, f"{hz:.2f} Hz ({want:g} Hz configured)",
                        "" if ok else f"set the receiver to {want:g} Hz or sensors.gps.rate_hz to what it sends"))
    else:
        rows.append(Row("GPS rate", WARN, f"{len(fixes)} epoch(s) in {GPS_TIMEOUT_S:g} s: not measured",
                        "the receiver sends slower than expected, or without UTC time"))
    off = dev.mapper.offset_s
    offset = ((off + 43200.0) % 86400.0) - 43200.0 if math.isfinite(off) else math.nan
    return GpsResult(rows, offset)


# --------------------------------------------------------------------------------------------------
# Autopilot
# --------------------------------------------------------------------------------------------------


async def read_params(link: Any, target: tuple[int, int], names: list[str]) -> dict[str, float]:
    """PARAM_REQUEST_READ by name for each, ``PARAM_TRIES`` rounds of ``PARAM_WAIT_S``; the values got."""
    got: dict[str, float] = {}
    loop = asyncio.get_running_loop()
    with link.subscribe("PARAM_VALUE", sysid=target[0], maxsize=512) as sub:
        for _ in range(PARAM_TRIES):
            missing = [n for n in names if n not in got]
            if not missing:
                break
            for n in missing:
                link.send(mav2.MAVLink_param_request_read_message(target[0], target[1], n.encode(), -1))
            deadline = loop.time() + PARAM_WAIT_S
            while any(n not in got for n in names):
                left = deadline - loop.time()
                if left <= 0:
                    break
                try:
                    msg = await sub.get(left)
                except TimeoutError:
                    break
                pid = msg.param_id.decode() if isinstance(msg.param_id, bytes) else str(msg.param_id)
                got[pid.rstrip("\0")] = float(msg.param_value)
    return got


async def check_autopilot(cfg: Any) -> list[Row]:
    ap = cfg.links.autopilot
    uri = cfg.links.autopilot_uri
    # as the app: from the sysid the autopilot takes as its GCS (a udpin autopilot answers whoever sent last)
    link = MavlinkLink(uri, source_system=ap.gcs_sysid, source_component=ap.gcs_compid, name="doctor autopilot")
    try:
        await link.open()
    except LinkError as e:
        return [Row("autopilot heartbeat", FAIL, str(e), "check links.autopilot_uri (a Raspberry Pi's UART: "
                    "raspi-config, serial port on, login shell over serial off) and the cable to TELEM2")]

    async def heartbeats() -> None:
        while True:
            link.send(mav2.MAVLink_heartbeat_message(mav2.MAV_TYPE_GCS, mav2.MAV_AUTOPILOT_INVALID, 0, 0,
                                                     mav2.MAV_STATE_ACTIVE, 3))
            await asyncio.sleep(1.0)

    hb_task = asyncio.create_task(heartbeats(), name="doctor-heartbeat")
    try:
        return await _autopilot_rows(link, cfg)
    finally:
        hb_task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await hb_task
        with contextlib.suppress(Exception):
            await link.close()


async def _autopilot_rows(link: Any, cfg: Any) -> list[Row]:
    ap = cfg.links.autopilot
    target = (ap.target_sysid, ap.target_compid)
    hb = await link.recv_match("HEARTBEAT", sysid=ap.target_sysid,
                               condition=lambda m: m.type != mav2.MAV_TYPE_GCS, timeout_s=HEARTBEAT_WAIT_S)
    if hb is None:
        other = await link.recv_match("HEARTBEAT", condition=lambda m: m.type != mav2.MAV_TYPE_GCS, timeout_s=0.1)
        fix = (f"heard system {other.get_srcSystem()}, not {ap.target_sysid}: set links.autopilot.target_sysid or "
               "the autopilot's SYSID_THISMAV" if other is not None else
               f"no HEARTBEAT on {cfg.links.autopilot_uri}: check the TELEM2 cable (TX to RX), SERIAL2_PROTOCOL = 2 "
               "(MAVLink 2) and SERIAL2_BAUD to match the URI's baud rate, and the autopilot's power")
        return [Row("autopilot heartbeat", FAIL, f"none from system {ap.target_sysid} in {HEARTBEAT_WAIT_S:g} s",
                    fix)]
    vtype = mav2.enums["MAV_TYPE"][hb.type].name if hb.type in mav2.enums["MAV_TYPE"] else str(hb.type)
    rows = [Row("autopilot heartbeat", OK, f"system {hb.get_srcSystem()} comp {hb.get_srcComponent()}, {vtype}, "
                f"{cfg.links.autopilot_uri}")]
    # firmware: AUTOPILOT_VERSION asked for (MAV_CMD_REQUEST_MESSAGE), else the heartbeat's autopilot type
    link.send(mav2.MAVLink_command_long_message(target[0], target[1], mav2.MAV_CMD_REQUEST_MESSAGE, 0,
                                                mav2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
    params_task = asyncio.create_task(read_params(link, target, _param_names(cfg)))
    ver = await link.recv_match("AUTOPILOT_VERSION", sysid=target[0], timeout_s=VERSION_WAIT_S)
    autopilot = mav2.enums["MAV_AUTOPILOT"].get(hb.autopilot)
    ap_name = autopilot.name if autopilot is not None else f"autopilot type {hb.autopilot}"
    if ver is not None:
        v = int(ver.flight_sw_version)
        fw = f"{ap_name} {v >> 24 & 0xFF}.{v >> 16 & 0xFF}.{v >> 8 & 0xFF} (AUTOPILOT_VERSION)"
    else:
        fw = f"{ap_name} (HEARTBEAT; no AUTOPILOT_VERSION in {VERSION_WAIT_S:g} s)"
    if hb.autopilot == mav2.MAV_AUTOPILOT_ARDUPILOTMEGA:
        rows.append(Row("autopilot firmware", OK, fw))
    else:
        rows.append(Row("autopilot firmware", WARN, fw, "the app relies on ArduPilot's RC override semantics "
                        "(RC_OVERRIDE_TIME, SYSID_MYGCS, SERVOn_FUNCTION = RCINn): check them by hand on this one"))
    armed = bool(hb.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED)
    rows.append(Row("autopilot armed", WARN if armed else OK, "armed" if armed else "disarmed",
                    "the autopilot is armed: the thruster can spin; disarm it before handling the vehicle"
                    if armed else ""))
    got = await params_task
    rows += param_rows(cfg, got)
    return rows


def _actuators(cfg: Any) -> list[tuple[str, Any]]:
    ap = cfg.links.autopilot
    return [("thruster", ap.thruster), ("rudder", ap.rudder), ("stern_plane", ap.stern_plane)]


def _param_names(cfg: Any) -> list[str]:
    names = ["SYSID_MYGCS", "MAV_GCS_SYSID", "RC_OVERRIDE_TIME"]
    for _, act in _actuators(cfg):
        n = act.channel
        names += [f"SERVO{n}_FUNCTION", f"SERVO{n}_MIN", f"SERVO{n}_TRIM", f"SERVO{n}_MAX"]
    return names


def param_rows(cfg: Any, got: dict[str, float]) -> list[Row]:
    """The parameters against the config (module docstring); a parameter not answered is a FAIL."""
    ap = cfg.links.autopilot
    rows: list[Row] = []
    rc = ap.command_mode == "rc_override"
    for what, act in _actuators(cfg):
        n = act.channel
        fname = f"SERVO{n}_FUNCTION"
        check = f"servo {what} (SERVO{n})"
        if fname not in got:
            rows.append(Row(check, FAIL, f"{fname} not answered", f"read {fname} in the ground station; the "
                            "autopilot may not be ArduPilot, or the link drops PARAM_VALUE"))
            continue
        func = round(got[fname])
        lims = [got.get(f"SERVO{n}_{k}") for k in ("MIN", "TRIM", "MAX")]
        lim_text = "/".join("?" if v is None else f"{v:.0f}" for v in lims)
        value = f"{fname} = {func} ({function_name(func)}), min/trim/max {lim_text} us"
        good = func in (FUNCTION_RCIN1 + n - 1, FUNCTION_RC_PASSTHRU) if rc else func in DO_SET_SERVO_FUNCTIONS
        if not good:
            want = FUNCTION_RCIN1 + n - 1
            why = (f"the {what}'s output must follow RC channel {n}, which the app overrides" if rc else
                   "DO_SET_SERVO works only on outputs whose function is 0, 1, 22, 23 or 51-66")
            rows.append(Row(check, FAIL, value, f"set {fname} = {want} (RCIN{n}): {why}"))
            continue
        notes = []
        lo, trim, hi = lims
        if trim is not None and round(trim) != act.pwm_trim:
            notes.append(f"set SERVO{n}_TRIM = {act.pwm_trim} (links.autopilot.{what}.pwm_trim): the autopilot holds "
                         "its trim when the overrides end")
        if lo is not None and round(lo) > act.pwm_min:
            notes.append(f"set SERVO{n}_MIN <= {act.pwm_min}: the autopilot clips the app's command")
        if hi is not None and round(hi) < act.pwm_max:
            notes.append(f"set SERVO{n}_MAX >= {act.pwm_max}: the autopilot clips the app's command")
        if None in lims:
            notes.append(f"SERVO{n}_MIN/TRIM/MAX not all answered: check them in the ground station")
        rows.append(Row(check, WARN if notes else OK, value, "; ".join(notes)))
    if rc:
        rows.append(override_time_row(cfg, got.get("RC_OVERRIDE_TIME")))
    name = "SYSID_MYGCS" if "SYSID_MYGCS" in got else "MAV_GCS_SYSID"
    gcs = got.get(name)
    if gcs is None:
        rows.append(Row("autopilot GCS sysid", FAIL, "SYSID_MYGCS (MAV_GCS_SYSID) not answered",
                        f"check SYSID_MYGCS = {ap.gcs_sysid} in the ground station"))
    elif round(gcs) != ap.gcs_sysid:
        rows.append(Row("autopilot GCS sysid", FAIL, f"{name} = {gcs:.0f}, the app sends as {ap.gcs_sysid}",
                        f"set {name} = {ap.gcs_sysid} (links.autopilot.gcs_sysid): ArduPilot takes RC overrides only "
                        "from its GCS sysid" if rc else f"set {name} = {ap.gcs_sysid}"))
    else:
        rows.append(Row("autopilot GCS sysid", OK, f"{name} = {gcs:.0f} = links.autopilot.gcs_sysid"))
    return rows


def override_time_row(cfg: Any, value: float | None) -> Row:
    ap = cfg.links.autopilot
    want = ap.emulator.override_timeout_s
    fix = (f"set RC_OVERRIDE_TIME = {want:g} (s): when the app stops, the autopilot must let go of the overrides "
           "and go to trim (the last failsafe)")
    if value is None:
        return Row("RC_OVERRIDE_TIME", FAIL, "not answered", fix)
    text = f"{value:g} s"
    if value == 0:
        return Row("RC_OVERRIDE_TIME", FAIL, f"{text}: overrides disabled", fix)
    if value < 0:
        return Row("RC_OVERRIDE_TIME", FAIL, f"{text}: overrides never time out", fix)
    period = 1.0 / ap.command_rate_hz
    if value < 3 * period:
        return Row("RC_OVERRIDE_TIME", WARN, f"{text}: under 3 command periods ({3 * period:g} s)", fix)
    if not math.isclose(value, want, rel_tol=1e-3):
        return Row("RC_OVERRIDE_TIME", WARN, f"{text}, the config's {want:g} s "
                   "(links.autopilot.emulator.override_timeout_s)", fix)
    return Row("RC_OVERRIDE_TIME", OK, f"{text} (links.autopilot.emulator.override_timeout_s)")


# --------------------------------------------------------------------------------------------------
# Ground stations, clock, disk
# --------------------------------------------------------------------------------------------------


async def check_gcs(cfg: Any, param_file: Path) -> list[Row]:
    g = cfg.links.gcs
    rows: list[Row] = []
    try:
        signing = MavlinkSigning.from_config(g, param_file)
        sign_text = "signing off" if signing is None else (
            f"signed ({g.signing_key_file}{', unsigned refused' if g.require_signing else ', unsigned let in'})")
    except SigningKeyError as e:
        return [Row("ground stations", FAIL, str(e), "fix links.gcs.signing_key_file (hrc-auv gcs --signing-key "
                    "makes one) or empty it")]
    results = await asyncio.gather(*(listen_gcs(uri, g.sysid, g.compid) for uri in cfg.links.gcs_uris))
    failed = [f"{uri}: {r}" for uri, r in zip(cfg.links.gcs_uris, results, strict=True) if isinstance(r, str)]
    heard = [h for r in results if not isinstance(r, str) for h in r]
    ids = ", ".join(str(i) for i in g.allowed_sysids) or "none"
    value = f"{', '.join(cfg.links.gcs_uris)}; commands from sysids {ids}; vehicle sysid {g.sysid}; {sign_text}"
    if failed:
        rows.append(Row("ground stations", FAIL, "; ".join(failed), "check links.gcs_uris and that the radio "
                        "modem's network interface is up (ip addr)"))
    elif not g.allowed_sysids:
        rows.append(Row("ground stations", WARN, value, "links.gcs.allowed_sysids is empty: no ground station can "
                        "command the vehicle (255: QGroundControl, MAVProxy; 245: MAVSDK)"))
    elif g.sysid in g.allowed_sysids:
        rows.append(Row("ground stations", WARN, value, f"the vehicle's sysid {g.sysid} is among the ground "
                        "stations' ids: give links.gcs.sysid another"))
    else:
        rows.append(Row("ground stations", OK, value))
    opened = [u for u, r in zip(cfg.links.gcs_uris, results, strict=True) if not isinstance(r, str)]
    if opened:
        rows += identity_rows(heard, (g.sysid, g.compid), opened)
    return rows


async def listen_gcs(uri: str, sysid: int, compid: int, listen_s: float = IDENTITY_LISTEN_S) -> list[Heard] | str:
    """Open one ground-station link as the app would and hear its HEARTBEATs for ``listen_s``, sending the
    doctor's own under the app's identity once a second (a router or a ground station learns the address from
    it); the heartbeats heard, or why the link did not open."""
    link = MavlinkLink(uri, source_system=sysid, source_component=compid, name=f"doctor gcs {uri}")
    try:
        await link.open()
    except LinkError as e:
        return str(e)
    heard: list[Heard] = []
    loop = asyncio.get_running_loop()
    try:
        with link.subscribe("HEARTBEAT", maxsize=256) as sub:
            end = loop.time() + listen_s
            next_hb = loop.time()
            while (now := loop.time()) < end:
                if now >= next_hb:
                    link.send(mav2.MAVLink_heartbeat_message(*DOCTOR_HEARTBEAT, 3))
                    next_hb = now + 1.0
                try:
                    m = await sub.get(min(end, next_hb) - now)
                except TimeoutError:
                    continue
                heard.append(Heard(uri, m.get_srcSystem(), m.get_srcComponent(), m.type, m.autopilot, m.base_mode,
                                   m.custom_mode, m.system_status))
    finally:
        with contextlib.suppress(Exception):
            await link.close()
    return heard


class _Timex(ctypes.Structure):  # struct timex (linux/timex.h), read-only use: modes = 0
    _fields_ = [("modes", ctypes.c_uint), ("offset", ctypes.c_long), ("freq", ctypes.c_long),
                ("maxerror", ctypes.c_long), ("esterror", ctypes.c_long), ("status", ctypes.c_int),
                ("constant", ctypes.c_long), ("precision", ctypes.c_long), ("tolerance", ctypes.c_long),
                ("time_sec", ctypes.c_long), ("time_usec", ctypes.c_long), ("tick", ctypes.c_long),
                ("ppsfreq", ctypes.c_long), ("jitter", ctypes.c_long), ("shift", ctypes.c_int),
                ("stabil", ctypes.c_long), ("jitcnt", ctypes.c_long), ("calcnt", ctypes.c_long),
                ("errcnt", ctypes.c_long), ("stbcnt", ctypes.c_long), ("tai", ctypes.c_int),
                ("_pad", ctypes.c_int * 11)]


def ntp_synchronised() -> tuple[bool | None, float]:
    """(the kernel clock synchronised by NTP/chrony, its max error in s), from adjtimex as timedatectl reads it;
    (None, nan) where it cannot be read."""
    if not sys.platform.startswith("linux"):
        return None, math.nan
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        t = _Timex()
        state = libc.adjtimex(ctypes.byref(t))
    except (OSError, AttributeError):
        return None, math.nan
    if state < 0:
        return None, math.nan
    return (state != TIME_ERROR and not t.status & STA_UNSYNC), t.maxerror * 1e-6


def clock_row(gps_offset_s: float) -> Row:
    synced, max_err = ntp_synchronised()
    if synced:
        return Row("clock", OK, f"NTP synchronised (max error {1e3 * max_err:.0f} ms)")
    head = "not NTP synchronised" if synced is False else "NTP state unknown"
    if not math.isfinite(gps_offset_s):
        return Row("clock", WARN, f"{head}; no GPS time to compare", "give the companion NTP (chrony) or a fix, "
                   "and run the doctor again: run folders and log times are named by this clock")
    d = gps_offset_s
    size = f"{abs(d):.1f} s" if abs(d) < 120 else f"{int(abs(d) // 3600)} h {int(abs(d) % 3600 // 60):02d} min"
    text = f"{head}; system clock {size} {'ahead of' if d > 0 else 'behind'} GPS UTC"
    if abs(d) <= CLOCK_TOLERANCE_S:
        return Row("clock", OK, text)
    now = time.gmtime(time.time() - d)
    return Row("clock", WARN, text, f"set it to GPS time (sudo date -u -s '{time.strftime('%Y-%m-%d %H:%M:%S', now)}'"
               ", the date from the receiver) or let chrony take the GPS: run folders and log times are named by it")


def disk_rows(cfg: Any) -> list[Row]:
    runs_dir = Path(cfg.log.runs_dir).absolute()
    cap = cfg.log.max_total_mib
    probe = runs_dir
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not os.access(probe, os.W_OK):
        return [Row("log folder", FAIL, f"{runs_dir}: not writable (by uid {os.getuid()}; {probe} exists)",
                    f"sudo mkdir -p {runs_dir} && sudo chown -R hrc-auv: {runs_dir} (the service's user), or set "
                    "log.runs_dir")]
    runs = run_folders(runs_dir) if runs_dir.is_dir() else []
    used = sum(r.bytes for r in runs)
    free = shutil.disk_usage(probe).free
    cap_text = f"cap {cap:g} MiB" if cap > 0 else "no cap"
    value = f"{runs_dir}: {len(runs)} runs, {mib(used)} ({cap_text}); {mib(free)} free"
    if free < MIN_FREE_MIB * MIB:
        return [Row("log folder", FAIL, value, f"under {MIN_FREE_MIB:g} MiB free (about an hour of tlog): copy the "
                    "old runs off and delete them, or lower log.max_total_mib")]
    if cap <= 0:
        return [Row("log folder", WARN, value, "set log.max_total_mib (the vehicle profile sets 8192): without a cap "
                    "the runs fill the disk")]
    if free + used < cap * MIB:
        return [Row("log folder", WARN, value, f"the disk fills before the {cap:g} MiB cap: lower "
                    "log.max_total_mib to what the card holds")]
    return [Row("log folder", OK, value)]


# --------------------------------------------------------------------------------------------------
# The doctor
# --------------------------------------------------------------------------------------------------


async def _guard(name: str, coro: Awaitable[Any], timeout_s: float, default: Callable[[str], Any]) -> Any:
    """One check with its timeout; a timeout or an unexpected error becomes a FAIL row naming it."""
    try:
        async with asyncio.timeout(timeout_s):
            return await coro
    except TimeoutError:
        return default(f"no answer within {timeout_s:g} s")
    except Exception as e:  # a check must never take the table down with it
        return default(f"{type(e).__name__}: {e}")


async def diagnose(cfg: Any, param_file: Path) -> list[Row]:
    holders = app_holders(app_ports(cfg))
    app = check_app(cfg, holders)

    def failed(check: str) -> Callable[[str], Any]:
        return lambda why: [Row(check, FAIL, why, "run the doctor again; if it stays, report it")]

    cpu = _guard("app CPU", app_cpu_rows(running_apps(holders)), APP_CPU_WINDOW_S + 2.0, failed("app CPU"))
    if app.status == FAIL:  # never configure the MTi under a running app
        return [app, *await cpu, clock_row(math.nan), *disk_rows(cfg)]
    cpu_rows, mti, gps, auto, gcs = await asyncio.gather(
        cpu,
        _guard("MTi", check_mti(cfg), MTI_TIMEOUT_S + 2.0, failed("MTi")),
        _guard("GPS", check_gps(cfg), GPS_TIMEOUT_S + 2.0, lambda why: GpsResult(failed("GPS")(why))),
        _guard("autopilot", check_autopilot(cfg), AUTOPILOT_TIMEOUT_S, failed("autopilot")),
        _guard("ground stations", check_gcs(cfg, param_file), IDENTITY_LISTEN_S + 2.0, failed("ground stations")))
    return [app, *cpu_rows, *mti, *gps.rows, *auto, *gcs, clock_row(gps.clock_offset_s), *disk_rows(cfg)]


def run_doctor(cfg: Any, param_file: Path) -> tuple[list[Row], float]:
    """Every check (``diagnose``) within ``TOTAL_TIMEOUT_S``; the rows and the seconds it took."""
    t0 = time.monotonic()

    async def bounded() -> list[Row]:
        async with asyncio.timeout(TOTAL_TIMEOUT_S):
            return await diagnose(cfg, param_file)

    try:
        rows = asyncio.run(bounded())
    except TimeoutError:
        rows = [Row("doctor", FAIL, f"did not finish within {TOTAL_TIMEOUT_S:g} s", "report it")]
    return rows, time.monotonic() - t0
