"""MAVLink 2 telemetry logs (.tlog): the project's samples to MAVLink messages and back.

File format, as pymavlink's ``setup_logfile`` writes it: each record is an 8-byte big-endian timestamp
in microseconds, then one raw MAVLink 2 frame. pymavlink, MAVExplorer and ``hrc-auv replay`` read it.

Time. A record's timestamp is ``epoch + t_s * 1e6``: the navigation timeline placed on a date. By default
the epoch is ``TLOG_EPOCH_US``, a fixed, documented date (2024-01-01T00:00:00Z), never the wall clock, so
the same input gives the same bytes (simulate, the SITL, the golden log). A writer told the UTC of its
navigation time (``TlogWriter.set_utc``: the vehicle's recorder, from the system clock and then the GPS)
stamps its records with UTC instead, and says so in the log first: a SYSTEM_TIME from ``COMP_SAMPLES``
whose ``time_unix_usec`` is the UTC of navigation time ``time_boot_ms`` (the epoch in whole ms: the one
less the other). Each SYSTEM_TIME holds from its record on (a later one when the mapping moved); the reader
subtracts the epoch in force, so it reads the same ``t_s`` from either stamping, and a log without one is
on the fixed epoch. Timestamps are kept to 4 us: pymavlink reads the two low bits of a tlog timestamp as a
link number (``msg._link``): zero for the project's own records, as ``setup_logfile`` writes them; the
recorder puts the ground-station link of a link's traffic there (``write_message(link=)``), and the reader
ignores them. The messages' own ``time_usec`` carry the record timestamp and their ``time_boot_ms`` carry
``t_s`` in ms; the reader takes ``t_s`` from the record timestamp.

Sources: system ``TLOG_SYSID`` (1). Sensor samples and actuator commands come from component
``COMP_SAMPLES`` (191, MAV_COMP_ID_ONBOARD_COMPUTER: the companion computer records them), the
simulator's truth from ``COMP_TRUTH`` (25, MAV_COMP_ID_USER1), and each navigation strategy from its own
component ``COMP_NAV_FIRST`` (26) onwards, assigned in order of first appearance; a STATUSTEXT
``"nav strategy: <name>"`` from that component, written before its first estimate, names it.

Messages per sample (a group shares one record timestamp; its last message completes it):

* ``ImuSample``: HIGHRES_IMU (accel, gyro, mag in FRD, fields_updated 0x1FF), ATTITUDE (the AHRS's
  roll, pitch, heading as yaw), DEBUG_FLOAT_ARRAY ``"mti"`` array_id 2 (data = free acceleration N, E,
  D; status word high 16 bits, low 16 bits; packet counter; SampleTimeFine high, low 16 bits: every
  integer exact in float32), then ATTITUDE_QUATERNION (quat_wxyz as q1..q4, body rates).
* ``GpsFix``: GPS_RAW_INT. lat/lon 1e-7 deg, alt mm, eph = HDOP x 100, vel cm/s, cog cdeg [0, 36000),
  unknown values as UINT16_MAX / 255 as MAVLink says. fix_type from the NMEA GGA quality: 0 -> 1
  (no fix), 1 -> 3 (3D), 2 -> 4 (DGPS), 4 -> 6 (RTK fixed), 5 -> 5 (RTK float); the qualities with no
  MAVLink counterpart (3 PPS, 6 dead reckoning, 7 manual, 8 simulation) are logged as 3D and read back
  as 1. ``time_usec`` carries the receiver's UTC time of day on the epoch date
  (``TLOG_EPOCH_US + utc_time_s * 1e6``; 0 when unknown). A NaN lat/lon is written as 0 and, with a
  fix_type of 1 or less, read back as NaN.
* ``DepthSample``: SCALED_PRESSURE, ``press_abs_hPa = (101325 + rho g depth) / 100`` with
  rho = 1025 kg/m^3 and g = 9.81 m/s^2 (``drivers.vocab.pressure``); temperature 0; float32 keeps depth to
  about 1e-6 m. The autopilot link uses the same convention for its depth read-back.
* ``ActuatorCommand``: ACTUATOR_CONTROL_TARGET, group_mlx 0, controls = [rudder_rad, stern_plane_rad,
  thruster_rpm, thruster_on (1.0 or 0.0), 0, 0, 0, 0].
* ``TruthSample`` (``sim/truth.py``; read back as ``TruthRecord``): DEBUG_FLOAT_ARRAY ``"truth"``
  array_id 1 (data = u_r, v_r, w_r, current N, E, D, wave heading, rudder, stern plane, rpm), then
  SIM_STATE: quaternion and roll, pitch, yaw = heading; xacc..zacc the NED kinematic acceleration over
  ground (not body specific force); gyro FRD; lat/lon as float32 deg and, for centimetre resolution, the
  MAVLink 2 extensions lat_int / lon_int (1e-7 deg) from which the reader recovers north/east; alt =
  origin alt - down; vn, ve, vd. The mission origin goes first, once, as GPS_GLOBAL_ORIGIN (1e-7 deg,
  mm); the writer rounds the origin to that resolution before converting, so the reader's conversion is
  the exact inverse.
* ``NavEstimate``: STATUSTEXT (first estimate of a strategy only), then (``write_nav(full=True)``, the
  default) NAMED_VALUE_FLOAT ``"cur_spd"`` (m/s) and ``"cur_dir"`` (rad, where the water flows to),
  DEBUG_FLOAT_ARRAY ``"nav"`` array_id 4 (data = u, v, r, heading, std_north, std_east, health, current
  speed, current direction, and north and east less their float32 values, so the reader restores them
  to ~1e-11 m), GLOBAL_POSITION_INT when lat/lon are finite (1e-7 deg), then LOCAL_POSITION_NED (x, y,
  z = north, east, down as float32; vx, vy = (u, v) rotated by heading, vz 0). ``full=False`` (the app's
  log of every strategy at the AHRS rate) writes only the DEBUG_FLOAT_ARRAY and LOCAL_POSITION_NED; the
  reader then takes lat/lon from north/east and the origin. Files with array_id 3 (no current, no
  remainders: the current in the NAMED_VALUE_FLOATs) read as well. The covariance matrix is not logged.

Every float field round-trips within float32; integers within their MAVLink scaling. Dialect: the
messages are built with pymavlink's v20 ``ardupilotmega`` module; reading goes through pymavlink's
``mavutil`` tlog reader (its default dialect ``all`` includes ardupilotmega unchanged), so
``mavutil.mavlink_connection(path)``, MAVExplorer and mavlogdump read these files as they are.
"""

from __future__ import annotations

import math
import os
import struct
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from dataclasses import replace as dc_replace
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol

