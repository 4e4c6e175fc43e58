"""Sea-trial recordings for the importer's tests, made by the emulators' own encoders: an MTi capture as the
MTi emulator streams it (with UtcTime packets added, as an MTi with a GNSS time source sends them), the GPS
emulator's NMEA, a ground-station tlog of SERVO_OUTPUT_RAW, and MT Manager's ASCII export of an MTi capture."""

from __future__ import annotations

import math
import struct
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from app.config import load_config
from drivers.autopilot import command_to_pwm
from drivers.vocab.geo import Origin
from drivers.vocab.messages import GpsFix, ImuSample
from drivers.xbus import (
    IMU_XDIS,
    MID,
    DataId,
    ImuFrameEncoder,
    XbusStreamDecoder,
    decode_mtdata2,
    encode_frame,
    encode_output_configuration,
    euler_zyx_from_quat,
    quat_from_euler_zyx,
)
from sim.gps_emulator import GpsEmulator, synthetic_fixes
from sim.mti_emulator import synthetic_samples

DAY = datetime(2024, 6, 1, tzinfo=UTC)
MTI_T0_S = 1000.0  # the MTi's clock at the capture's first sample
UTC0_S = 36000.0  # 10:00:00 UTC at that sample
OFFSET_S = UTC0_S - MTI_T0_S  # UTC of day at the MTi's clock zero


def utc_packet(utc_of_day_s: float) -> bytes:
    secs = math.floor(utc_of_day_s)
    ns = round((utc_of_day_s - secs) * 1e9)
    h, rem = divmod(int(secs), 3600)
    m, s = divmod(rem, 60)
    return struct.pack(">HBIHBBBBBB", 0x1010, 12, ns, DAY.year, DAY.month, DAY.day, h, m, s, 0x07)


def mti_bytes(n: int, rate_hz: float, *, utc: bool, config_head: bool) -> tuple[bytes, list[Any]]:
    enc = ImuFrameEncoder(IMU_XDIS)  # what the MTi emulator (and the SITL) streams
    src = [s for s, _ in zip(synthetic_samples(rate_hz, t0_s=MTI_T0_S), range(n), strict=False)]
    out = bytearray()
    if config_head:
        out += encode_frame(MID.SET_OUTPUT_CONFIGURATION_ACK,
                            encode_output_configuration([(x, int(rate_hz)) for x in IMU_XDIS]))
    for k, s in enumerate(src):
        frame = enc.encode(s, packet_counter=k)
        if utc:
            frame = encode_frame(MID.MT_DATA2, frame[4:-1] + utc_packet(OFFSET_S + s.t_s))
        out += frame
    return bytes(out), src


def nmea_bytes(origin: Origin, n: int, utc_start_s: float) -> tuple[bytes, list[Any]]:
    emu = GpsEmulator("/nonexistent/gps-import", day=DAY.date())  # encode only: the pty is never opened
    src = [f for f, _ in zip(synthetic_fixes(origin, 1.0, utc_start_s), range(n), strict=False)]
    return b"".join(emu.encode(f) for f in src), src


def servo_tlog(path: Path, t_utc_of_day_s: list[float], rudder_rad: float, rpm: float) -> None:
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    ap = load_config().links.autopilot
    mav = mav2.MAVLink(None, srcSystem=ap.target_sysid, srcComponent=1)
    pwm = [0] * 8
    pwm[ap.thruster.channel - 1] = command_to_pwm(rpm, ap.thruster)
    pwm[ap.rudder.channel - 1] = command_to_pwm(rudder_rad, ap.rudder)
    pwm[ap.stern_plane.channel - 1] = command_to_pwm(0.0, ap.stern_plane)
    with open(path, "wb") as f:
        for t in t_utc_of_day_s:
            us = round((DAY.timestamp() + t) * 1e6)
            msg = mav2.MAVLink_servo_output_raw_message(round(t * 1e6) & 0xFFFFFFFF, 0, *pwm)
            f.write(struct.pack(">Q", us) + msg.pack(mav))
            hb = mav2.MAVLink_heartbeat_message(12, 3, 0, 0, 4, 3)
            f.write(struct.pack(">Q", us + 1000) + hb.pack(mav))


