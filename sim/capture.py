"""What a boat's logger would have recorded of a SITL run (``python -m sim.sitl --capture``): the recordings a
crew brings back from a sea trial made without the app, for ``hrc-auv import`` (docs/sea-trial-data.md).

In ``OUT/capture/``:

- ``mti.xbus``: the MTi's byte stream as the emulator wrote it to the pty (a serial logger on the line), the
  configuration replies, the WakeUp and the MTData2 frames alike; bytes the pty would not take were not sent,
  and are not here either.
- ``gps.nmea``: the GPS's NMEA as written to its pty (GGA, RMC, VTG each epoch).
- ``autopilot.tlog``: a ground station's tlog of the autopilot's side: SERVO_OUTPUT_RAW at
  ``links.autopilot.emulator.telemetry_rate_hz`` and ATTITUDE at ``...emulator.attitude_rate_hz`` (the rates
  of ArduSub's RC_CHAN and EXTRA1 streams), from the autopilot's system id; each record stamped with the
  ground station's clock (8-byte big-endian microseconds since 1970), the message's own time fields on the
  autopilot's boot clock.
- ``autopilot.bin``: an ArduPilot DataFlash log with what ``pymavlink.DFReader`` needs to read RCOU and ATT
  back (ArduPilot's documented format: records ``A3 95 type payload``, the FMT records first, each defining a
  type's name, struct format and columns), RCOU and ATT at ``...emulator.dataflash_rate_hz`` (ArduSub's 10 Hz
  logging loop) and GPS records (GMS, GWk: GPS time) at the autopilot's GPS rate, which DFReader puts the
  boot clock (TimeUS) on GPS time with.

The clocks, as real devices' are (``CaptureClocks``, in the SITL's summary): the MTi's SampleTimeFine zero
is the SITL's t = 0 (the app's timeline; its bytes are the app's), and it was switched on at a UTC of day the
seed picks ``mti_zero_after_s`` seconds past ``sensors.gps.utc_start_s``: the GPS's UTC is moved by that much
(in the NMEA the app reads too, which places fixes by its own clock estimate and is unaffected). The
autopilot booted ``autopilot_boot_s`` (from the seed) before the MTi's zero: its TimeUS, time_boot_ms and
time_usec run from there; its GPS time is UTC plus the leap seconds. The ground station's clock is on UTC (a
laptop on NTP: the importer takes one offset, the GPS's and the autopilot's clocks both on UTC). The offsets
are multiples of 10 ms (the MTi's) and 1 ms (the boot clock), so the NMEA's 0.01 s and DataFlash's ms of GPS
time hold them exactly.

The autopilot's own attitude (ATTITUDE, ATT) is the truth's, its yaw with the wave-induced part the MTi sees
too (the hull's motion, ``sim/sensors.py``), without the MTi's compass deviation and noise: an AHRS on the same
hull. Writing is buffered and flushed with the SITL's other outputs.
"""

from __future__ import annotations

import math
import struct
from dataclasses import asdict, dataclass
from datetime import UTC, date, datetime
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav2

CAPTURE_DIR = "capture"
MTI_FILE = "mti.xbus"
GPS_FILE = "gps.nmea"
TLOG_FILE = "autopilot.tlog"
DATAFLASH_FILE = "autopilot.bin"
# the seed's clock offsets: the MTi switched on this long after the GPS's configured UTC start, the autopilot
# booted this long before the MTi (several seconds each, as devices switched on one by one on a boat)
MTI_ZERO_AFTER_S = (3.0, 12.0)
AUTOPILOT_BOOT_S = (20.0, 90.0)
CLOCK_SEED_STREAM = 0xCA97  # the clocks' own generator: the world's is not touched
GPS_EPOCH_UNIX_S = 315964800  # 1980-01-06T00:00:00Z, GPS week 0
GPS_LEAP_S = 18  # GPS time - UTC since 2017 (DFReader subtracts the same)
DAY_S = 86400.0
WEEK_S = 604800
DF_HEAD = b"\xa3\x95"
DF_FMT_TYPE = 0x80
DF_GPS_TYPE, DF_RCOU_TYPE, DF_ATT_TYPE = 130, 131, 132
DF_RCOU_CHANNELS = 14
# ArduPilot's record layouts (libraries/AP_Logger/LogStructure.h): the DFReader format letters, then columns
DF_FORMATS = {
    DF_FMT_TYPE: ("FMT", "BBnNZ", "Type,Length,Name,Format,Columns"),
    DF_GPS_TYPE: ("GPS", "QBBIHBcLLeffffB", "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U"),
    DF_RCOU_TYPE: ("RCOU", "Q" + "H" * DF_RCOU_CHANNELS,
                   "TimeUS," + ",".join(f"C{k}" for k in range(1, DF_RCOU_CHANNELS + 1))),
    DF_ATT_TYPE: ("ATT", "QccccCCCCB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF"),
}
_DF_STRUCT = {"B": "B", "c": "h", "C": "H", "e": "i", "f": "f", "H": "H", "I": "I", "L": "i", "n": "4s",
              "N": "16s", "Q": "Q", "Z": "64s"}