import numpy as np

import drivers  # noqa: F401  (sets MAVLINK20 before pymavlink's mavutil is imported)
from drivers.mavframe import END, FramePacker, iter_tlog
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, DepthSample, GpsFix, ImuSample, NavEstimate
from drivers.vocab.pressure import depth_to_press_abs_hpa, press_abs_hpa_to_depth_m

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav2

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # mavutil was imported before drivers set MAVLINK20
    os.environ["MAVLINK20"] = "1"
    mavutil.set_dialect(mavutil.current_dialect)

_US = struct.Struct(">Q")
_F32 = struct.Struct("<f")
_FN: dict[int, struct.Struct] = {}
_F2 = struct.Struct("<2f")
_PACKERS: dict[Any, FramePacker] = {}

TLOG_EPOCH_S = 1_704_067_200  # 2024-01-01T00:00:00Z: where t_s = 0 lands in the tlog
TLOG_EPOCH_US = TLOG_EPOCH_S * 1_000_000
TLOG_TIME_QUANTUM_US = 4  # the two low bits are pymavlink's link number (setup_logfile clears them)
TLOG_LINK_MASK = TLOG_TIME_QUANTUM_US - 1
TLOG_UTC_EPOCH_QUANTUM_US = 1000  # a UTC epoch in whole ms: SYSTEM_TIME's time_boot_ms carries it exactly

TLOG_SYSID = 1
COMP_SAMPLES = mav2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
COMP_TRUTH = mav2.MAV_COMP_ID_USER1  # 25
COMP_NAV_FIRST = mav2.MAV_COMP_ID_USER2  # 26 ...
COMP_NAV_LAST = mav2.MAV_COMP_ID_USER75  # ... 99
NAV_STRATEGY_PREFIX = "nav strategy: "

ARRAY_TRUTH = 1
ARRAY_MTI = 2  # free accel, status word, counter, SampleTimeFine (older files)
ARRAY_MTI2 = 6  # the same, then the float32 remainders of roll, pitch, heading and the quaternion, then t_s's
ARRAY_GPS = 5  # latitude, longitude, the rest of t_s after the record time: float32 triples (exact doubles)
ARRAY_CMD = 7  # the float32 remainders of rudder, stern plane, rpm (exact doubles with the controls)
ARRAY_NAV = 3  # u, v, r, heading, std N, std E, health (the current in NAMED_VALUE_FLOATs)
ARRAY_NAV2 = 4  # the same, then current speed, direction, and north, east less their float32
_DFA_LEN = 58  # DEBUG_FLOAT_ARRAY.data length
STATUSTEXT_LEN = 50
_DFA_ZEROS = [0.0] * _DFA_LEN

_HIGHRES_FIELDS_ACC_GYRO_MAG = 0x1FF
_UINT16_UNKNOWN = 65535
_SATS_UNKNOWN = 255

# NMEA GGA quality -> MAVLink GPS_FIX_TYPE, and back (only the qualities with a counterpart round-trip)
_GGA_TO_FIX_TYPE = {0: mav2.GPS_FIX_TYPE_NO_FIX, 1: mav2.GPS_FIX_TYPE_3D_FIX, 2: mav2.GPS_FIX_TYPE_DGPS,
                    4: mav2.GPS_FIX_TYPE_RTK_FIXED, 5: mav2.GPS_FIX_TYPE_RTK_FLOAT}
_FIX_TYPE_TO_GGA = {mav2.GPS_FIX_TYPE_NO_GPS: 0, mav2.GPS_FIX_TYPE_NO_FIX: 0, mav2.GPS_FIX_TYPE_2D_FIX: 1,
                    mav2.GPS_FIX_TYPE_3D_FIX: 1, mav2.GPS_FIX_TYPE_DGPS: 2, mav2.GPS_FIX_TYPE_RTK_FLOAT: 5,
                    mav2.GPS_FIX_TYPE_RTK_FIXED: 4, mav2.GPS_FIX_TYPE_STATIC: 1, mav2.GPS_FIX_TYPE_PPP: 1}


class TlogError(ValueError):
    """A tlog could not be read or lacks what was asked of it; the message names what and where."""


class TruthLike(Protocol):
    """What ``write_truth`` reads: the fields of ``sim.truth.TruthSample`` (drivers do not import sim)."""

    @property
    def t_s(self) -> float: ...
    @property
    def north_m(self) -> float: ...
    @property
    def east_m(self) -> float: ...
    @property
    def down_m(self) -> float: ...
    @property
    def roll_rad(self) -> float: ...
    @property
    def pitch_rad(self) -> float: ...
    @property
    def heading_rad(self) -> float: ...
    @property
    def vel_ned_mps(self) -> Any: ...
    @property
    def accel_ned_mps2(self) -> Any: ...
    @property
    def gyro_frd_radps(self) -> Any: ...
    @property
    def nu_r_mps(self) -> Any: ...
    @property
    def current_ned_mps(self) -> Any: ...
    @property
    def wave_heading_rad(self) -> float: ...
    @property
    def rudder_rad(self) -> float: ...
    @property
    def stern_plane_rad(self) -> float: ...
    @property
    def rpm(self) -> float: ...


@dataclass(frozen=True, slots=True)
class TruthRecord:
    """A SIM_STATE truth record read back: the fields of ``sim.truth.TruthSample``, same names and units
    (``TruthSample(**dataclasses.asdict(rec))`` rebuilds one)."""

    t_s: float
    north_m: float
    east_m: float
    down_m: float
    roll_rad: float
    pitch_rad: float
    heading_rad: float
    vel_ned_mps: np.ndarray
    accel_ned_mps2: np.ndarray
    gyro_frd_radps: np.ndarray
    nu_r_mps: np.ndarray
    current_ned_mps: np.ndarray
    wave_heading_rad: float
    rudder_rad: float
    stern_plane_rad: float
    rpm: float


# --------------------------------------------------------------------------------------------------
# Pure conversions
# --------------------------------------------------------------------------------------------------


def t_s_to_tlog_us(t_s: float) -> int:
    """Record timestamp of navigation time ``t_s``: the fixed epoch plus t_s, on the 4 us grid."""
    if not math.isfinite(t_s):
        raise ValueError(f"t_s must be finite, got {t_s!r}")
    q = TLOG_TIME_QUANTUM_US
    us = TLOG_EPOCH_US + round(t_s * 1e6 / q) * q
    if not 0 <= us < 2**64:
        raise ValueError(f"t_s={t_s!r} is outside what a tlog timestamp can hold")
    return us


def tlog_us_to_t_s(us: int) -> float:
    return (us - TLOG_EPOCH_US) / 1e6