def write_trial(tmp_path: Path) -> dict[str, Any]:
    """A 30 s trial in tmp_path: mti.bin (UtcTime, configuration at its head), gps.nmea (1 Hz, from 0.5 s before
    the MTi's first sample), gcs.tlog (SERVO_OUTPUT_RAW at 10 Hz: rudder 0.1 rad, 600 rpm); and the sources."""
    origin = Origin(43.1, 5.9, 0.0)
    mti, src = mti_bytes(3000, 100.0, utc=True, config_head=True)
    nmea, fixes = nmea_bytes(origin, 32, UTC0_S - 0.5)  # starts before the MTi: one fix outside
    (tmp_path / "mti.bin").write_bytes(mti)
    (tmp_path / "gps.nmea").write_bytes(nmea)
    servo_tlog(tmp_path / "gcs.tlog", [UTC0_S - 0.2 + 0.1 * k for k in range(305)], 0.1, 600.0)
    return {"dir": tmp_path, "src": src, "fixes": fixes}


def turning_trial(tmp_path: Path, seed: int, offset_s: float, *, duration_s: float = 600.0,
                  course_noise_deg: float = 0.5, attitude: bool = False,
                  autopilot_clock_ahead_s: float = 0.0) -> dict[str, Any]:
    """A trial of legs and turns (random, seeded) and no UtcTime, the clocks ``offset_s`` apart (the UTC of day
    at the MTi's zero): mti.bin (100 Hz from ``MTI_T0_S``), gps.nmea (1 Hz on whole UTC seconds, from 20 s
    before the MTi to 20 s after, course noise ``course_noise_deg`` rms), gcs.tlog (SERVO_OUTPUT_RAW at 10 Hz;
    with ``attitude``, ATTITUDE at 10 Hz too, its yaw 0.05 rad off the MTi's, the records 0..5 ms late as a
    ground station stamps them; the ground station's clock ``autopilot_clock_ahead_s`` ahead of UTC)."""
    from pymavlink.dialects.v20 import ardupilotmega as mav2  # as in servo_tlog

    rng = np.random.default_rng(seed)
    # the rate: straight legs of 15..45 s, turns of 45..180 deg either way at 6..12 deg/s, ramped over 2 s
    t_lo, t_hi = MTI_T0_S - 30.0, MTI_T0_S + duration_s + 30.0
    grid = np.arange(t_lo, t_hi, 0.01)
    r_grid = np.zeros_like(grid)
    t_at = t_lo + rng.uniform(5.0, 15.0)
    while t_at < t_hi:
        rate_max = math.radians(rng.uniform(6.0, 12.0)) * rng.choice((-1.0, 1.0))
        turn_s = math.radians(rng.uniform(45.0, 180.0)) / abs(rate_max) + 2.0  # the ramps take 1 s of the angle
        x = grid - t_at
        r_grid += rate_max * np.clip(np.minimum(x, turn_s - x) / 2.0, 0.0, 1.0)
        t_at += turn_s + rng.uniform(15.0, 45.0)
    psi_grid = np.cumsum(r_grid) * 0.01

    def heading(t: np.ndarray) -> np.ndarray:
        return np.interp(t, grid, psi_grid)

    def rate(t: float) -> float:
        return float(np.interp(t, grid, r_grid))

    g = 9.80665
    n = round(duration_s * 100)
    t_mti = MTI_T0_S + np.arange(n) / 100.0
    psi = heading(t_mti)
    enc = ImuFrameEncoder(IMU_XDIS)
    out = bytearray()
    for k in range(n):
        h = math.remainder(float(psi[k]), 2 * math.pi)
        s = ImuSample(t_s=float(t_mti[k]), quat_wxyz=quat_from_euler_zyx(0.0, 0.0, h), roll_rad=0.0, pitch_rad=0.0,
                      heading_rad=h, gyro_frd_radps=(0.0, 0.0, rate(float(t_mti[k]))),
                      accel_frd_mps2=(0.0, 0.0, -g), mag_frd=(0.35 * math.cos(h), -0.35 * math.sin(h), 0.42),
                      packet_counter=k)
        out += enc.encode(s, packet_counter=k)
    (tmp_path / "mti.bin").write_bytes(bytes(out))
    origin = Origin(43.1, 5.9, 0.0)
    speed = 1.5
    u0 = math.ceil(MTI_T0_S + offset_s - 20.0)
    u_fix = np.arange(u0, MTI_T0_S + offset_s + duration_s + 20.0, 1.0)
    t_dense = np.arange(u_fix[0] - offset_s, u_fix[-1] - offset_s + 0.01, 0.01)
    ps = heading(t_dense)
    north = np.cumsum(speed * np.cos(ps)) * 0.01
    east = np.cumsum(speed * np.sin(ps)) * 0.01
    emu = GpsEmulator("/nonexistent/gps-import", day=DAY.date())
    nmea = bytearray()
    for u in u_fix:
        i = min(round((u - offset_s - t_dense[0]) / 0.01), len(t_dense) - 1)
        lat, lon = origin.to_geodetic(float(north[i]), float(east[i]))
        course = math.degrees(float(heading(np.array([u - offset_s]))[0])) + rng.normal(0.0, course_noise_deg)
        nmea += emu.encode(GpsFix(t_s=0.0, lat_deg=lat, lon_deg=lon, alt_m=0.0, fix_quality=1, num_sats=9, hdop=0.9,
                                  speed_mps=speed, course_deg=course % 360.0, utc_time_s=float(u) % 86400.0))
    (tmp_path / "gps.nmea").write_bytes(bytes(nmea))
    ap = load_config().links.autopilot
    mav = mav2.MAVLink(None, srcSystem=ap.target_sysid, srcComponent=1)
    pwm = [0] * 8
    pwm[ap.thruster.channel - 1] = command_to_pwm(600.0, ap.thruster)
    pwm[ap.rudder.channel - 1] = command_to_pwm(0.0, ap.rudder)
    pwm[ap.stern_plane.channel - 1] = command_to_pwm(0.0, ap.stern_plane)
    with open(tmp_path / "gcs.tlog", "wb") as f:
        for u in np.arange(u_fix[0], u_fix[-1], 0.1):
            us = round((DAY.timestamp() + u + autopilot_clock_ahead_s) * 1e6)
            f.write(struct.pack(">Q", us) + mav2.MAVLink_servo_output_raw_message(0, 0, *pwm).pack(mav))
            if attitude:
                yaw = math.remainder(float(heading(np.array([u - offset_s]))[0]) + 0.05, 2 * math.pi)
                late = round(rng.uniform(0.0, 5e3))
                f.write(struct.pack(">Q", us + late)
                        + mav2.MAVLink_attitude_message(0, 0.0, 0.0, yaw, 0.0, 0.0, 0.0).pack(mav))
    return {"dir": tmp_path, "offset_s": offset_s}