_DF_PACKERS = {t: struct.Struct("<" + "".join(_DF_STRUCT[c] for c in f)) for t, (_, f, _) in DF_FORMATS.items()}
_US = struct.Struct(">Q")
GPS_FIX_3D = 3
GPS_NO_FIX = 1


@dataclass(frozen=True)
class CaptureClocks:
    """The recordings' clocks against the SITL's time ``t`` (the MTi's SampleTimeFine, the app's timeline)."""

    mti_zero_utc_s: float  # UTC of day at the MTi's zero: what ``hrc-auv import --offset-s`` takes
    mti_zero_after_s: float  # of which, past sensors.gps.utc_start_s (from the seed)
    autopilot_boot_s: float  # the autopilot's boot clock (TimeUS) at the MTi's zero (from the seed)
    gcs_clock_minus_utc_s: float  # the ground station's tlog stamps less UTC
    gps_time_minus_utc_s: float  # DataFlash's GPS time less UTC (the leap seconds)
    day: str  # the UTC date of the run (the GPS emulator's RMC date)

    @classmethod
    def from_seed(cls, seed: int, utc_start_s: float, day: date) -> CaptureClocks:
        rng = np.random.default_rng([CLOCK_SEED_STREAM, seed])
        after = round(float(rng.uniform(*MTI_ZERO_AFTER_S)), 2)
        boot = round(float(rng.uniform(*AUTOPILOT_BOOT_S)), 3)
        return cls(mti_zero_utc_s=round(utc_start_s + after, 2), mti_zero_after_s=after, autopilot_boot_s=boot,
                   gcs_clock_minus_utc_s=0.0, gps_time_minus_utc_s=float(GPS_LEAP_S), day=day.isoformat())

    def utc_of_day_s(self, t_s: float) -> float:
        return self.mti_zero_utc_s + t_s

    def unix_us(self, t_s: float) -> int:
        """The UTC at ``t_s`` as microseconds since 1970 (the ms the offsets and the steps are multiples of
        survive the float sum: rounded to the microsecond)."""
        d0 = datetime.fromisoformat(self.day).replace(tzinfo=UTC).timestamp()
        return round((d0 + self.utc_of_day_s(t_s) + self.gcs_clock_minus_utc_s) * 1e6)

    def boot_us(self, t_s: float) -> int:
        return round((self.autopilot_boot_s + t_s) * 1e6)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        secs = self.mti_zero_utc_s % DAY_S
        h, rem = divmod(secs, 3600.0)
        m, s = divmod(rem, 60.0)
        d["mti_zero_utc"] = f"{self.day}T{int(h):02d}:{int(m):02d}:{s:05.2f}Z"
        return d


def dataflash_fmt(type_id: int) -> bytes:
    """The FMT record that defines ``type_id`` (ArduPilot's log_Format: type, length, name[4], format[16],
    labels[64])."""
    name, form, cols = DF_FORMATS[type_id]
    length = len(DF_HEAD) + 1 + _DF_PACKERS[type_id].size
    return DF_HEAD + bytes((DF_FMT_TYPE,)) + _DF_PACKERS[DF_FMT_TYPE].pack(
        type_id, length, name.encode(), form.encode(), cols.encode())


def dataflash_record(type_id: int, *values: Any) -> bytes:
    return DF_HEAD + bytes((type_id,)) + _DF_PACKERS[type_id].pack(*values)


def _cd(rad: float) -> int:
    """Radians as ArduPilot's centidegrees in an int16 (roll, pitch)."""
    return max(-32768, min(32767, round(math.degrees(rad) * 100.0)))


def _cd360(rad: float) -> int:
    """A heading as ArduPilot's wrap_360_cd in a uint16 (ATT's Yaw)."""
    return round(math.degrees(rad) * 100.0) % 36000


