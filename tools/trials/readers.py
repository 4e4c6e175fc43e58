"""Readers of sea-trial recordings, each through the driver's own decoding path.

- MTi: a raw Xbus capture (the bytes a serial logger records). ``drivers.xbus.XbusStreamDecoder`` finds the
  frames; each MTData2 goes through ``decode_mtdata2`` and ``imu_sample_from_mtdata2`` with a
  ``SampleTimeUnwrapper`` built as ``drivers.mti.MtiDevice`` builds it (the message period from the output
  rate), so samples are placed by SampleTimeFine and PacketCounter exactly as onboard, wraps and gaps
  included. The output rate comes from the capture's SetOutputConfiguration (or its ack) when the logger
  caught the configuration, else from the caller. UtcTime packets (XDI 0x1010), when the device sends
  them, give the UTC of each sample.
- GPS: an NMEA 0183 log, decoded by ``drivers.nmea.decode_fixes`` (the driver's sentence decoder and fix
  combiner); a fix's ``t_s`` is then its UTC time of day, unwrapped across midnight.
- Autopilot: SERVO_OUTPUT_RAW of a ground-station tlog (pymavlink), each record at its ground-station
  UTC; PWM to rpm and angles by the config's PWM maps (``drivers.autopilot.pwm_to_command``). Its ATTITUDE
  yaw, when logged, is kept for estimating the clock offset (``tools.trials.offset``).

Each reader refuses a file it cannot use with a ``TrialInputError`` naming the file, where (byte or line)
and what was expected; what it skips inside a usable file is counted by reason (``skipped``).
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from drivers.autopilot import pwm_to_command
from drivers.nmea import decode_fixes, parse_sentence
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
    XbusStreamDecoder,
    decode_mtdata2,
    decode_output_configuration,
    imu_sample_from_mtdata2,
)
from tools.errors import InputError

UTC_TIME_XDI = 0x1010  # MTData2 UtcTime: ns u32, year u16, month, day, hour, minute, second, flags u8
_UTC_TIME = struct.Struct(">IHBBBBBB")
_UTC_VALID_TIME_OF_DAY = 0x02
_DAY_S = 86400.0


class TrialInputError(InputError):
    """A recording the importer cannot use: the message names the file, the byte or line, what was expected."""


@dataclass
class MtiCapture:
    path: Path
    samples: list[ImuSample]
    rate_hz: float
    rate_source: str  # "capture" (its SetOutputConfiguration) or "config"
    output_config: list[tuple[int, int]]  # (XDI, rate) as configured, empty when the capture lacks it
    utc_of_day_s: list[float]  # per sample: UtcTime as seconds of the first sample's UTC day (NaN: none)
    utc_date: str | None  # the first valid UtcTime's date, ISO
    skipped: Counter[str] = field(default_factory=Counter)
    rejects: list[tuple[str, int]] = field(default_factory=list)  # (reason, byte offset), the first few


@dataclass
class NmeaLog:
    path: Path
    fixes: list[GpsFix]  # t_s = UTC seconds from midnight of the first fix's day (unwrapped)
    skipped: Counter[str] = field(default_factory=Counter)


@dataclass
class AutopilotLog:
    path: Path
    commands: list[ActuatorCommand]  # t_s = UTC seconds from midnight of the first record's day
    skipped: Counter[str] = field(default_factory=Counter)
    yaw_t_s: list[float] = field(default_factory=list)  # ATTITUDE records, on the commands' timeline
    yaw_rad: list[float] = field(default_factory=list)  # their yaw (NED, clockwise from north)


def _looks_like_text(data: bytes) -> bool:
    head = data[:512]
    return bool(head) and sum(32 <= b < 127 or b in (9, 10, 13) for b in head) >= 0.95 * len(head)


def _utc_of(raw: bytes) -> tuple[datetime, float] | None:
    if len(raw) != _UTC_TIME.size:
        return None
    ns, year, month, day, hour, minute, second, flags = _UTC_TIME.unpack(raw)
    if not flags & _UTC_VALID_TIME_OF_DAY:
        return None
    try:
        d = datetime(year, month, day, tzinfo=UTC)
    except ValueError:
        return None
    return d, hour * 3600.0 + minute * 60.0 + second + ns * 1e-9


MAX_REJECTS_KEPT = 20


def read_mti_capture(path: str | Path, *, rate_hz: float) -> MtiCapture:
    """The samples of a raw Xbus capture, as the driver would have read them. ``rate_hz``: the output rate when
    the capture holds no SetOutputConfiguration (the config's ``sensors.ahrs.rate_hz``)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise TrialInputError(f"{p}: cannot read the MTi capture: {e.strerror}") from None
    dec = XbusStreamDecoder(keep_rejects=True)
    frames = [*dec.feed(data), *dec.finish()]
    if not frames:
        what = ("it is text (an NMEA log or an MT Manager export?)" if _looks_like_text(data)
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
    day0: datetime | None = None
    for f in frames:
        if f.mid != MID.MT_DATA2:
            continue
        try:
            packets = decode_mtdata2(f.data)
            s = imu_sample_from_mtdata2(packets, unwrapper)
        except XbusError:
            out.skipped["mti: MTData2 payload without a usable sample"] += 1
            if len(out.rejects) < MAX_REJECTS_KEPT:
                out.rejects.append(("bad_payload", f.offset))
            continue
        utc = math.nan
        for pk in packets:
            if pk.xdi & XDI_TYPE_MASK == UTC_TIME_XDI and isinstance(pk.value, bytes):
                got = _utc_of(pk.value)
                if got is not None:
                    if day0 is None:
                        day0 = got[0]
                        out.utc_date = day0.date().isoformat()
                    utc = (got[0] - day0).days * _DAY_S + got[1]
                break
        out.samples.append(s)
        out.utc_of_day_s.append(utc)
    c = dec.counters
    if c.bad_checksum:
        out.skipped["mti: frame with a bad checksum"] = c.bad_checksum
    if c.truncated:
        out.skipped["mti: frame cut short"] = c.truncated
    for kind, offset, _raw in dec.rejects[:MAX_REJECTS_KEPT - len(out.rejects)]:
        out.rejects.append((kind, offset))
    if not out.samples:
        raise TrialInputError(f"{p}: {len(frames)} Xbus frame(s) but no MTData2 sample with SampleTimeFine and an "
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


def read_nmea_log(path: str | Path) -> NmeaLog:
    """The fixes of an NMEA 0183 log, decoded as the driver decodes its port; ``t_s`` = UTC of day (unwrapped
    across midnight from the first fix's day). Fixes without a UTC time, repeated or out of order are skipped
    and counted."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise TrialInputError(f"{p}: cannot read the NMEA log: {e.strerror}") from None
    fixes, dec = decode_fixes(data)
    out = NmeaLog(path=p, fixes=[])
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
    day = 0.0
    last = math.nan
    for fx in fixes:
        if not math.isfinite(fx.utc_time_s):
            out.skipped["gps: fix without a UTC time"] += 1
            continue
        if math.isfinite(last) and fx.utc_time_s + day < last - _DAY_S / 2:
            day += _DAY_S  # past midnight
        t = fx.utc_time_s + day
        if math.isfinite(last) and t <= last:
            out.skipped["gps: fix repeated or out of order"] += 1
            continue
        last = t
        out.fixes.append(GpsFix(t_s=t, lat_deg=fx.lat_deg, lon_deg=fx.lon_deg, alt_m=fx.alt_m,
                                fix_quality=fx.fix_quality, num_sats=fx.num_sats, hdop=fx.hdop,
                                speed_mps=fx.speed_mps, course_deg=fx.course_deg, utc_time_s=fx.utc_time_s))
    if not out.fixes:
        raise TrialInputError(f"{p}: {len(fixes)} fix(es) but none with a UTC time: fixes are placed by their UTC")
    return out


def read_autopilot_tlog(path: str | Path, pwm: AutopilotLinkConfig) -> AutopilotLog:
    """The actuator commands of a ground-station tlog: each SERVO_OUTPUT_RAW of the autopilot (its system id
    ``pwm.target_sysid``) at its record's UTC, PWM turned into rpm and angles by ``pwm``'s maps."""
    from pymavlink import mavutil  # drivers (imported above) set MAVLINK20 first

    p = Path(path)
    if not p.is_file():
        raise TrialInputError(f"{p}: no such autopilot log")
    head = p.read_bytes()[:16]
    if _looks_like_text(head) or head[:1] == b"\xfa":
        raise TrialInputError(f"{p}: byte 0: expected a ground-station tlog (8-byte time, MAVLink frame); the file "
                              "looks like text or an Xbus capture")
    out = AutopilotLog(path=p, commands=[])
    conn = mavutil.mavlink_connection(str(p), dialect="ardupilotmega")
    seen: Counter[str] = Counter()
    day0: float | None = None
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
            if mtype not in ("SERVO_OUTPUT_RAW", "ATTITUDE") or m.get_srcSystem() != pwm.target_sysid:
                continue
            ts = float(m._timestamp)
            if day0 is None:
                day0 = math.floor(ts / _DAY_S) * _DAY_S
            t = ts - day0
            if mtype == "ATTITUDE":
                out.yaw_t_s.append(t)
                out.yaw_rad.append(float(m.yaw))
                continue

            def ch(n: int, m: object = m) -> int:
                return int(getattr(m, f"servo{n}_raw", 0) or 0)

            th, ru, sp = ch(pwm.thruster.channel), ch(pwm.rudder.channel), ch(pwm.stern_plane.channel)
            if not (th and ru and sp):
                out.skipped["autopilot: SERVO_OUTPUT_RAW without the mapped channels"] += 1
                continue
            rpm = pwm_to_command(th, pwm.thruster)
            out.commands.append(ActuatorCommand(t_s=t, thruster_rpm=rpm, rudder_rad=pwm_to_command(ru, pwm.rudder),
                                                stern_plane_rad=pwm_to_command(sp, pwm.stern_plane),
                                                thruster_on=rpm != 0.0))
    finally:
        conn.close()
    if not out.commands:
        found = ", ".join(f"{k} x{v}" for k, v in sorted(seen.items())) or "no MAVLink messages"
        raise TrialInputError(f"{p}: no SERVO_OUTPUT_RAW from system {pwm.target_sysid} with channels "
                              f"{pwm.thruster.channel}, {pwm.rudder.channel}, {pwm.stern_plane.channel} "
                              f"(found: {found}): expected the autopilot's servo outputs")
    return out