_GPS_EPOCH_UNIX_S = 315964800  # 1980-01-06
_LEAP_S = 18  # GPS - UTC


def dataflash_bin(path: Path, t_utc_of_day_s: list[float], pwm_us: dict[int, int], yaw_deg: list[float] | None = None,
                  *, gps_time: bool = True) -> None:
    """A minimal ArduPilot DataFlash log as DFReader reads it: FMT records (ArduPilot's layout: type, length,
    name, format, columns), then per time a GPS record (GWk, GMS; with ``gps_time``), an RCOU (C1..C14 from
    ``pwm_us``, channel -> microseconds) and, with ``yaw_deg``, an ATT; the boot clock TimeUS from 5 s."""
    def fmt(type_id: int, name: str, form: str, cols: str) -> bytes:
        length = 3 + struct.calcsize("<" + form.replace("n", "4s").replace("N", "16s").replace("Z", "64s"))
        return b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", type_id, length, name.encode(), form.encode(),
                                             cols.encode())

    out = bytearray(fmt(0x80, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns"))
    out += fmt(130, "GPS", "QBIH", "TimeUS,Status,GMS,GWk")
    out += fmt(131, "RCOU", "Q" + "H" * 14, "TimeUS," + ",".join(f"C{k}" for k in range(1, 15)))
    out += fmt(132, "ATT", "Qffffff", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw")
    boot_unix_s = DAY.timestamp() + t_utc_of_day_s[0] - 5.0
    for k, t in enumerate(t_utc_of_day_s):
        unix = DAY.timestamp() + t
        time_us = round((unix - boot_unix_s) * 1e6)
        gps = unix - _GPS_EPOCH_UNIX_S + _LEAP_S
        week, ms = (int(gps // 604800), round((gps % 604800) * 1000)) if gps_time else (0, 0)
        out += b"\xa3\x95" + struct.pack("<BQBIH", 130, time_us, 3 if gps_time else 0, ms, week)
        out += b"\xa3\x95" + struct.pack("<BQ14H", 131, time_us, *(pwm_us.get(c, 0) for c in range(1, 15)))
        if yaw_deg is not None:
            out += b"\xa3\x95" + struct.pack("<BQ6f", 132, time_us, 0, 0, 0, 0, 0, yaw_deg[k])
    path.write_bytes(bytes(out))


MT_MANAGER_HEADER = ("// Start Time: Unknown", "// Update Rate: 100.0Hz", "// Filter Profile: general (39.1)",
                     "// Option Flags: AHS Disabled ICC Disabled", "// Firmware Version: 1.8.2")


def mt_manager_text(mti: bytes, *, sep: str = "\t", decimals: int = 6, euler: bool = False,
                    header: tuple[str, ...] = MT_MANAGER_HEADER) -> str:
    """MT Manager's ASCII export of a raw Xbus capture's MTData2 messages, as MT Manager writes it: the ``//``
    header, the column line, one line per message with its values printed to ``decimals`` (the device's frame
    and units, as sent); ``euler``: the orientation as Roll, Pitch, Yaw (deg) instead of the quaternion."""
    cols = ["PacketCounter", "SampleTimeFine"]
    utc_cols = ["UTC_Nano", "UTC_Year", "UTC_Month", "UTC_Day", "UTC_Hour", "UTC_Minute", "UTC_Second", "UTC_Valid"]
    vec = {DataId.ACCELERATION: "Acc", DataId.RATE_OF_TURN: "Gyr", DataId.MAGNETIC_FIELD: "Mag"}
    rows = []
    have_utc = False
    for f in XbusStreamDecoder().feed(mti):
        if f.mid != MID.MT_DATA2:
            continue
        by = {p.xdi & 0xFFF0: p.value for p in decode_mtdata2(f.data)}
        row = {"PacketCounter": f"{by[DataId.PACKET_COUNTER]:05d}", "SampleTimeFine": str(by[DataId.SAMPLE_TIME_FINE])}
        if 0x1010 in by:
            have_utc = True
            row.update(zip(utc_cols, (str(v) for v in struct.unpack(">IHBBBBBB", by[0x1010])), strict=True))
        if euler:
            # the MTi's own Euler output: ZYX of its quaternion, in its local frame (ENU here), deg
            rpy = euler_zyx_from_quat(by[DataId.QUATERNION])
            row.update(zip(("Roll", "Pitch", "Yaw"), (f"{math.degrees(a):.{decimals}f}" for a in rpy), strict=True))
        else:
            row.update((f"Quat_q{k}", f"{v:.{decimals}f}") for k, v in enumerate(by[DataId.QUATERNION]))
        for t, name in vec.items():
            row.update((f"{name}_{ax}", f"{v:.{decimals}f}") for ax, v in zip("XYZ", by[t], strict=True))
        row.update((f"FreeAcc_{ax}", f"{v:.{decimals}f}")
                   for ax, v in zip("ENU", by[DataId.FREE_ACCELERATION], strict=True))
        row["StatusWord"] = str(by[DataId.STATUS_WORD])
        rows.append(row)
    names = cols + (utc_cols if have_utc else []) + (["Roll", "Pitch", "Yaw"] if euler else
                                                     [f"Quat_q{k}" for k in range(4)])
    names += [f"{n}_{ax}" for n in vec.values() for ax in "XYZ"] + [f"FreeAcc_{ax}" for ax in "ENU"] + ["StatusWord"]
    lines = [*header, sep.join(names)] + [sep.join(r.get(n, "") for n in names) for r in rows]
    return "\n".join(lines) + "\n"