def euler_to_quat_wxyz(roll_rad: float, pitch_rad: float,
                       yaw_rad: float) -> tuple[float, float, float, float]:
    """Quaternion of the ZYX (yaw, pitch, roll) rotation body -> NED."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def _deg_e7(deg: float) -> int:
    return round(deg * 1e7) if math.isfinite(deg) else 0


def _u16_or_unknown(value: float, scale: float) -> int:
    if not math.isfinite(value):
        return _UINT16_UNKNOWN
    return int(min(max(round(value * scale), 0), _UINT16_UNKNOWN - 1))


def _split_u32(value: int) -> tuple[float, float]:
    v = int(value) & 0xFFFFFFFF
    return float(v >> 16), float(v & 0xFFFF)


def _join_u32(hi: float, lo: float) -> int:
    return (int(hi) << 16) | int(lo)


def _split3(v: float) -> tuple[float, float, float]:
    """``v`` as three float32 that add up to it exactly in double: the top 24 bits, the next 24, the rest
    (a double has 53). MAVLink's float fields then carry a double without loss (the tick's inputs, so a
    replay of the log gives the estimates bit for bit), for any |v| above about 1e-23 (below, the last
    bits fall under float32's normal range: physically zero for every quantity logged this way)."""
    if not math.isfinite(v):
        return v, 0.0, 0.0
    hi = _f32(v)
    r = v - hi  # exact in double
    mid = _f32(r)
    return hi, mid, _f32(r - mid)


def _rests(values: tuple[float, ...]) -> list[float]:
    """``[mid, lo]`` of ``_split3`` for each value, flat: the float32 of the value itself (``hi``) is what a
    float field holds, so only the remainders need a place. Three struct round trips for all the values
    (the recorder logs a dozen doubles per AHRS sample; one round trip per value costs as much as a frame)."""
    n = len(values)
    f = _FN.get(n)
    if f is None:
        f = _FN[n] = struct.Struct(f"<{n}f")
    try:
        hi = f.unpack(f.pack(*values))
    except OverflowError:  # beyond float32's range: one by one (_split3 keeps the value in hi)
        return [p for v in values for p in _split3(v)[1:]]
    r = [v - h if math.isfinite(v) else 0.0 for v, h in zip(values, hi, strict=True)]
    mid = f.unpack(f.pack(*r))
    lo = f.unpack(f.pack(*[a - b for a, b in zip(r, mid, strict=True)]))
    out: list[float] = []
    for m, lw in zip(mid, lo, strict=True):
        out += (m, lw)
    return out


def _t_rest(t_s: float, us: int) -> tuple[float, float, float]:
    """What a record's timestamp (4 us grid) leaves of ``t_s``, as a float32 triple: the reader adds it back
    (``_t_exact``) and has the double the tick used (the circle manoeuvre's fit and the placement of a fix on
    its sample read the fixes' own times)."""
    return _split3(t_s - tlog_us_to_t_s(us))  # exact: the two are within 2 us of each other


def _t_exact(us: int, rest: Sequence[float]) -> float:
    return tlog_us_to_t_s(us) + _join3(rest[0], rest[1], rest[2])  # zeros in a log without them: the record's


def _join3(hi: float, mid: float, lo: float) -> float:
    return (hi + mid) + lo  # each sum exact: the parts do not overlap


def _f32(v: float) -> float:
    """``v`` as float32 holds it (what a float field of a MAVLink message carries)."""
    return _F32.unpack(_F32.pack(v))[0] if math.isfinite(v) else v


def _dfa(values: Iterable[float]) -> list[float]:
    data = list(values)
    return data + _DFA_ZEROS[len(data):]


def _quantised_origin(origin: Origin) -> Origin:
    """The origin as GPS_GLOBAL_ORIGIN stores it (1e-7 deg, mm)."""
    return Origin(round(origin.lat_deg * 1e7) / 1e7, round(origin.lon_deg * 1e7) / 1e7,
                  round(origin.alt_m * 1e3) / 1e3)


# --------------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------------


class TlogWriter:
    """Writes samples as a MAVLink 2 tlog. Use as a context manager; output depends only on the input."""

    def __init__(self, path: str | Path, origin: Origin | None = None) -> None:
        self.path = Path(path)
        self._origin = _quantised_origin(origin) if origin is not None else None
        self._origin_written = False
        self._f = open(self.path, "wb")  # noqa: SIM115  (closed by close() / __exit__)
        # One MAVLink instance per file, so sequence numbers (and hence bytes) are reproducible.
        self._mav = mav2.MAVLink(None, srcSystem=TLOG_SYSID, srcComponent=COMP_SAMPLES)
        self._nav_components: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self._text_id = 0
        self.records = 0
        # the record stamps' epoch less TLOG_EPOCH_US: 0 (the fixed epoch) until set_utc; the messages' content
        # is built on the fixed epoch either way (time_boot_ms, the t_s remainders), only the stamps move
        self._shift_us = 0

    # -- context manager --------------------------------------------------------------------------
    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def flush(self) -> None:
        self._f.flush()

    # -- low level ---------------------------------------------------------------------------------
    def _put(self, us: int, msg: Any, component: int) -> None:
        # One sequence counter per component, as each would keep on a real link (pymavlink's loss count).
        self._mav.srcComponent = component
        self._mav.seq = self._seq.get(component, 0)
        buf = msg.pack(self._mav)
        self._seq[component] = (self._mav.seq + 1) % 256
        self._f.write(struct.pack(">Q", us + self._shift_us) + buf)
        self.records += 1

    def _emit(self, us: int, component: int, msg_class: Any, *args: Any) -> None:
        """``_put`` of ``msg_class(*args)`` without building the message (``drivers.mavframe``: same bytes)."""
        packer = _PACKERS.get(msg_class)
        if packer is None:
            packer = _PACKERS[msg_class] = FramePacker(msg_class)
        seq = self._seq.get(component, 0)
        self._seq[component] = (seq + 1) % 256
        self._f.write(_US.pack(us + self._shift_us) + packer.pack(seq, TLOG_SYSID, component, *args))
        self.records += 1

    def write_message(self, t_s: float, msg: Any, link: int = 0) -> None:
        """Log any MAVLink message at ``t_s``: a received (or already packed) one byte for byte, with its
        own source ids; a freshly built one is packed here from COMP_SAMPLES. ``link`` (0..3) goes in the
        timestamp's two low bits, where pymavlink reads a tlog record's link number."""
        if not 0 <= link <= TLOG_LINK_MASK:
            raise ValueError(f"link {link!r}: a tlog record carries a link number of 0 to {TLOG_LINK_MASK}")
        us = t_s_to_tlog_us(t_s)
        buf = bytes(msg.get_msgbuf())
        if buf:
            self._f.write(struct.pack(">Q", us + self._shift_us + link) + buf)
            self.records += 1
        else:
            self._put(us + link, msg, COMP_SAMPLES)

    @property
    def utc_epoch_s(self) -> float | None:
        """The UTC of navigation time 0 the records are stamped on (None: the fixed epoch)."""
        return (TLOG_EPOCH_US + self._shift_us) / 1e6 if self._shift_us else None

    def set_utc(self, t_s: float, utc_s: float) -> None:
        """From this record on, stamp the records with UTC: navigation time ``t_s`` is ``utc_s`` (s since
        1970-01-01T00:00:00Z), rounded to the ms. Writes the SYSTEM_TIME that tells a reader (above)."""
        epoch_us = round((utc_s - t_s) * 1e6 / TLOG_UTC_EPOCH_QUANTUM_US) * TLOG_UTC_EPOCH_QUANTUM_US
        if not (math.isfinite(t_s) and 0 < epoch_us < 2**63):
            raise ValueError(f"set_utc(t_s={t_s!r}, utc_s={utc_s!r}): not a time after 1970")
        self._shift_us = epoch_us - TLOG_EPOCH_US
        boot_ms = min(max(math.floor(t_s * 1e3), 0), 2**32 - 1)
        self._emit(t_s_to_tlog_us(t_s), COMP_SAMPLES, mav2.MAVLink_system_time_message,
                   epoch_us + boot_ms * 1000, boot_ms)

    def write_text(self, t_s: float, severity: int, text: str) -> None:
        """A STATUSTEXT line from COMP_SAMPLES (mission transitions, notices, events); longer than 50 bytes it
        goes in MAVLink 2 chunks (one ``id``, ``chunk_seq`` 0, 1, ...; a chunk under 50 bytes ends it)."""
        us = t_s_to_tlog_us(t_s)
        data = text.encode("utf-8", errors="replace")
        if len(data) <= STATUSTEXT_LEN:
            self._emit(us, COMP_SAMPLES, mav2.MAVLink_statustext_message, severity, data, 0, 0)
            return
        self._text_id = self._text_id % 65535 + 1
        chunks = [data[i:i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
        if len(chunks[-1]) == STATUSTEXT_LEN:
            chunks.append(b"")
        for k, chunk in enumerate(chunks[:256]):
            self._emit(us, COMP_SAMPLES, mav2.MAVLink_statustext_message, severity, chunk, self._text_id, k)

    def _ensure_origin(self, us: int) -> Origin:
        if self._origin is None:
            raise TlogError(f"{self.path}: writing truth or positions needs the mission origin: "
                            "TlogWriter(path, origin=drivers.vocab.geo.Origin(lat_deg, lon_deg))")
        if not self._origin_written:
            o = self._origin
            self._emit(us, COMP_SAMPLES, mav2.MAVLink_gps_global_origin_message,
                       _deg_e7(o.lat_deg), _deg_e7(o.lon_deg), round(o.alt_m * 1e3), us + self._shift_us)
            self._origin_written = True
        return self._origin

    @staticmethod
    def _boot_ms(us: int) -> int:
        return ((us - TLOG_EPOCH_US) // 1000) % 2**32

    # -- samples ---------------------------------------------------------------------------------
    def write_imu(self, s: ImuSample) -> None:
        us = t_s_to_tlog_us(s.t_s)
        ms = self._boot_ms(us)
        ax, ay, az = s.accel_frd_mps2
        gx, gy, gz = s.gyro_frd_radps
        mx, my, mz = s.mag_frd
        self._emit(us, COMP_SAMPLES, mav2.MAVLink_highres_imu_message,
                   us + self._shift_us, ax, ay, az, gx, gy, gz, mx, my, mz, 0.0, 0.0, 0.0, 0.0,
                   _HIGHRES_FIELDS_ACC_GYRO_MAG, 0)
        self._emit(us, COMP_SAMPLES, mav2.MAVLink_attitude_message,
                   ms, s.roll_rad, s.pitch_rad, s.heading_rad, gx, gy, gz)
        qw, qx, qy, qz = s.quat_wxyz
        rest = _rests((s.roll_rad, s.pitch_rad, s.heading_rad, qw, qx, qy, qz))
        self._emit(us, COMP_SAMPLES, mav2.MAVLink_debug_float_array_message, us + self._shift_us, b"mti", ARRAY_MTI2,
                   _dfa((*s.free_accel_ned_mps2, *_split_u32(s.status_word), float(s.packet_counter & 0xFFFF),
                         *_split_u32(s.sample_time_fine), *rest, *_t_rest(s.t_s, us))))
        self._emit(us, COMP_SAMPLES, mav2.MAVLink_attitude_quaternion_message,
                   ms, qw, qx, qy, qz, gx, gy, gz, [0.0, 0.0, 0.0, 0.0])

    def write_gps(self, fix: GpsFix) -> None:
        us = t_s_to_tlog_us(fix.t_s)
        fix_type = _GGA_TO_FIX_TYPE.get(int(fix.fix_quality),
                                        mav2.GPS_FIX_TYPE_3D_FIX if fix.fix_quality > 0 else mav2.GPS_FIX_TYPE_NO_FIX)
        utc_us = (TLOG_EPOCH_US + round(fix.utc_time_s * 1e6)) if math.isfinite(fix.utc_time_s) else 0
        cog = round(fix.course_deg * 100.0) % 36000 if math.isfinite(fix.course_deg) else _UINT16_UNKNOWN
        sats = _SATS_UNKNOWN if fix.num_sats < 0 else min(int(fix.num_sats), 254)
        alt_mm = round(fix.alt_m * 1e3) if math.isfinite(fix.alt_m) else 0
        self._emit(us, COMP_SAMPLES, mav2.MAVLink_debug_float_array_message, us + self._shift_us, b"gps", ARRAY_GPS,
                   _dfa((*_split3(fix.lat_deg), *_split3(fix.lon_deg), *_t_rest(fix.t_s, us))))
        self._emit(us, COMP_SAMPLES, mav2.MAVLink_gps_raw_int_message,
                   utc_us, fix_type, _deg_e7(fix.lat_deg), _deg_e7(fix.lon_deg), alt_mm,
                   _u16_or_unknown(fix.hdop, 100.0), _UINT16_UNKNOWN, _u16_or_unknown(fix.speed_mps, 100.0),
                   cog, sats)

    def write_depth(self, s: DepthSample) -> None:
        us = t_s_to_tlog_us(s.t_s)
        self._emit(us, COMP_SAMPLES, mav2.MAVLink_scaled_pressure_message,
                   self._boot_ms(us), depth_to_press_abs_hpa(s.depth_m), 0.0, 0, 0)

    def write_command(self, c: ActuatorCommand) -> None:
        us = t_s_to_tlog_us(c.t_s)
        self._emit(us, COMP_SAMPLES, mav2.MAVLink_debug_float_array_message, us + self._shift_us, b"cmd", ARRAY_CMD,
                   _dfa(_rests((c.rudder_rad, c.stern_plane_rad, c.thruster_rpm))))
        # the float32 controls are the doubles' top parts (the message rounds them to float32)
        controls = [c.rudder_rad, c.stern_plane_rad, c.thruster_rpm, 1.0 if c.thruster_on else 0.0,
                    0.0, 0.0, 0.0, 0.0]
        self._emit(us, COMP_SAMPLES, mav2.MAVLink_actuator_control_target_message, us + self._shift_us, 0,
                   controls)

    def write_truth(self, s: TruthLike) -> None:
        us = t_s_to_tlog_us(s.t_s)
        origin = self._ensure_origin(us)
        lat, lon = origin.to_geodetic(s.north_m, s.east_m)
        ur, vr, wr = (float(x) for x in s.nu_r_mps)
        cn, ce, cd = (float(x) for x in s.current_ned_mps)
        self._emit(us, COMP_TRUTH, mav2.MAVLink_debug_float_array_message, us + self._shift_us, b"truth", ARRAY_TRUTH,
                   _dfa((ur, vr, wr, cn, ce, cd, s.wave_heading_rad, s.rudder_rad, s.stern_plane_rad, s.rpm)))
        q = euler_to_quat_wxyz(s.roll_rad, s.pitch_rad, s.heading_rad)
        ax, ay, az = (float(x) for x in s.accel_ned_mps2)
        gx, gy, gz = (float(x) for x in s.gyro_frd_radps)
        vn, ve, vd = (float(x) for x in s.vel_ned_mps)
        self._emit(us, COMP_TRUTH, mav2.MAVLink_sim_state_message,
                   q[0], q[1], q[2], q[3], s.roll_rad, s.pitch_rad, s.heading_rad, ax, ay, az, gx, gy, gz,
                   lat, lon, origin.alt_m - s.down_m, 0.0, 0.0, vn, ve, vd, _deg_e7(lat), _deg_e7(lon))

    def _nav_component(self, strategy: str, us: int) -> int:
        comp = self._nav_components.get(strategy)
        if comp is not None:
            return comp
        text = NAV_STRATEGY_PREFIX + strategy
        if not strategy or len(text.encode()) > 50:
            raise TlogError(f"nav strategy name {strategy!r} must be 1 to "
                            f"{50 - len(NAV_STRATEGY_PREFIX)} bytes")
        comp = COMP_NAV_FIRST + len(self._nav_components)
        if comp > COMP_NAV_LAST:
            raise TlogError(f"more than {COMP_NAV_LAST - COMP_NAV_FIRST + 1} nav strategies in one tlog")
        self._nav_components[strategy] = comp
        self._emit(us, comp, mav2.MAVLink_statustext_message, mav2.MAV_SEVERITY_INFO, text.encode())
        return comp

    def write_nav(self, e: NavEstimate, full: bool = True) -> None:
        """One estimate. ``full``: also GLOBAL_POSITION_INT and the NAMED_VALUE_FLOATs (what MAVExplorer and
        people look at); without it just the DEBUG_FLOAT_ARRAY and LOCAL_POSITION_NED that the reader needs,
        for the app's log of every strategy at the AHRS rate (lat/lon follow from north/east and the origin)."""
        us = t_s_to_tlog_us(e.t_s)
        ms = self._boot_ms(us)
        comp = self._nav_component(e.strategy, us)
        if full:
            self._emit(us, comp, mav2.MAVLink_named_value_float_message, ms, b"cur_spd", e.current_speed_mps)
            self._emit(us, comp, mav2.MAVLink_named_value_float_message, ms, b"cur_dir", e.current_dir_rad)
        x, y = _F2.unpack(_F2.pack(e.north_m, e.east_m))
        # float32 holds north/east to ~0.1 mm at km; the remainders restore them to ~1e-11 m for replay checks
        self._emit(us, comp, mav2.MAVLink_debug_float_array_message, us + self._shift_us, b"nav", ARRAY_NAV2,
                   _dfa((e.u_mps, e.v_mps, e.r_radps, e.heading_rad, e.std_north_m, e.std_east_m, float(e.health),
                         e.current_speed_mps, e.current_dir_rad, e.north_m - x, e.east_m - y)))
        c, s = math.cos(e.heading_rad), math.sin(e.heading_rad)
        vn = c * e.u_mps - s * e.v_mps
        ve = s * e.u_mps + c * e.v_mps
        if full and math.isfinite(e.lat_deg) and math.isfinite(e.lon_deg):
            def cms(v: float) -> int:
                return int(min(max(round(v * 100.0), -32767), 32767)) if math.isfinite(v) else 0
            hdg = round(math.degrees(e.heading_rad) * 100.0) % 36000 if math.isfinite(e.heading_rad) \
                else _UINT16_UNKNOWN
            alt_mm = round(-e.down_m * 1e3) if math.isfinite(e.down_m) else 0
            self._emit(us, comp, mav2.MAVLink_global_position_int_message,
                       ms, _deg_e7(e.lat_deg), _deg_e7(e.lon_deg), alt_mm, alt_mm, cms(vn), cms(ve), 0, hdg)
        self._emit(us, comp, mav2.MAVLink_local_position_ned_message, ms, x, y, e.down_m, vn, ve, 0.0)


# --------------------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------------------

STREAMS: dict[str, str] = {
    "imu": f"HIGHRES_IMU + ATTITUDE_QUATERNION from component {COMP_SAMPLES}",
    "gps": f"GPS_RAW_INT from component {COMP_SAMPLES}",
    "depth": f"SCALED_PRESSURE from component {COMP_SAMPLES}",
    "commands": f"ACTUATOR_CONTROL_TARGET from component {COMP_SAMPLES}",
    "truth": f"SIM_STATE from component {COMP_TRUTH} (and GPS_GLOBAL_ORIGIN)",
    "nav": f"LOCAL_POSITION_NED from components {COMP_NAV_FIRST}-{COMP_NAV_LAST}",
}


@dataclass(frozen=True, slots=True)
class TickStep:
    """One AHRS sample's step as the app's recorder logged it, in record order: the GPS fixes and depth
    readings handed to the tick with the sample, the sample, and the command the tick gave (what a replay
    feeds a ``VehicleTick`` to get the same estimates)."""

    imu: ImuSample
    gps: tuple[GpsFix, ...]
    depth: tuple[DepthSample, ...]
    command: ActuatorCommand | None


@dataclass
class TlogContents:
    """The samples of one tlog, as the project's message types."""

    path: Path
    imu: list[ImuSample] = field(default_factory=list)
    gps: list[GpsFix] = field(default_factory=list)
    depth: list[DepthSample] = field(default_factory=list)
    commands: list[ActuatorCommand] = field(default_factory=list)
    truth: list[TruthRecord] = field(default_factory=list)
    nav: list[NavEstimate] = field(default_factory=list)
    texts: list[tuple[float, int, str]] = field(default_factory=list)  # STATUSTEXT of COMP_SAMPLES: t_s, severity
    steps: list[TickStep] = field(default_factory=list)  # read_tlog(steps=True): the samples with their inputs
    origin: Origin | None = None
    message_counts: Counter[str] = field(default_factory=Counter)
    records: int = 0
    bad_records: int = 0  # frames pymavlink could not parse (bad CRC, garbage), skipped
    file_size: int = 0
    truncated: bool = False
    truncated_at_byte: int | None = None  # where the last complete record ends when truncated
    warnings: list[str] = field(default_factory=list)

    def nav_by_strategy(self) -> dict[str, list[NavEstimate]]:
        out: dict[str, list[NavEstimate]] = {}
        for e in self.nav:
            out.setdefault(e.strategy, []).append(e)
        return out

    def require(self, *streams: str) -> None:
        """Raise TlogError naming the messages of every asked stream the file lacks."""
        missing = []
        for name in streams:
            if name not in STREAMS:
                raise TlogError(f"unknown tlog stream {name!r}; known: {', '.join(STREAMS)}")
            if not getattr(self, name):
                missing.append(f"{name} ({STREAMS[name]})")
        if missing:
            found = ", ".join(f"{k} x{v}" for k, v in sorted(self.message_counts.items())) or "no messages"
            raise TlogError(f"{self.path}: no {'; no '.join(missing)} in the file (found: {found})")


def _pending_key(msg: Any) -> tuple[int, int]:
    return msg.get_srcSystem(), msg.get_srcComponent()


def _keeper(streams: Iterable[str] | None) -> Any:
    """``iter_tlog``'s filter for the records the named streams need (None: every record)."""
    if streams is None:
        return None
    want = set(streams)
    unknown = want - set(STREAMS) - {"texts"}
    if unknown:
        raise TlogError(f"unknown tlog stream(s) {', '.join(sorted(unknown))}; known: {', '.join(STREAMS)}, texts")
    ids = mav2
    samples = {ids.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, ids.MAVLINK_MSG_ID_STATUSTEXT, ids.MAVLINK_MSG_ID_SYSTEM_TIME}
    if "imu" in want:
        samples |= {ids.MAVLINK_MSG_ID_HIGHRES_IMU, ids.MAVLINK_MSG_ID_ATTITUDE, ids.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                    ids.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY}
    if "gps" in want:
        samples |= {ids.MAVLINK_MSG_ID_GPS_RAW_INT, ids.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY}
    if "depth" in want:
        samples.add(ids.MAVLINK_MSG_ID_SCALED_PRESSURE)
    if "commands" in want:
        samples |= {ids.MAVLINK_MSG_ID_ACTUATOR_CONTROL_TARGET, ids.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY}
    truth, nav = "truth" in want, "nav" in want

    def keep(msgid: int, comp: int) -> bool:
        if comp == COMP_SAMPLES:
            return msgid in samples
        if comp == COMP_TRUTH:
            return truth
        return nav and COMP_NAV_FIRST <= comp <= COMP_NAV_LAST

    return keep


def read_tlog(path: str | Path, require: Iterable[str] = (), origin: Origin | None = None,
              allow_truncated: bool = True, streams: Iterable[str] | None = None,
              steps: bool = False) -> TlogContents:
    """Read a tlog written by ``TlogWriter`` back into the project's samples.

    ``require`` names streams (keys of ``STREAMS``) that must be present, else TlogError names their
    messages. With none asked, a file holding none of the streams is an error. A file cut short keeps
    the samples before the cut and sets ``truncated`` / ``truncated_at_byte`` (TlogError instead when
    ``allow_truncated`` is false). ``origin`` overrides the file's GPS_GLOBAL_ORIGIN for the truth.
    ``streams``: read only these (keys of ``STREAMS``, and ``"texts"``), skipping the rest undecoded
    (``records`` then counts the records decoded); the default reads everything. ``steps``: also group the
    samples in record order (``TickStep``: each AHRS sample with the fixes and depths logged since the one
    before, and the command logged after it), as the app's recorder writes them.
    """
    p = Path(path)
    if not p.is_file():
        raise TlogError(f"{p}: no such tlog file")
    out = TlogContents(path=p, file_size=p.stat().st_size)
    if origin is not None:
        out.origin = _quantised_origin(origin)
    file_origin: Origin | None = None
    # drivers.mavframe.iter_tlog decodes the records without pymavlink's message objects (a run's tlog holds
    # about a dozen records per AHRS sample: a million in half an hour); pymavlink's own readers read these
    # files too (tests/unit/test_tlog.py checks mavlink_connection)
    records = iter_tlog(p.read_bytes(), _keeper(streams))
    nav_names: dict[int, str] = {}
    # Per source: the messages of the group being assembled, keyed by type, with their record time.
    pending: dict[tuple[int, int], dict[str, tuple[int, Any]]] = {}
    end_of_good = 0
    chunks: dict[int, list[str]] = {}  # STATUSTEXT id -> the chunks so far
    last_us: int | None = None
    incomplete = 0
    in_garbage = False
    step_gps: list[GpsFix] = []
    step_depth: list[DepthSample] = []
    shift_us = 0  # the epoch in force less TLOG_EPOCH_US: a SYSTEM_TIME of COMP_SAMPLES sets it
    try:
        for msg, end in records:
            if msg is END:
                if not in_garbage:
                    end_of_good = max(end_of_good, end)
                break
            if msg is None:
                if not in_garbage:  # one corrupted stretch is one bad record, however it is resynchronised
                    out.bad_records += 1
                in_garbage = True
                continue
            in_garbage = False
            mtype = msg.get_type()
            end_of_good = end
            out.records += 1
            out.message_counts[mtype] += 1
            sysid, comp = _pending_key(msg)
            if mtype == "SYSTEM_TIME" and sysid == TLOG_SYSID and comp == COMP_SAMPLES:
                shift_us = msg.time_unix_usec - msg.time_boot_ms * 1000 - TLOG_EPOCH_US
            # on the fixed epoch, without the link number: every reading below is the same for either stamping
            us = (round(msg._timestamp * 1e6) & ~TLOG_LINK_MASK) - shift_us
            last_us = us
            if sysid != TLOG_SYSID:
                continue
            group = pending.setdefault((sysid, comp), {})
            if comp == COMP_SAMPLES:
                if mtype == "ATTITUDE_QUATERNION":
                    imu = _imu_from(group, us, msg)
                    if imu is None:
                        incomplete += 1
                    else:
                        out.imu.append(imu)
                        if steps:
                            out.steps.append(TickStep(imu, tuple(step_gps), tuple(step_depth), None))
                            step_gps.clear()
                            step_depth.clear()
                    group.clear()
                elif mtype in ("HIGHRES_IMU", "ATTITUDE"):
                    group[mtype] = (us, msg)
                elif mtype == "DEBUG_FLOAT_ARRAY":
                    group[f"DFA{msg.array_id}"] = (us, msg)
                elif mtype == "GPS_RAW_INT":
                    out.gps.append(_gps_from(us, msg, _same(group, f"DFA{ARRAY_GPS}", us)))
                    step_gps.append(out.gps[-1])
                elif mtype == "SCALED_PRESSURE":
                    out.depth.append(DepthSample(t_s=tlog_us_to_t_s(us),
                                                 depth_m=press_abs_hpa_to_depth_m(msg.press_abs)))
                    step_depth.append(out.depth[-1])
                elif mtype == "ACTUATOR_CONTROL_TARGET":
                    c = list(msg.controls)
                    rest = _same(group, f"DFA{ARRAY_CMD}", us)
                    if rest is not None:  # the doubles the tick used, to the bit
                        d = rest.data
                        c[0], c[1], c[2] = _join3(c[0], d[0], d[1]), _join3(c[1], d[2], d[3]), _join3(c[2], d[4], d[5])
                    out.commands.append(ActuatorCommand(t_s=tlog_us_to_t_s(us), thruster_rpm=c[2],
                                                        rudder_rad=c[0], stern_plane_rad=c[1],
                                                        thruster_on=c[3] > 0.5))
                    if steps and out.steps and out.steps[-1].command is None \
                            and out.steps[-1].imu.t_s == out.commands[-1].t_s:
                        out.steps[-1] = dc_replace(out.steps[-1], command=out.commands[-1])
                elif mtype == "GPS_GLOBAL_ORIGIN":
                    file_origin = Origin(msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1e3)
                elif mtype == "STATUSTEXT":
                    text = _statustext(msg, chunks)
                    if text is not None:
                        out.texts.append((tlog_us_to_t_s(us), int(msg.severity), text))
            elif comp == COMP_TRUTH:
                if mtype == "DEBUG_FLOAT_ARRAY":
                    group[mtype] = (us, msg)
                elif mtype == "SIM_STATE":
                    use = out.origin if out.origin is not None else file_origin
                    if use is None:
                        raise TlogError(f"{p}: SIM_STATE truth at byte {end_of_good} but no "
                                        "GPS_GLOBAL_ORIGIN before it to turn lat/lon into north/east "
                                        "(pass origin=)")
                    out.truth.append(_truth_from(group, us, msg, use))
                    group.clear()
            elif COMP_NAV_FIRST <= comp <= COMP_NAV_LAST:
                if mtype == "STATUSTEXT" and msg.text.startswith(NAV_STRATEGY_PREFIX):
                    nav_names[comp] = msg.text[len(NAV_STRATEGY_PREFIX):]
                elif mtype == "NAMED_VALUE_FLOAT":
                    group[msg.name] = (us, msg)
                elif mtype in ("DEBUG_FLOAT_ARRAY", "GLOBAL_POSITION_INT"):
                    group[mtype] = (us, msg)
                elif mtype == "LOCAL_POSITION_NED":
                    name = nav_names.get(comp)
                    if name is None:
                        name = f"component {comp}"
                        if name not in out.warnings:
                            out.warnings.append(f"nav estimates from component {comp} without a "
                                                f"'{NAV_STRATEGY_PREFIX}' STATUSTEXT: named {name!r}")
                    est = _nav_from(group, us, msg, name, out.origin or file_origin)
                    if est is None:
                        incomplete += 1
                    else:
                        out.nav.append(est)
                    group.clear()
    except TlogError:
        raise
    except Exception as e:  # a foreign file can hold anything; name the file and the place
        raise TlogError(f"{p}: unreadable as a MAVLink tlog near byte {end_of_good}: {e}") from e
    if file_origin is not None and out.origin is None:
        out.origin = file_origin
    if end_of_good < out.file_size:
        out.truncated = True
        out.truncated_at_byte = end_of_good
        t_last = f", the end of the last complete record (t_s={tlog_us_to_t_s(last_us):.6f})" \
            if last_us is not None else ""
        msg_text = (f"{p}: truncated or trailing garbage: the {out.file_size - end_of_good} bytes after byte "
                    f"{end_of_good}{t_last}, of {out.file_size}, do not form a complete record")
        out.warnings.append(msg_text)
        if not allow_truncated:
            raise TlogError(msg_text)
    if out.bad_records:
        out.warnings.append(f"{p}: {out.bad_records} unparseable frames skipped")
    if incomplete:
        out.warnings.append(f"{p}: {incomplete} incomplete sample groups skipped")
    cut = f" (the file is cut short after byte {end_of_good})" if out.truncated else ""
    if out.records == 0:
        raise TlogError(f"{p}: no complete MAVLink record in {out.file_size} bytes (not a tlog?){cut}")
    req = tuple(require)
    try:
        if req:
            out.require(*req)
        elif not any((out.imu, out.gps, out.depth, out.commands, out.truth, out.nav)):
            found = ", ".join(f"{k} x{v}" for k, v in sorted(out.message_counts.items()))
            raise TlogError(f"{p}: none of the project's streams in the file; expected any of: "
                            f"{'; '.join(STREAMS.values())} from system {TLOG_SYSID} (found: {found})")
    except TlogError as e:
        raise TlogError(f"{e}{cut}") from None
    return out


def _statustext(msg: Any, chunks: dict[int, list[str]]) -> str | None:
    """A whole STATUSTEXT line: a lone one, or the chunks of one ``id`` joined once one under 50 bytes ends it."""
    raw = msg.text if isinstance(msg.text, str) else msg.text.decode("utf-8", "replace")
    text = raw.rstrip("\0")
    ident = int(getattr(msg, "id", 0) or 0)
    if ident == 0:
        return text
    parts = chunks.setdefault(ident, [])
    parts.append(text)
    if len(raw.encode("utf-8", "replace")) < STATUSTEXT_LEN or len(text) < len(raw):
        return "".join(chunks.pop(ident))
    return None


def _same(group: dict[str, tuple[int, Any]], key: str, us: int) -> Any | None:
    got = group.get(key)
    return got[1] if got is not None and got[0] == us else None


def _imu_from(group: dict[str, tuple[int, Any]], us: int, aq: Any) -> ImuSample | None:
    hr = _same(group, "HIGHRES_IMU", us)
    if hr is None:
        return None
    att = _same(group, "ATTITUDE", us)
    quat = (aq.q1, aq.q2, aq.q3, aq.q4)
    if att is not None:
        roll, pitch, yaw = att.roll, att.pitch, att.yaw
    else:  # a file without ATTITUDE: the Euler angles of the quaternion
        w, x, y, z = quat
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    dfa = _same(group, f"DFA{ARRAY_MTI2}", us) or _same(group, f"DFA{ARRAY_MTI}", us)
    free = (0.0, 0.0, 0.0)
    status = counter = stf = 0
    if dfa is not None:
        d = dfa.data
        free = (d[0], d[1], d[2])
        status = _join_u32(d[3], d[4])
        counter = int(d[5])
        stf = _join_u32(d[6], d[7])
        if dfa.array_id == ARRAY_MTI2 and att is not None:  # the doubles the driver delivered, to the bit
            r = d[8:22]
            roll, pitch, yaw = _join3(roll, r[0], r[1]), _join3(pitch, r[2], r[3]), _join3(yaw, r[4], r[5])
            quat = tuple(_join3(q, r[6 + 2 * i], r[7 + 2 * i]) for i, q in enumerate(quat))  # type: ignore[assignment]
    t_s = _t_exact(us, dfa.data[22:25]) if dfa is not None and dfa.array_id == ARRAY_MTI2 else tlog_us_to_t_s(us)
    return ImuSample(t_s=t_s, quat_wxyz=quat, roll_rad=roll, pitch_rad=pitch,
                     heading_rad=yaw, gyro_frd_radps=(hr.xgyro, hr.ygyro, hr.zgyro),
                     accel_frd_mps2=(hr.xacc, hr.yacc, hr.zacc),
                     free_accel_ned_mps2=free, mag_frd=(hr.xmag, hr.ymag, hr.zmag), status_word=status,
                     packet_counter=counter, sample_time_fine=stf)


def _gps_from(us: int, m: Any, exact: Any = None) -> GpsFix:
    quality = _FIX_TYPE_TO_GGA.get(int(m.fix_type), 1)
    lat: float = m.lat / 1e7
    lon: float = m.lon / 1e7
    if m.fix_type <= 1 and m.lat == 0 and m.lon == 0:
        lat = lon = float("nan")
    t_s = tlog_us_to_t_s(us)
    if exact is not None:  # the fix's doubles as the receiver's text gave them (1e-7 deg is about 1 cm)
        d = exact.data
        lat, lon = _join3(d[0], d[1], d[2]), _join3(d[3], d[4], d[5])
        t_s = _t_exact(us, d[6:9])
    utc = (m.time_usec - TLOG_EPOCH_US) / 1e6 if m.time_usec else float("nan")
    return GpsFix(t_s=t_s, lat_deg=lat, lon_deg=lon, alt_m=m.alt / 1e3, fix_quality=quality,
                  num_sats=m.satellites_visible if m.satellites_visible != _SATS_UNKNOWN else 0,
                  hdop=m.eph / 100.0 if m.eph != _UINT16_UNKNOWN else float("nan"),
                  speed_mps=m.vel / 100.0 if m.vel != _UINT16_UNKNOWN else float("nan"),
                  course_deg=m.cog / 100.0 if m.cog != _UINT16_UNKNOWN else float("nan"),
                  utc_time_s=utc)


def _truth_from(group: dict[str, tuple[int, Any]], us: int, m: Any, origin: Origin) -> TruthRecord:
    north, east = origin.to_ned(m.lat_int / 1e7, m.lon_int / 1e7)
    dfa = _same(group, "DEBUG_FLOAT_ARRAY", us)
    if dfa is not None and dfa.array_id == ARRAY_TRUTH:
        d = dfa.data
        extra = d[:10]
    else:  # a SIM_STATE from elsewhere: what it does not carry is unknown
        extra = [float("nan")] * 10
    return TruthRecord(
        t_s=tlog_us_to_t_s(us), north_m=north, east_m=east, down_m=origin.alt_m - m.alt,
        roll_rad=m.roll, pitch_rad=m.pitch, heading_rad=m.yaw,
        vel_ned_mps=np.array([m.vn, m.ve, m.vd]), accel_ned_mps2=np.array([m.xacc, m.yacc, m.zacc]),
        gyro_frd_radps=np.array([m.xgyro, m.ygyro, m.zgyro]), nu_r_mps=np.array(extra[0:3]),
        current_ned_mps=np.array(extra[3:6]), wave_heading_rad=extra[6], rudder_rad=extra[7],
        stern_plane_rad=extra[8], rpm=extra[9])


def _nav_from(group: dict[str, tuple[int, Any]], us: int, m: Any, strategy: str,
              origin: Origin | None = None) -> NavEstimate | None:
    dfa = _same(group, "DEBUG_FLOAT_ARRAY", us)
    if dfa is None or dfa.array_id not in (ARRAY_NAV, ARRAY_NAV2):
        return None
    d = dfa.data
    north, east = float(m.x), float(m.y)
    if dfa.array_id == ARRAY_NAV2:
        vc, beta = d[7], d[8]
        north += d[9]
        east += d[10]
    else:
        spd = _same(group, "cur_spd", us)
        cdir = _same(group, "cur_dir", us)
        if spd is None or cdir is None:
            return None
        vc, beta = spd.value, cdir.value
    gpi = _same(group, "GLOBAL_POSITION_INT", us)
    if gpi is not None:
        lat, lon = gpi.lat / 1e7, gpi.lon / 1e7
    elif origin is not None:
        lat, lon = origin.to_geodetic(north, east)
    else:
        lat = lon = float("nan")
    return NavEstimate(t_s=tlog_us_to_t_s(us), strategy=strategy, north_m=north, east_m=east, heading_rad=d[3],
                       u_mps=d[0], v_mps=d[1], r_radps=d[2], current_speed_mps=vc,
                       current_dir_rad=beta, std_north_m=d[4], std_east_m=d[5], down_m=m.z,
                       lat_deg=lat, lon_deg=lon, health=int(d[6]))