class CaptureWriter:
    """The four recordings of one run (module docstring): ``mti_bytes`` and ``gps_bytes`` take what the
    emulators wrote, ``servo``, ``attitude``, ``dataflash_outputs``, ``dataflash_attitude`` and
    ``dataflash_gps`` the autopilot's side at the SITL's time ``t_s``."""

    def __init__(self, folder: Path, clocks: CaptureClocks, autopilot_sysid: int) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.folder = folder
        self.clocks = clocks
        self._mav = mav2.MAVLink(None, srcSystem=autopilot_sysid, srcComponent=1)
        self._files: dict[str, BinaryIO] = {}
        self.counts = {"mti_bytes": 0, "gps_bytes": 0, "servo_output_raw": 0, "attitude": 0, "rcou": 0,
                       "att": 0, "gps_records": 0}
        for name in (MTI_FILE, GPS_FILE, TLOG_FILE, DATAFLASH_FILE):
            self._files[name] = open(folder / name, "wb", buffering=1 << 16)  # noqa: SIM115 (closed in close())
        df = self._files[DATAFLASH_FILE]
        for t in DF_FORMATS:
            df.write(dataflash_fmt(t))

    @property
    def paths(self) -> dict[str, str]:
        return {"mti": str(self.folder / MTI_FILE), "gps": str(self.folder / GPS_FILE),
                "autopilot_tlog": str(self.folder / TLOG_FILE),
                "autopilot_dataflash": str(self.folder / DATAFLASH_FILE)}

    # -- the serial lines --------------------------------------------------------------------------
    def mti_bytes(self, data: bytes) -> None:
        self._files[MTI_FILE].write(data)
        self.counts["mti_bytes"] += len(data)

    def gps_bytes(self, data: bytes) -> None:
        self._files[GPS_FILE].write(data)
        self.counts["gps_bytes"] += len(data)

    # -- the ground station's tlog -----------------------------------------------------------------
    def _tlog(self, t_s: float, msg: Any) -> None:
        self._files[TLOG_FILE].write(_US.pack(self.clocks.unix_us(t_s)) + msg.pack(self._mav))

    def servo(self, t_s: float, pwm: tuple[int, ...]) -> None:
        """SERVO_OUTPUT_RAW of the 16 outputs in force at ``t_s``."""
        self._tlog(t_s, mav2.MAVLink_servo_output_raw_message(self.clocks.boot_us(t_s) & 0xFFFFFFFF, 0,
                                                              *pwm[:16]))
        self.counts["servo_output_raw"] += 1

    def attitude(self, t_s: float, roll_rad: float, pitch_rad: float, heading_rad: float,
                 rates_radps: tuple[float, float, float]) -> None:
        """ATTITUDE (yaw in (-pi, pi], as ArduPilot sends it)."""
        boot_ms = (self.clocks.boot_us(t_s) // 1000) & 0xFFFFFFFF
        yaw = math.remainder(heading_rad, math.tau)
        self._tlog(t_s, mav2.MAVLink_attitude_message(boot_ms, roll_rad, pitch_rad, yaw, *rates_radps))
        self.counts["attitude"] += 1

    # -- the DataFlash log -------------------------------------------------------------------------
    def dataflash_outputs(self, t_s: float, pwm: tuple[int, ...]) -> None:
        ch = list(pwm[:DF_RCOU_CHANNELS]) + [0] * max(0, DF_RCOU_CHANNELS - len(pwm))
        self._files[DATAFLASH_FILE].write(dataflash_record(DF_RCOU_TYPE, self.clocks.boot_us(t_s), *ch))
        self.counts["rcou"] += 1

    def dataflash_attitude(self, t_s: float, roll_rad: float, pitch_rad: float, heading_rad: float) -> None:
        r, p, y = _cd(roll_rad), _cd(pitch_rad), _cd360(heading_rad)
        self._files[DATAFLASH_FILE].write(dataflash_record(DF_ATT_TYPE, self.clocks.boot_us(t_s), r, r, p, p, y, y,
                                                           0, 0, 1))
        self.counts["att"] += 1

    def dataflash_gps(self, t_s: float, lat_deg: float, lon_deg: float, alt_m: float, speed_mps: float,
                      course_deg: float, fix: bool) -> None:
        """A GPS record at ``t_s``: GPS time (GWk, GMS) from the run's UTC plus the leap seconds, exact to the ms."""
        c = self.clocks
        gps_ms = round((datetime.fromisoformat(c.day).replace(tzinfo=UTC).timestamp() - GPS_EPOCH_UNIX_S
                        + c.utc_of_day_s(t_s) + c.gps_time_minus_utc_s) * 1000.0)
        week, ms = divmod(gps_ms, WEEK_S * 1000)
        self._files[DATAFLASH_FILE].write(dataflash_record(
            DF_GPS_TYPE, c.boot_us(t_s), 0, GPS_FIX_3D if fix else GPS_NO_FIX, ms, week, 10 if fix else 0, 100,
            round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_m * 100.0), speed_mps, course_deg % 360.0, 0.0,
            0.0, 1))
        self.counts["gps_records"] += 1

    def flush(self) -> None:
        for f in self._files.values():
            f.flush()

    def close(self) -> None:
        for f in self._files.values():
            f.close()

    def summary(self) -> dict[str, Any]:
        return {"folder": str(self.folder), "files": self.paths, "clocks": self.clocks.to_json(),
                "counts": dict(self.counts)}
