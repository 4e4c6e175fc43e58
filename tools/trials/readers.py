"""Readers of sea-trial recordings, each through the driver's own decoding path.

- MTi: a raw Xbus capture (the bytes a serial logger records). ``drivers.xbus.XbusStreamDecoder`` finds the
  frames; each MTData2 goes through ``decode_mtdata2`` and ``imu_sample_from_mtdata2`` with a
  ``SampleTimeUnwrapper`` built as ``drivers.mti.MtiDevice`` builds it (the message period from the output
  rate), so samples are placed by SampleTimeFine and PacketCounter exactly as onboard, wraps and gaps
  included. The output rate comes from the capture's SetOutputConfiguration (or its ack) when the logger
  caught the configuration, else from the caller. UtcTime packets (XDI 0x1010), when the device sends
  them, give the UTC of each sample.
- GPS: an NMEA 0183 log, decoded by ``drivers.nmea.decode_fixes`` (the driver's sentence decoder and fix
  combiner), with or without a receive-time column before each sentence (dropped); a fix's ``t_s`` is then
  its UTC time of day, unwrapped across midnight.
- Autopilot: SERVO_OUTPUT_RAW of a ground-station tlog (pymavlink), each record at its ground-station
  UTC; PWM to rpm and angles by the config's PWM maps (``drivers.autopilot.pwm_to_command``). Its ATTITUDE
  yaw, when logged, is kept for estimating the clock offset (``tools.trials.offset``). ACTUATOR_OUTPUT_STATUS
  when the tlog holds no SERVO_OUTPUT_RAW. Or an ArduPilot DataFlash .bin (RCOU, ATT), read with
  pymavlink's DFReader; or a CSV of time, rpm and angles (``read_autopilot_csv``).

Each reader refuses a file it cannot use with a ``TrialInputError`` naming the file, where (byte or line)
and what was expected; what it skips inside a usable file is counted by reason (``skipped``). The NMEA
log's and the autopilot log's clocks are followed through midnight, lines out of order and clock jumps by
``tools.trials.clock`` (``read_nmea_log``, ``follow_autopilot_clock``); a clean tlog is read through the
compiled tlog scan (``_tlog_clean_scan``), the same records as pymavlink's reader in a tenth of the time.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
import re
import struct
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, date, datetime
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as apm

from drivers.autopilot import pwm_to_command
from drivers.mavlink_extra import mavlink as scan_dialect  # the dialect the tlog scan checks CRCs with
from drivers.nmea import decode_fixes, parse_sentence
from drivers.tlog import ImuColumns
from drivers.tlogscan import TIME_LEN as TLOG_TIME_LEN  # a tlog record's 8-byte time
from drivers.tlogscan import scan_tlog
from drivers.vocab.link_settings import AutopilotLinkConfig
from drivers.vocab.messages import ActuatorCommand, GpsFix, ImuSample
from drivers.xbus import (
    MID,
    OUTPUT_RATE_MAX,
    SAMPLE_TIME_FINE_HZ,
    XDI_TYPE_MASK,
    DataId,
    SampleTimeUnwrapper,
    XbusError,
    XbusFrame,
    decode_mtdata2,
    decode_output_configuration,
    imu_sample_from_mtdata2,
)
from tools.errors import InputError
from tools.trials.clock import OK, ORDER, OUTLIER, follow_clock
from tools.trials.xbus_bulk import UTC_TIME_XDI, bulk_samples, split_capture, utc_time_of_day_s

_UTC_TIME = struct.Struct(">IHBBBBBB")
_UTC_VALID_TIME_OF_DAY = 0x02
_DAY_S = 86400.0


class TrialInputError(InputError):
    """A recording the importer cannot use: the message names the file, the byte or line, what was expected."""


@dataclass
class MtiCapture:
    path: Path
    samples: Sequence[ImuSample]  # a raw capture's as columns (``drivers.tlog.ImuColumns``), an export's a list
    rate_hz: float
    rate_source: str  # "capture" (its SetOutputConfiguration), "export" (its Update Rate line) or "config"
    output_config: list[tuple[int, int]]  # (XDI, rate) as configured, empty when the capture lacks it
    utc_of_day_s: list[float]  # per sample: UtcTime as seconds of the first sample's UTC day (NaN: none)
    utc_date: str | None  # the first valid UtcTime's date, ISO
    skipped: Counter[str] = field(default_factory=Counter)
    # (reason, byte offset; an MT Manager export's: its line), the first few
    rejects: list[tuple[str, int]] = field(default_factory=list)
    source: str = "xbus"  # "xbus" (a raw capture) or "mt-manager-text" (MT Manager's ASCII export)
    ignored_columns: list[str] = field(default_factory=list)  # an export's columns not read


@dataclass
class NmeaLog:
    path: Path
    fixes: list[GpsFix]  # t_s = UTC seconds from midnight of the first fix's day (unwrapped)
    skipped: Counter[str] = field(default_factory=Counter)
    receive_time_lines: int = 0  # lines that began with a receive time (dropped: fixes go by their UTC)
    rejects: list[tuple[str, str]] = field(default_factory=list)  # (reason, where), the first few
    clock_steps: list[tuple[str, float]] = field(default_factory=list)  # (where, seconds) forward steps kept
    midnight_rollovers: int = 0


@dataclass
class AutopilotLog:
    path: Path
    commands: list[ActuatorCommand]  # t_s = UTC seconds from midnight of the first record's day
    skipped: Counter[str] = field(default_factory=Counter)
    yaw_t_s: list[float] = field(default_factory=list)  # ATTITUDE records, on the commands' timeline
    yaw_rad: list[float] = field(default_factory=list)  # their yaw (NED, clockwise from north)
    source: str = "SERVO_OUTPUT_RAW"  # what the commands came from
    rejects: list[tuple[str, int]] = field(default_factory=list)  # (reason, line), the first few (CSV)
    at: list[int] = field(default_factory=list)  # per command: where it is in the file (``at_unit``)
    yaw_at: list[int] = field(default_factory=list)  # per yaw record: where its record starts (byte)
    at_unit: str = "byte"  # "byte" (where a tlog's or DataFlash log's record starts) or "line" (CSV)
    clock_steps: list[tuple[int, float]] = field(default_factory=list)  # (where, seconds) forward steps kept
    times_of_day: bool = False  # the times are UTC times of day (a CSV's utc_s): they wrap at midnight


def _looks_like_text(data: bytes) -> bool:
    head = data[:512]
    return bool(head) and sum(32 <= b < 127 or b in (9, 10, 13) for b in head) >= 0.95 * len(head)


def _utc_of(raw: bytes) -> tuple[int, float] | None:
    """A UtcTime packet's day (days since 0001-01-01) and time of day (s); None when its time of day is not
    valid or its date not a date."""
    if len(raw) != _UTC_TIME.size:
        return None
    ns, year, month, day, hour, minute, second, flags = _UTC_TIME.unpack(raw)
    if not flags & _UTC_VALID_TIME_OF_DAY:
        return None
    try:
        d = datetime(year, month, day, tzinfo=UTC)
    except ValueError:
        return None
    return d.toordinal(), utc_time_of_day_s(float(hour), float(minute), float(second), float(ns))  # type: ignore[return-value]


MAX_REJECTS_KEPT = 20


def read_mti_capture(path: str | Path, *, rate_hz: float) -> MtiCapture:
    """The samples of a raw Xbus capture, as the driver would have read them. ``rate_hz``: the output rate when
    the capture holds no SetOutputConfiguration (the config's ``sensors.ahrs.rate_hz``)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise TrialInputError(f"{p}: cannot read the MTi capture: {e.strerror}") from None
    # the frames as XbusStreamDecoder finds them, the runs of MTData2 alike as one matrix (xbus_bulk)
    cap = split_capture(data)
    frames = cap.frames
    if not cap.n_frames:
        what = ("it is text (an NMEA log, or an MT Manager export without its '//' header and column line?)"
                if _looks_like_text(data)
                else f"{len(data)} bytes without a whole frame")
        raise TrialInputError(f"{p}: byte 0: expected a raw Xbus capture (frames FA FF MID LEN ... checksum) from "
                              f"the MTi; {what}")
    config: list[tuple[int, int]] = []
    for f in frames:
        if f.mid in (MID.SET_OUTPUT_CONFIGURATION_ACK, MID.SET_OUTPUT_CONFIGURATION) and not config:
            try:
                config = [(int(x), int(r)) for x, r in decode_output_configuration(f.data)]
            except XbusError as e:
                raise TrialInputError(f"{p}: byte {f.offset}: output configuration unreadable: {e}") from None
    rate, source = float(rate_hz), "config"
    conf_rates = [r for x, r in config if (x & XDI_TYPE_MASK) == DataId.SAMPLE_TIME_FINE and r != OUTPUT_RATE_MAX]
    if conf_rates:
        rate, source = float(conf_rates[0]), "capture"
    if not (math.isfinite(rate) and rate > 0):
        raise TrialInputError(f"{p}: output rate {rate!r} Hz: a positive rate is expected")
    # as drivers.mti.MtiDevice builds it: the counter cross-check needs the message period
    unwrapper = SampleTimeUnwrapper(period_ticks=round(SAMPLE_TIME_FINE_HZ / rate))
    out = MtiCapture(path=p, samples=[], rate_hz=rate, rate_source=source, output_config=config,
                     utc_of_day_s=[], utc_date=None)
    # the rows of the configured layout in bulk (tools.trials.xbus_bulk: the driver's values to the bit), the
    # other payloads one by one through the driver's generic decoder; every sample placed in stream order
    bulk = bulk_samples(cap.payloads, cap.template) if len(cap.payloads) else None
    day0: int | None = None  # the first valid UtcTime's day (days since 0001-01-01)
    # the samples in stream order, as columns: each bulk stretch's rows, and the runs of samples the generic
    # decoder gave between them (``one``, turned into columns when a stretch comes)
    parts: list[ImuColumns] = []
    utc_parts: list[np.ndarray] = []
    one: list[ImuSample] = []
    one_utc: list[float] = []

    def utc_of_day(day: int, tod: float) -> float:
        nonlocal day0
        if day0 is None:
            day0 = day
            out.utc_date = date.fromordinal(day).isoformat()
        return (day - day0) * _DAY_S + tod

    def flush_one() -> None:
        if one:
            parts.append(ImuColumns.of(one))
            utc_parts.append(np.array(one_utc, dtype=np.float64))
            one.clear()
            one_utc.clear()

    mt = cap.mt
    # each MTData2 message's bulk row (-1: the generic decoder's), stretches of bulk rows taken at once
    item_rows = (np.array([m if type(m) is int else -1 for m in mt], dtype=np.int64) if mt else
                 np.zeros(0, dtype=np.int64))
    if bulk is not None:
        item_rows = np.where(item_rows >= 0, bulk.row[np.maximum(item_rows, 0)], -1)
    else:
        item_rows[:] = -1
    bulk_at = item_rows >= 0
    edges = np.flatnonzero(np.diff(np.concatenate(([False], bulk_at, [False])).astype(np.int8)))
    stretch_end = dict(zip(edges[0::2].tolist(), edges[1::2].tolist(), strict=True))
    i = 0
    while i < len(mt):
        item = mt[i]
        end = stretch_end.get(i)
        if end is not None:
            # a stretch of rows decoded in bulk: placed on the timeline at once (the unwrapper's unwrap_many)
            b = bulk
            assert b is not None
            seg = item_rows[i:end]
            r0 = int(seg[0])
            rows_of: slice | np.ndarray = (slice(r0, r0 + len(seg)) if int(seg[-1]) - r0 == len(seg) - 1
                                           else seg)  # consecutive rows (always, from split_capture): a slice
            cols = b.imu.take(rows_of)
            stf = cols.sample_time_fine
            times = unwrapper.unwrap_many(stf.tolist(), None if b.counter is None else b.counter[rows_of].tolist())
            flush_one()
            parts.append(replace(cols, t_s=np.array(times, dtype=np.float64)))
            if b.utc_ordinal is None:
                utc_parts.append(np.full(len(seg), math.nan))
            else:
                day = b.utc_ordinal[rows_of]
                valid = day >= 0
                if day0 is None and valid.any():
                    utc_of_day(int(day[np.argmax(valid)]), 0.0)  # sets day0 and the date
                tod = b.utc_time_of_day_s[rows_of]  # type: ignore[index]
                utc_parts.append(np.where(valid, (day - (day0 if day0 is not None else 0)) * _DAY_S + tod,
                                          math.nan))
            i = end
            continue
        i += 1
        # a payload of another layout (or a row whose packet headers differ): the driver's generic decoder
        f = item if not isinstance(item, int) else XbusFrame(MID.MT_DATA2, cap.payloads[item].tobytes(),
                                                              offset=int(cap.row_offsets[item]))
        try:
            packets = decode_mtdata2(f.data)
            one.append(imu_sample_from_mtdata2(packets, unwrapper))
        except XbusError:
            out.skipped["mti: MTData2 payload without a usable sample"] += 1
            if len(out.rejects) < MAX_REJECTS_KEPT:
                out.rejects.append(("bad_payload", f.offset))
            continue
        raw = next((pk.value for pk in packets if pk.xdi & XDI_TYPE_MASK == UTC_TIME_XDI), None)
        got = _utc_of(raw) if isinstance(raw, bytes) else None
        one_utc.append(math.nan if got is None else utc_of_day(*got))
    flush_one()
    if parts:
        out.samples = ImuColumns.concat(parts)
        out.utc_of_day_s = np.concatenate(utc_parts).tolist()
    if cap.bad_checksum:
        out.skipped["mti: frame with a bad checksum"] = cap.bad_checksum
    if cap.truncated:
        out.skipped["mti: frame cut short"] = cap.truncated
    out.rejects += cap.rejects[:max(MAX_REJECTS_KEPT - len(out.rejects), 0)]
    if not out.samples:
        raise TrialInputError(f"{p}: {cap.n_frames} Xbus frame(s) but no MTData2 sample with SampleTimeFine and an "
                              "orientation (Quaternion or EulerAngles): expected the MTi's measurement output")
    for name, n in (("wraps", unwrapper.wraps), ("jumps", unwrapper.jumps),
                    ("backward_jumps", unwrapper.backward_jumps)):
        if n:
            out.skipped[f"mti: SampleTimeFine {name} (placed by the counter, as the driver does)"] = n
    return out


def _first_bad_line(data: bytes) -> tuple[int, str]:
    """The first line that is not an NMEA sentence the parser takes (1-based), and why."""
    for k, line in enumerate(data.splitlines(), 1):
        if not line.strip():
            continue
        try:
            parse_sentence(line.strip())
        except (ValueError, UnicodeDecodeError) as e:
            return k, str(e)
        else:
            continue
    return 0, ""


# a receive time before each sentence, as loggers write it: Unix seconds or ISO 8601, then a blank, comma,
# semicolon or tab
_RX_COLUMN = re.compile(
    rb"(?m)^[ \t]*(?:\d{4}-\d\d-\d\d[T ][\d:.]+(?:Z|[+-]\d\d:?\d\d)?|\d+(?:\.\d*)?)[ \t,;]+(?=[$!])")


def strip_receive_times(data: bytes) -> tuple[bytes, int]:
    """The log without its receive-time column (fixes are placed by their UTC), and the lines that had one."""
    return _RX_COLUMN.subn(b"", data)


GPS_CLOCK_JUMP_S = 10.0  # a fix's time this far from the last one's, either way, is a jump (a receiver at >= 1 Hz)
_NMEA_TIMED = re.compile(rb"^[$!][A-Z]{2}(?:GGA|RMC),(\d\d)(\d\d)(\d\d(?:\.\d*)?),")


def _hms(utc_of_day_s: float) -> str:
    h, rem = divmod(utc_of_day_s % _DAY_S, 3600.0)
    m, sec = divmod(rem, 60.0)
    return f"{int(h):02d}:{int(m):02d}:{sec:05.2f}"


def _fix_lines(data: bytes, utc_of_day_s: list[float]) -> list[int | None]:
    """The line (1-based) of each fix's first GGA or RMC, found in order by its UTC time of day (for messages:
    the driver's decoder gives fixes, not lines)."""
    found: list[int | None] = []
    lines = data.splitlines()
    at = 0
    for u in utc_of_day_s:
        got = None
        for k in range(at, len(lines)):
            m = _NMEA_TIMED.match(lines[k].lstrip())
            if m and abs(int(m[1]) * 3600 + int(m[2]) * 60 + float(m[3]) - u) < 1e-6:
                got, at = k + 1, k + 1
                break
        found.append(got)
    return found


def read_nmea_log(path: str | Path) -> NmeaLog:
    """The fixes of an NMEA 0183 log, decoded as the driver decodes its port; ``t_s`` = UTC of day (unwrapped
    across midnight from the first fix's day). Fixes without a UTC time, repeated or out of order are skipped
    and counted; so is a fix whose time jumps more than ``GPS_CLOCK_JUMP_S`` and comes back; a jump forward
    that runs on (a gap) is placed as it reads and listed (``clock_steps``); one back that runs on is refused,
    naming its line (``tools.trials.clock``). A receive-time column before the sentences
    (``strip_receive_times``) is dropped."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise TrialInputError(f"{p}: cannot read the NMEA log: {e.strerror}") from None
    data, n_rx = strip_receive_times(data)
    fixes, dec = decode_fixes(data)
    out = NmeaLog(path=p, fixes=[], receive_time_lines=n_rx)
    for k, v in dec.counters.as_dict().items():
        if v and k not in ("sentences", "good", "lines"):
            out.skipped[f"gps: {k.replace('_', ' ')}"] = v
    if not fixes:
        if data[:1] == b"\xfa" or not _looks_like_text(data):
            raise TrialInputError(f"{p}: byte 0: expected an NMEA 0183 log ($GPGGA,...*hh lines); the file is binary "
                                  "(an Xbus capture or a tlog?)")
        line, why = _first_bad_line(data)
        where = f"line {line}: {why}" if line else "no GGA or RMC sentence with a position"
        raise TrialInputError(f"{p}: {where}: expected NMEA 0183 sentences with fixes (GGA, RMC)")
    timed = [fx for fx in fixes if math.isfinite(fx.utc_time_s)]
    if len(timed) < len(fixes):
        out.skipped["gps: fix without a UTC time"] += len(fixes) - len(timed)
    # the UTC time of day followed through midnight, lines out of order and clock jumps (tools.trials.clock)
    lines: list[int | None] | None = None

    def line_of(k: int) -> str:
        nonlocal lines
        if lines is None:
            lines = _fix_lines(data, [fx.utc_time_s for fx in timed])
        got = lines[k]
        return f"line {got}" if got is not None else f"fix {k + 1} (its line not found)"

    # a step back that runs on: the side of it without a valid fix is a receiver's clock before (or after) it
    # had GPS time, dropped and counted; with valid fixes on both sides the log is refused
    start = 0
    steps_back: list[tuple[int, float]] = []
    while True:
        track = follow_clock([fx.utc_time_s for fx in timed[start:]], jump_s=GPS_CLOCK_JUMP_S, day_s=_DAY_S)
        if track.back is None:
            break
        i, j, back = (track.back[0] + start, track.back[1] + start, track.back[2])
        valid_before, valid_after = any(f.valid for f in timed[start:i]), any(f.valid for f in timed[i:])
        where = (f"the GPS's UTC time of day steps back {back:.2f} s, from {_hms(timed[j].utc_time_s)} "
                 f"({line_of(j)}) to {_hms(timed[i].utc_time_s)}, and runs on from there")
        if valid_before and valid_after:
            raise TrialInputError(
                f"{p}: {line_of(i)}: {where}: not a midnight roll-over nor a line out of order (up to "
                f"{GPS_CLOCK_JUMP_S:g} s), with valid fixes on both sides: the fixes after it cannot be placed by "
                "their UTC; expected a clock that runs forward (the log cut before that line imports the part "
                "before it, the part from it another run)")
        steps_back.append((i, -back))
        if not valid_before:
            out.skipped["gps: fix before the clock stepped back (no valid fix on that clock)"] += i - start
            start = i
            continue
        out.skipped["gps: fix after the clock stepped back (no valid fix on that clock)"] += len(timed) - i
        timed = timed[:i]
        track = follow_clock([fx.utc_time_s for fx in timed[start:]], jump_s=GPS_CLOCK_JUMP_S, day_s=_DAY_S)
        break
    if steps_back and len(out.rejects) < MAX_REJECTS_KEPT:
        out.rejects += [("clock stepped back", line_of(k)) for k, _ in steps_back]
    track.steps = [(k + start, d) for k, d in track.steps]
    for k, (fx, status, t) in enumerate(zip(timed[start:], track.status, track.placed, strict=True), start):
        if status == ORDER:
            out.skipped["gps: fix repeated or out of order"] += 1
            continue
        if status == OUTLIER:
            out.skipped["gps: fix off the log's clock (its time jumped and came back)"] += 1
            if len(out.rejects) < MAX_REJECTS_KEPT:
                out.rejects.append(("time jumped and came back", line_of(k)))
            continue
        out.fixes.append(GpsFix(t_s=t, lat_deg=fx.lat_deg, lon_deg=fx.lon_deg, alt_m=fx.alt_m,
                                fix_quality=fx.fix_quality, num_sats=fx.num_sats, hdop=fx.hdop,
                                speed_mps=fx.speed_mps, course_deg=fx.course_deg, utc_time_s=fx.utc_time_s))
    out.clock_steps = [(line_of(k), step) for k, step in sorted([*track.steps, *steps_back])]
    out.midnight_rollovers = len(track.rollovers)
    if not out.fixes:
        raise TrialInputError(f"{p}: {len(fixes)} fix(es) but none with a UTC time: fixes are placed by their UTC")
    return out


def _command(t_s: float, pwm_of: Callable[[int], int], pwm: AutopilotLinkConfig) -> ActuatorCommand | None:
    th, ru, sp = pwm_of(pwm.thruster.channel), pwm_of(pwm.rudder.channel), pwm_of(pwm.stern_plane.channel)
    if not (th and ru and sp):
        return None
    rpm = pwm_to_command(th, pwm.thruster)
    return ActuatorCommand(t_s=t_s, thruster_rpm=rpm, rudder_rad=pwm_to_command(ru, pwm.rudder),
                           stern_plane_rad=pwm_to_command(sp, pwm.stern_plane), thruster_on=rpm != 0.0)


_PYMAVLINK_RESCAN_S = 3 * 24 * 3600.0  # pymavlink's tlog reader looks for another timestamp past a jump this long


def _tlog_clean_scan(p: Path, data: bytes, pwm: AutopilotLinkConfig) -> AutopilotLog | None:
    """``read_autopilot_tlog``'s result through the compiled tlog scan (``drivers.tlogscan``), without a Python
    object per record, when the file is one where pymavlink's reader and the scan read the same records: every
    byte in a record that checks (no damaged stretch, no record cut off), every message id one of pymavlink's
    ardupilotmega dialect's with its CRC extra (pymavlink's BAD_DATA otherwise), the timestamps within
    ``_PYMAVLINK_RESCAN_S`` of each other (pymavlink rescans past a longer jump). None otherwise: the caller
    reads it with pymavlink. The commands, yaw and counts are those of the pymavlink loop (a test holds them
    equal): the timestamps as pymavlink computes them (the 8 bytes times 1e-6), PWM through the same
    ``pwm_to_command``, once per distinct value."""
    scan = scan_tlog(data)
    if scan.bad_stretches or scan.stop != len(data) or scan.ends_in_garbage or not len(scan):
        return None
    ids = np.unique(scan.msgid).tolist()
    if any(i not in apm.mavlink_map or apm.mavlink_map[i].crc_extra != scan_dialect.mavlink_map[i].crc_extra
           for i in ids):
        return None
    t_all = scan.time_us().astype(np.float64) * 1.0e-6  # pymavlink: tusec * 1.0e-6 (tusec below 2**53)
    if float(t_all.max() - t_all.min()) > _PYMAVLINK_RESCAN_S:
        return None
    names = {apm.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: "SERVO_OUTPUT_RAW", apm.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
             apm.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: "ACTUATOR_OUTPUT_STATUS"}
    mine = scan.sysid == pwm.target_sysid
    rows = {k: np.flatnonzero((scan.msgid == k) & mine) for k in names}
    wanted = np.concatenate(list(rows.values()))
    out = AutopilotLog(path=p, commands=[])
    if not len(wanted):
        return out  # nothing of the autopilot's: the caller's refusal, with pymavlink's counts
    day0 = math.floor(float(t_all[int(wanted.min())]) / _DAY_S) * _DAY_S

    def times(msgid: int) -> list[float]:
        return (t_all[rows[msgid]] - day0).tolist()  # ts - day0, as the loop's

    att = rows[apm.MAVLINK_MSG_ID_ATTITUDE]
    if len(att):
        out.yaw_t_s = times(apm.MAVLINK_MSG_ID_ATTITUDE)
        out.yaw_at = scan.start[att].tolist()
        out.yaw_rad = scan.table(apm.MAVLINK_MSG_ID_ATTITUDE, att)["yaw"].astype(np.float64).tolist()
    chans = (pwm.thruster.channel, pwm.rudder.channel, pwm.stern_plane.channel)
    maps = (pwm.thruster, pwm.rudder, pwm.stern_plane)
    at: list[list[int]] = []

    def commands(t: list[float], v: np.ndarray, mtype: str, rows: np.ndarray) -> list[ActuatorCommand]:
        """Commands of the PWM columns ``v`` (records, 3), as ``_command`` makes them; their records' starts
        in ``at``."""
        ok = (v != 0).all(axis=1)
        at.append(scan.start[rows[ok]].tolist())
        if not ok.all():
            out.skipped[f"autopilot: {mtype} without the mapped channels"] += int(np.count_nonzero(~ok))
        conv = [{u: pwm_to_command(u, a) for u in np.unique(v[:, k]).tolist()} for k, a in enumerate(maps)]
        got = []
        for tk, (th, ru, sp) in zip(np.array(t)[ok].tolist(), v[ok].tolist(), strict=True):
            rpm = conv[0][th]
            got.append(ActuatorCommand(t_s=tk, thruster_rpm=rpm, rudder_rad=conv[1][ru],
                                       stern_plane_rad=conv[2][sp], thruster_on=rpm != 0.0))
        return got

    servo = rows[apm.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW]
    if len(servo):
        tab = scan.table(apm.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, servo)
        fields = tab.dtype.names or ()
        v = np.stack([tab[f"servo{n}_raw"].astype(np.int64) if f"servo{n}_raw" in fields
                      else np.zeros(len(servo), dtype=np.int64) for n in chans], axis=1)
        out.commands = commands(times(apm.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW), v, "SERVO_OUTPUT_RAW", servo)
        out.at = at[-1]
    status = rows[apm.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS]
    if len(status):
        act = scan.table(apm.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, status)["actuator"].astype(np.float64).tolist()
        v = np.array([[round(a[n - 1]) if 0 < n <= len(a) and math.isfinite(a[n - 1]) else 0 for n in chans]
                      for a in act], dtype=np.int64).reshape(-1, 3)
        from_status = commands(times(apm.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS), v, "ACTUATOR_OUTPUT_STATUS", status)
        if not out.commands and from_status:
            out.commands, out.at = from_status, at[-1]
            out.source = "ACTUATOR_OUTPUT_STATUS"
        elif from_status:
            out.skipped["autopilot: ACTUATOR_OUTPUT_STATUS (SERVO_OUTPUT_RAW used)"] += len(from_status)
    return out


def read_autopilot_tlog(path: str | Path, pwm: AutopilotLinkConfig) -> AutopilotLog:
    """The actuator commands of a ground-station tlog: each SERVO_OUTPUT_RAW of the autopilot (its system id
    ``pwm.target_sysid``) at its record's UTC, PWM turned into rpm and angles by ``pwm``'s maps; without any
    SERVO_OUTPUT_RAW, its ACTUATOR_OUTPUT_STATUS (the outputs, in PWM microseconds, channel n at index n - 1).
    The ATTITUDE yaw is kept for the offset. A clean file goes through the compiled scan
    (``_tlog_clean_scan``: the same result, a tenth of the time), any other through pymavlink's reader."""
    from pymavlink import mavutil  # drivers (imported above) set MAVLINK20 first

    p = Path(path)
    if not p.is_file():
        raise TrialInputError(f"{p}: no such autopilot log")
    with open(p, "rb") as f:
        head = f.read(16)
    if _looks_like_text(head) or head[:1] == b"\xfa":
        raise TrialInputError(f"{p}: byte 0: expected a ground-station tlog (8-byte time, MAVLink frame); the file "
                              "looks like text or an Xbus capture")
    data = p.read_bytes()
    fast = _tlog_clean_scan(p, data, pwm)
    if fast is not None and fast.commands:
        return fast
    out = AutopilotLog(path=p, commands=[])
    from_status: list[ActuatorCommand] = []
    status_at: list[int] = []
    # the tlog reader itself: mavlink_connection would pick a reader by the file's name (.bin, .log)
    mavutil.set_dialect("ardupilotmega")
    conn = mavutil.mavlogfile(str(p))
    seen: Counter[str] = Counter()
    day0: float | None = None
    wanted = ("SERVO_OUTPUT_RAW", "ATTITUDE", "ACTUATOR_OUTPUT_STATUS")
    try:
        while True:
            m = conn.recv_match()
            if m is None:
                break
            mtype = m.get_type()
            seen[mtype] += 1
            if mtype == "BAD_DATA":
                out.skipped["autopilot: bad MAVLink data"] += 1
                continue
            if mtype not in wanted or m.get_srcSystem() != pwm.target_sysid:
                continue
            ts = float(m._timestamp)
            if day0 is None:
                day0 = math.floor(ts / _DAY_S) * _DAY_S
            t = ts - day0
            if mtype == "ATTITUDE":
                out.yaw_t_s.append(t)
                out.yaw_rad.append(float(m.yaw))
                out.yaw_at.append(conn.f.tell() - TLOG_TIME_LEN - len(m.get_msgbuf()))
                continue
            if mtype == "SERVO_OUTPUT_RAW":
                c = _command(t, lambda n, m=m: int(getattr(m, f"servo{n}_raw", 0) or 0), pwm)
            else:
                act = list(m.actuator)
                c = _command(t, lambda n, a=act: round(a[n - 1]) if 0 < n <= len(a) and math.isfinite(a[n - 1])
                             else 0, pwm)
            if c is None:
                out.skipped[f"autopilot: {mtype} without the mapped channels"] += 1
            elif mtype == "SERVO_OUTPUT_RAW":
                out.commands.append(c)
                out.at.append(conn.f.tell() - TLOG_TIME_LEN - len(m.get_msgbuf()))  # the record's start
            else:
                from_status.append(c)
                status_at.append(conn.f.tell() - TLOG_TIME_LEN - len(m.get_msgbuf()))
    finally:
        conn.close()
    if not out.commands and from_status:
        out.commands, out.at = from_status, status_at
        out.source = "ACTUATOR_OUTPUT_STATUS"
    elif from_status:
        out.skipped["autopilot: ACTUATOR_OUTPUT_STATUS (SERVO_OUTPUT_RAW used)"] += len(from_status)
    if not out.commands:
        found = ", ".join(f"{k} x{v}" for k, v in sorted(seen.items())) or "no MAVLink messages"
        raise TrialInputError(f"{p}: no SERVO_OUTPUT_RAW or ACTUATOR_OUTPUT_STATUS from system {pwm.target_sysid} "
                              f"with channels {pwm.thruster.channel}, {pwm.rudder.channel}, "
                              f"{pwm.stern_plane.channel} (found: {found}): expected the autopilot's servo outputs")
    return out


