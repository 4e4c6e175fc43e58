"""Sea-trial recordings for the importer's tests, made by the emulators' own encoders: an MTi capture as the
MTi emulator streams it (with UtcTime packets added, as an MTi with a GNSS time source sends them), the GPS
emulator's NMEA, and a ground-station tlog of SERVO_OUTPUT_RAW."""

from __future__ import annotations

import math
import struct
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from app.config import load_config
from drivers.autopilot import command_to_pwm
from drivers.vocab.geo import Origin
from drivers.xbus import IMU_XDIS, MID, ImuFrameEncoder, encode_frame, encode_output_configuration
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