CSV_TIME_COLUMNS = ("utc_s", "unix_s", "utc")  # seconds of the UTC day, seconds since 1970 (UTC), ISO 8601
CSV_ANGLE_COLUMNS = ("rudder", "stern_plane")  # each as <name>_rad or <name>_deg


def _csv_time(kind: str, text: str) -> float:
    if kind == "utc":
        d = datetime.fromisoformat(text.replace("Z", "+00:00"))
        if d.tzinfo is None:
            d = d.replace(tzinfo=UTC)
        return d.timestamp()
    return float(text)


def read_autopilot_csv(path: str | Path) -> AutopilotLog:
    """The commands of a CSV: a header naming a time column (``CSV_TIME_COLUMNS``), ``rpm``, ``rudder_rad``
    or ``rudder_deg``, ``stern_plane_rad`` or ``stern_plane_deg``, optionally ``thruster_on`` (0 or 1; else
    rpm != 0); one command a row, in force from its time. A row that does not read is skipped and counted
    (its line in ``rejects``)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise TrialInputError(f"{p}: cannot read the commands CSV: {e.strerror}") from None
    rows = list(csv.reader(io.StringIO(text)))
    header_at = next((k for k, r in enumerate(rows) if r and not r[0].lstrip().startswith("#")), None)
    if header_at is None:
        raise TrialInputError(f"{p}: line 1: expected a header row naming the columns (a time column, rpm, "
                              "rudder_rad, stern_plane_rad)")
    names = [c.strip().lower() for c in rows[header_at]]
    line = header_at + 1

    def col(*options: str) -> tuple[int, str] | None:
        return next(((names.index(o), o) for o in options if o in names), None)

    tcol = col(*CSV_TIME_COLUMNS)
    need = {"rpm": col("rpm"), **{a: col(f"{a}_rad", f"{a}_deg") for a in CSV_ANGLE_COLUMNS}}
    missing = [k for k, v in need.items() if v is None]
    if tcol is None or missing:
        what = ([f"a time column ({', '.join(CSV_TIME_COLUMNS)})"] if tcol is None else []) + [
            m if m == "rpm" else f"{m}_rad or {m}_deg" for m in missing]
        raise TrialInputError(f"{p}: line {line}: the header ({', '.join(names)}) lacks {', '.join(what)}: "
                              "expected a CSV of the commands")
    on_col = col("thruster_on")
    out = AutopilotLog(path=p, commands=[], source="CSV", at_unit="line", times_of_day=tcol[1] == "utc_s")
    day0: float | None = None
    for k, r in enumerate(rows[header_at + 1:], header_at + 2):
        if not r or not any(c.strip() for c in r) or r[0].lstrip().startswith("#"):
            continue
        try:
            ts = _csv_time(tcol[1], r[tcol[0]].strip())
            vals = {}
            for key, (i, name) in need.items():  # type: ignore[misc]
                v = float(r[i])
                vals[key] = math.radians(v) if name.endswith("_deg") else v
            on = bool(int(r[on_col[0]])) if on_col is not None else vals["rpm"] != 0.0
        except (ValueError, IndexError):
            out.skipped["autopilot: CSV row unreadable"] += 1
            if len(out.rejects) < MAX_REJECTS_KEPT:
                out.rejects.append(("unreadable row", k))
            continue
        if not all(math.isfinite(v) for v in (ts, *vals.values())):
            out.skipped["autopilot: CSV row with a value not finite"] += 1
            continue
        if tcol[1] == "utc_s":
            t = ts
        else:
            if day0 is None:
                day0 = math.floor(ts / _DAY_S) * _DAY_S
            t = ts - day0
        out.commands.append(ActuatorCommand(t_s=t, thruster_rpm=vals["rpm"], rudder_rad=vals["rudder"],
                                            stern_plane_rad=vals["stern_plane"], thruster_on=on))
        out.at.append(k)
    if not out.commands:
        raise TrialInputError(f"{p}: line {line + 1}: no readable command row after the header")
    return out


DATAFLASH_HEAD = b"\xa3\x95"  # every DataFlash record's first two bytes
_UNIX_1990_S = 631152000.0  # a DataFlash log's clock below this is its boot clock, not GPS time


def read_autopilot_dataflash(path: str | Path, pwm: AutopilotLinkConfig) -> AutopilotLog:
    """The commands of an ArduPilot DataFlash .bin log, read with pymavlink's DFReader: its RCOU records
    (channel n in ``Cn``, PWM microseconds) through ``pwm``'s maps, its ATT yaw for the offset, each at the
    log's GPS time (DFReader's clock from the GPS records' GWk and GMS, less the leap seconds). A log
    without GPS time cannot be put on UTC and is refused. What DFReader skips (bad bytes) is counted."""
    from pymavlink import DFReader  # as mavutil in read_autopilot_tlog: after the drivers set MAVLINK20

    p = Path(path)
    said = io.StringIO()  # DFReader reports what it skips by printing: kept out of the output, counted
    # DFReader's Python indexer, not its C one: the Python one reports each bad byte through sys.stderr,
    # where it is counted; the C one writes to the process's stderr
    fast = os.environ.get("PYMAVLINK_FAST_INDEX")
    os.environ["PYMAVLINK_FAST_INDEX"] = "0"
    try:
        with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
            dfr = DFReader.DFReader_binary(str(p), zero_time_base=False)
    except OSError as e:
        raise TrialInputError(f"{p}: cannot read the DataFlash log: {e.strerror}") from None
    except Exception as e:  # DFReader raises what its parsing meets (struct.error, IndexError, ...)
        raise TrialInputError(f"{p}: byte 0: expected an ArduPilot DataFlash log (records A3 95 type ...), "
                              f"DFReader could not read it: {e}") from None
    finally:
        if fast is None:
            os.environ.pop("PYMAVLINK_FAST_INDEX", None)
        else:
            os.environ["PYMAVLINK_FAST_INDEX"] = fast
    out = AutopilotLog(path=p, commands=[], source="RCOU")
    seen: Counter[str] = Counter()
    day0: float | None = None
    no_gps_time = 0
    try:
        with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
            while True:
                try:
                    m = dfr.recv_match(type=["RCOU", "ATT"])
                except Exception:  # DFReader raises what a damaged record makes its unpacking meet
                    out.skipped["autopilot: DataFlash log unreadable from here on"] += 1
                    out.rejects.append(("DataFlash record unreadable (byte offset)", int(dfr.offset)))
                    break
                if m is None:
                    break
                mtype = m.get_type()
                seen[mtype] += 1
                try:
                    ts = float(m._timestamp)
                    if mtype == "ATT":
                        yaw = math.radians(float(m.Yaw))
                    else:
                        values = {n: int(getattr(m, f"C{n}", 0) or 0) for n in
                                  (pwm.thruster.channel, pwm.rudder.channel, pwm.stern_plane.channel)}
                except (AttributeError, TypeError, ValueError, OverflowError):
                    out.skipped[f"autopilot: {mtype} without its fields (Yaw, Cn) as numbers"] += 1
                    continue
                if not math.isfinite(ts) or ts < _UNIX_1990_S:
                    no_gps_time += 1
                    continue
                if day0 is None:
                    day0 = math.floor(ts / _DAY_S) * _DAY_S
                t = ts - day0
                if mtype == "ATT":
                    if math.isfinite(yaw):
                        out.yaw_t_s.append(t)
                        out.yaw_rad.append(yaw)
                        out.yaw_at.append(int(dfr.offset) - int(m.fmt.len))
                    continue
                c = _command(t, lambda n, v=values: v[n], pwm)
                if c is None:
                    out.skipped["autopilot: RCOU without the mapped channels"] += 1
                else:
                    out.commands.append(c)
                    out.at.append(int(dfr.offset) - int(m.fmt.len))  # DFReader stands after the record
    finally:
        dfr.filehandle.close()
    bad = said.getvalue().count("bad header")
    if bad:
        out.skipped["autopilot: DataFlash bad bytes skipped"] = bad
    if no_gps_time and not out.commands:
        raise TrialInputError(f"{p}: the DataFlash log holds no GPS time (GPS records with GWk and GMS), so its "
                              "clock cannot be put on UTC: expected a log of an autopilot with a GPS fix")
    if not out.commands:
        found = ", ".join(f"{k} x{v}" for k, v in sorted(seen.items())) or "no RCOU or ATT records"
        raise TrialInputError(f"{p}: no RCOU with channels {pwm.thruster.channel}, {pwm.rudder.channel}, "
                              f"{pwm.stern_plane.channel} (found: {found}): expected the autopilot's servo outputs")
    if no_gps_time:
        out.skipped["autopilot: DataFlash record before the GPS time"] = no_gps_time
    return out


AP_CLOCK_JUMP_S = 1.0  # an output this far from the last one's, either way, is a clock jump (outputs at >= 1 Hz)


def follow_autopilot_clock(log: AutopilotLog) -> AutopilotLog:
    """The log's commands through ``tools.trials.clock``: repeated or out of order (back by up to
    ``AP_CLOCK_JUMP_S``; a CSV's, back by any) and clock jumps that come back skipped and counted; a forward
    jump that runs on (a gap in the log, or its clock set ahead) kept and listed in ``clock_steps``; a jump
    back that runs on (a ground station's clock set back, two logs joined) refused, naming where. Its yaw
    records likewise (skipped and counted; a step back among them refused)."""
    where = f"{log.at_unit} "
    kind = "CSV row" if log.source == "CSV" else f"{log.source} record"
    # a CSV's rows are commands as they change, not outputs at a rate: no jump in their spacing, any row back
    # is out of order (and its utc_s are times of day)
    csv_rows = log.source == "CSV"
    track = follow_clock([c.t_s for c in log.commands], jump_s=math.inf if csv_rows else AP_CLOCK_JUMP_S,
                         day_s=_DAY_S if log.times_of_day else None)
    at = log.at if len(log.at) == len(log.commands) else [-1] * len(log.commands)
    if track.back is not None:
        i, j, back = track.back
        raise TrialInputError(
            f"{log.path}: {where}{at[i]}: the log's clock steps back {back:.3f} s from its {kind} at {where}{at[j]} "
            f"and runs on from there (not a {kind} out of order: up to {AP_CLOCK_JUMP_S:g} s): a clock set back or "
            "two logs joined: the outputs after it cannot be placed by their time; expected a clock that runs "
            f"forward (the log cut before {where}{at[i]} imports the part before it)")
    keep = []
    for k, (c, status, t) in enumerate(zip(log.commands, track.status, track.placed, strict=True)):
        if status == ORDER:
            log.skipped[f"autopilot: {kind} repeated or out of order"] += 1
            if len(log.rejects) < MAX_REJECTS_KEPT:
                log.rejects.append(("out of order", at[k]))
            continue
        if status == OUTLIER:
            log.skipped[f"autopilot: {kind} off the log's clock (its time jumped and came back)"] += 1
            if len(log.rejects) < MAX_REJECTS_KEPT:
                log.rejects.append(("time jumped and came back", at[k]))
            continue
        keep.append(k)
        if t != c.t_s:
            log.commands[k] = replace(c, t_s=t)  # a CSV of times of day past midnight
    if len(keep) < len(log.commands):
        log.commands = [log.commands[k] for k in keep]
        log.at = [at[k] for k in keep]
    log.clock_steps = [(at[k], d) for k, d in track.steps]
    if log.yaw_t_s:
        yt = follow_clock(log.yaw_t_s, jump_s=AP_CLOCK_JUMP_S)
        yat = log.yaw_at if len(log.yaw_at) == len(log.yaw_t_s) else [-1] * len(log.yaw_t_s)
        if yt.back is not None:
            i, j, back = yt.back
            raise TrialInputError(
                f"{log.path}: byte {yat[i]}: the log's clock steps back {back:.3f} s from its yaw record at byte "
                f"{yat[j]} and runs on from there: a clock set back or two logs joined; expected a clock that runs "
                f"forward (the log cut before byte {yat[i]} imports the part before it)")
        ok = [k for k, st in enumerate(yt.status) if st == OK]
        if len(ok) < len(log.yaw_t_s):
            log.skipped["autopilot: yaw record out of order or off the log's clock"] += len(log.yaw_t_s) - len(ok)
            log.rejects += [("yaw record off its clock", yat[k]) for k, st in enumerate(yt.status)
                            if st != OK][:max(MAX_REJECTS_KEPT - len(log.rejects), 0)]
            log.yaw_t_s = [log.yaw_t_s[k] for k in ok]
            log.yaw_at = [yat[k] for k in ok]
            log.yaw_rad = [log.yaw_rad[k] for k in ok]
    return log


def read_autopilot_log(path: str | Path, pwm: AutopilotLinkConfig) -> AutopilotLog:
    """The autopilot's commands from a tlog, a DataFlash .bin or a CSV (told apart by their content), through
    ``follow_autopilot_clock``."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            head = f.read(512)
    except OSError as e:
        raise TrialInputError(f"{p}: cannot read the autopilot log: {e.strerror}") from None
    if head.startswith(DATAFLASH_HEAD):
        return follow_autopilot_clock(read_autopilot_dataflash(p, pwm))
    if _looks_like_text(head) and not head.lstrip().startswith(b"$"):
        return follow_autopilot_clock(read_autopilot_csv(p))
    return follow_autopilot_clock(read_autopilot_tlog(p, pwm))
