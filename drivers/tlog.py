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
messages are built with pymavlink's v20 ``ardupilotmega`` module, so ``mavutil.mavlink_connection(path)``
(its default dialect ``all`` includes ardupilotmega unchanged), MAVExplorer and mavlogdump read these files as
they are. Speed: the writer packs the per-sample records in bulk (``TlogWriter``); ``read_tlog`` takes the
records from one compiled scan of the file (``drivers.tlogscan``: pymavlink's message definitions, every
payload of a type decoded at once) and assembles the streams as numpy columns, the objects built when a
stream is first iterated (``Records``).
"""

from __future__ import annotations

import math
import os
import struct
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from operator import attrgetter
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple, Protocol

import numpy as np

import drivers  # noqa: F401  (sets MAVLINK20 before pymavlink's mavutil is imported)
from drivers.mavframe import FramePacker, tlog_records_of
from drivers.tlogscan import TlogScan, message_dtype, scan_tlog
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




def _t_rest(t_s: float, us: int) -> tuple[float, float, float]:
    """What a record's timestamp (4 us grid) leaves of ``t_s``, as a float32 triple: the reader adds it back
    and has the double the tick used (the circle manoeuvre's fit and the placement of a fix on
    its sample read the fixes' own times)."""
    return _split3(t_s - tlog_us_to_t_s(us))  # exact: the two are within 2 us of each other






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
# The writer's queue: samples packed in bulk
# --------------------------------------------------------------------------------------------------

QUEUED_ENTRIES = 512  # queued calls before they are packed (the recorder's 100 Hz records: about a second's)
_IMU, _DEPTH, _CMD, _NAV = range(4)


class _Queued(NamedTuple):
    """A queued sample: its kind, the sample, its record time (fixed epoch) and stamp shift, the sequence number
    of its first message, its component, and what else the kind needs (nav: full, with GLOBAL_POSITION_INT)."""

    kind: int
    sample: Any
    us: int
    shift_us: int
    seq: int
    comp: int
    extra: Any


def _f32a(x: np.ndarray) -> np.ndarray:
    """``_f32`` elementwise: what a float field holds (beyond float32's range: inf, as the wire would)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return x.astype(np.float32).astype(np.float64)


def _rests_arr(v: np.ndarray) -> np.ndarray:
    """The float32 remainders of each value of ``v`` (n, k): (n, 2k), the [mid, lo] of ``_split3`` of each (its
    hi is what the float field holds, so only the remainders need a place); 0, 0 for a value not finite."""
    hi = _f32a(v)
    with np.errstate(invalid="ignore"):
        r = np.where(np.isfinite(v), v - hi, 0.0)
    mid = _f32a(r)
    lo = _f32a(r - mid)
    return np.stack([mid, lo], axis=2).reshape(v.shape[0], -1)


def _split3_arr(v: np.ndarray) -> np.ndarray:
    """``_split3`` elementwise: (n, 3)."""
    fin = np.isfinite(v)
    hi = np.where(fin, _f32a(v), v)
    with np.errstate(invalid="ignore"):
        r = np.where(fin, v - hi, 0.0)
    mid = _f32a(r)
    lo = _f32a(r - mid)
    return np.stack([hi, mid, lo], axis=1)


def _times(q: list[_Queued]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Record time (us, fixed epoch), its time_boot_ms and the record stamp of each entry."""
    us = np.array([e.us for e in q], dtype=np.int64)
    stamp = us + np.array([e.shift_us for e in q], dtype=np.int64)
    return us, ((us - TLOG_EPOCH_US) // 1000) % 2**32, stamp


def _fields(objs: Sequence[Any], *names: str) -> np.ndarray:
    """The objects' fields, one attribute fetch per object: (n,) for one scalar field, (n, k) for k scalar
    fields or one vector field, (n, k, m) for k vector fields of length m."""
    get = attrgetter(*names)
    return np.array([get(o) for o in objs], dtype=np.float64)


def _frames_of(q: list[_Queued], rows: list[tuple[Any, np.ndarray, np.ndarray]], n_rows: int,
               row_of_entry: np.ndarray, stamp: np.ndarray, last_row: np.ndarray) -> tuple[bytes, np.ndarray]:
    """The records of the queued entries: ``rows`` (message class, payload records, their row numbers) laid out
    in ``n_rows`` rows, entry e's from ``row_of_entry[e]`` to ``last_row[e]``; returns the bytes and where each
    entry's records end."""
    entry = np.repeat(np.arange(len(q)), np.diff(np.append(row_of_entry, n_rows)))
    seq = np.array([e.seq for e in q], dtype=np.int64)[entry] + (np.arange(n_rows) - row_of_entry[entry])
    comp = np.array([e.comp for e in q], dtype=np.int64)[entry]
    buf, ends = _records(rows, n_rows, seq, comp, stamp[entry])
    return buf, ends[last_row]


def _records(rows: list[tuple[Any, np.ndarray, np.ndarray]], n_rows: int, seq: np.ndarray, comp: np.ndarray,
             stamp: np.ndarray) -> tuple[bytes, np.ndarray]:
    """The records of ``rows`` (message class, payload records, their row numbers) laid out in ``n_rows`` rows,
    row r sent with sequence number ``seq[r]`` from ``comp[r]``, stamped ``stamp[r]``; the bytes and where each
    row's record ends."""
    width = max(cls.unpacker.size for cls, _, _ in rows)
    payload = np.zeros((n_rows, width), dtype=np.uint8)
    # each row's message size, id and CRC extra, set per message class (not per row: a pack is thousands of rows)
    size, ids, extra = (np.zeros(n_rows, dtype=np.int64) for _ in range(3))
    for cls, arr, at in rows:
        payload[at, :arr.dtype.itemsize] = arr.view(np.uint8).reshape(len(arr), -1)
        size[at], ids[at], extra[at] = cls.unpacker.size, cls.id, cls.crc_extra
    return tlog_records_of(payload, size, ids, extra, seq, TLOG_SYSID, comp, stamp)


def _dfa_rows(n: int, stamp: np.ndarray, name: bytes, array_id: int, data: np.ndarray) -> np.ndarray:
    d = np.zeros(n, dtype=message_dtype(mav2.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY))
    d["time_usec"], d["name"], d["array_id"] = stamp, name, array_id
    d["data"][:, :data.shape[1]] = data
    return d


@dataclass(frozen=True, eq=False)
class ImuColumns(Sequence[ImuSample]):
    """AHRS samples as numpy columns, one row a sample, the fields of ``ImuSample`` by the same names (float64;
    the three integers int64): what a bulk reader (the sea-trial import's) holds instead of an object per
    sample, and what ``TlogWriter.write_ticks`` packs. A sequence of ``ImuSample``: an item is built when
    asked for (the same values: each column holds the float a sample's field would), a slice or an index
    array is the columns' rows."""

    t_s: np.ndarray  # (n,)
    quat_wxyz: np.ndarray  # (n, 4)
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    heading_rad: np.ndarray
    gyro_frd_radps: np.ndarray  # (n, 3)
    accel_frd_mps2: np.ndarray
    free_accel_ned_mps2: np.ndarray
    mag_frd: np.ndarray
    status_word: np.ndarray  # (n,) int64
    packet_counter: np.ndarray
    sample_time_fine: np.ndarray

    def __len__(self) -> int:
        return len(self.t_s)

    def __getitem__(self, i: Any) -> Any:
        if isinstance(i, (int, np.integer)):
            return next(iter(self.take(np.array([range(len(self))[i]]))))
        return self.take(i)

    def __iter__(self) -> Any:
        vec = [list(map(tuple, getattr(self, f).tolist())) for f in _COL_VECS]
        return map(ImuSample, self.t_s.tolist(), vec[0], self.roll_rad.tolist(), self.pitch_rad.tolist(),
                   self.heading_rad.tolist(), vec[1], vec[2], vec[3], vec[4], self.status_word.tolist(),
                   self.packet_counter.tolist(), self.sample_time_fine.tolist())

    def take(self, rows: Any) -> ImuColumns:
        """The rows ``rows`` (a slice, an index or a boolean array)."""
        return ImuColumns(*(getattr(self, f)[rows] for f in _COL_FIELDS))

    @classmethod
    def of(cls, samples: Sequence[ImuSample]) -> ImuColumns:
        """The columns of ``samples`` (itself when it is columns), one attribute fetch per sample."""
        if isinstance(samples, ImuColumns):
            return samples
        n = len(samples)
        scal = _fields(samples, "t_s", "roll_rad", "pitch_rad", "heading_rad").reshape(n, 4)
        vecs = _fields(samples, "quat_wxyz").reshape(n, 4)
        v3 = _fields(samples, "gyro_frd_radps", "accel_frd_mps2", "free_accel_ned_mps2", "mag_frd").reshape(n, 4, 3)
        get_ints = attrgetter("status_word", "packet_counter", "sample_time_fine")
        ints = np.array([get_ints(s) for s in samples], dtype=np.int64).reshape(n, 3)
        return cls(scal[:, 0], vecs, scal[:, 1], scal[:, 2], scal[:, 3], v3[:, 0], v3[:, 1], v3[:, 2], v3[:, 3],
                   ints[:, 0], ints[:, 1], ints[:, 2])

    @classmethod
    def concat(cls, parts: Sequence[ImuColumns]) -> ImuColumns:
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in _COL_FIELDS))


_COL_FIELDS = ("t_s", "quat_wxyz", "roll_rad", "pitch_rad", "heading_rad", "gyro_frd_radps", "accel_frd_mps2",
               "free_accel_ned_mps2", "mag_frd", "status_word", "packet_counter", "sample_time_fine")
_COL_VECS = ("quat_wxyz", "gyro_frd_radps", "accel_frd_mps2", "free_accel_ned_mps2", "mag_frd")


@dataclass(frozen=True)
class CommandColumns:
    """Actuator commands as columns (``ActuatorCommand``'s fields but the time: ``write_ticks`` logs each at
    its sample's)."""

    rudder_rad: np.ndarray
    stern_plane_rad: np.ndarray
    thruster_rpm: np.ndarray
    thruster_on: np.ndarray  # bool

    @classmethod
    def of(cls, commands: Sequence[ActuatorCommand]) -> CommandColumns:
        c = _fields(commands, "rudder_rad", "stern_plane_rad", "thruster_rpm", "thruster_on").reshape(len(commands), 4)
        return cls(c[:, 0], c[:, 1], c[:, 2], c[:, 3] != 0.0)


def _imu_payloads(c: ImuColumns, us: np.ndarray, ms: np.ndarray, stamp: np.ndarray) -> list[tuple[Any, np.ndarray]]:
    """HIGHRES_IMU, ATTITUDE, DEBUG_FLOAT_ARRAY "mti", ATTITUDE_QUATERNION payloads of each sample."""
    n = len(c)
    t = c.t_s
    rpy = np.stack([c.roll_rad, c.pitch_rad, c.heading_rad], axis=1)
    acc, gyr, mag, free, quat = c.accel_frd_mps2, c.gyro_frd_radps, c.mag_frd, c.free_accel_ned_mps2, c.quat_wxyz
    hr = np.zeros(n, dtype=message_dtype(mav2.MAVLINK_MSG_ID_HIGHRES_IMU))
    hr["time_usec"] = stamp
    for k, ax in enumerate("xyz"):
        hr[f"{ax}acc"], hr[f"{ax}gyro"], hr[f"{ax}mag"] = acc[:, k], gyr[:, k], mag[:, k]
    hr["fields_updated"] = _HIGHRES_FIELDS_ACC_GYRO_MAG
    att = np.zeros(n, dtype=message_dtype(mav2.MAVLINK_MSG_ID_ATTITUDE))
    att["time_boot_ms"], att["roll"], att["pitch"], att["yaw"] = ms, rpy[:, 0], rpy[:, 1], rpy[:, 2]
    att["rollspeed"], att["pitchspeed"], att["yawspeed"] = gyr[:, 0], gyr[:, 1], gyr[:, 2]
    status, stf = c.status_word & 0xFFFFFFFF, c.sample_time_fine & 0xFFFFFFFF
    t_rest = _split3_arr(t - (us - TLOG_EPOCH_US) / 1e6)
    data = np.concatenate([free, np.stack([status >> 16, status & 0xFFFF, c.packet_counter & 0xFFFF, stf >> 16,
                                           stf & 0xFFFF], axis=1).astype(np.float64),
                           _rests_arr(np.concatenate([rpy, quat], axis=1)), t_rest], axis=1)
    dfa = _dfa_rows(n, stamp, b"mti", ARRAY_MTI2, data)
    aq = np.zeros(n, dtype=message_dtype(mav2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION))
    aq["time_boot_ms"] = ms
    aq["q1"], aq["q2"], aq["q3"], aq["q4"] = quat[:, 0], quat[:, 1], quat[:, 2], quat[:, 3]
    aq["rollspeed"], aq["pitchspeed"], aq["yawspeed"] = gyr[:, 0], gyr[:, 1], gyr[:, 2]
    return [(mav2.MAVLink_highres_imu_message, hr), (mav2.MAVLink_attitude_message, att),
            (mav2.MAVLink_debug_float_array_message, dfa), (mav2.MAVLink_attitude_quaternion_message, aq)]


def _pack_imu(q: list[_Queued]) -> tuple[bytes, np.ndarray]:
    """HIGHRES_IMU, ATTITUDE, DEBUG_FLOAT_ARRAY "mti", ATTITUDE_QUATERNION of each sample (``write_imu``)."""
    n = len(q)
    us, ms, stamp = _times(q)
    first = 4 * np.arange(n)
    rows = [(cls, arr, first + k) for k, (cls, arr) in
            enumerate(_imu_payloads(ImuColumns.of([e.sample for e in q]), us, ms, stamp))]
    return _frames_of(q, rows, 4 * n, first, stamp, first + 3)


def _pack_depth(q: list[_Queued]) -> tuple[bytes, np.ndarray]:
    """SCALED_PRESSURE of each depth sample (``write_depth``)."""
    n = len(q)
    _, ms, stamp = _times(q)
    sp = np.zeros(n, dtype=message_dtype(mav2.MAVLINK_MSG_ID_SCALED_PRESSURE))
    sp["time_boot_ms"], sp["press_abs"] = ms, depth_to_press_abs_hpa(_fields([e.sample for e in q], "depth_m"))
    first = np.arange(n)
    return _frames_of(q, [(mav2.MAVLink_scaled_pressure_message, sp, first)], n, first, stamp, first)


def _command_payloads(c: CommandColumns, stamp: np.ndarray) -> list[tuple[Any, np.ndarray]]:
    """DEBUG_FLOAT_ARRAY "cmd" and ACTUATOR_CONTROL_TARGET payloads of each command."""
    n = len(stamp)
    v = np.stack([c.rudder_rad, c.stern_plane_rad, c.thruster_rpm, np.where(c.thruster_on, 1.0, 0.0)], axis=1)
    dfa = _dfa_rows(n, stamp, b"cmd", ARRAY_CMD, _rests_arr(v[:, :3]))
    act = np.zeros(n, dtype=message_dtype(mav2.MAVLINK_MSG_ID_ACTUATOR_CONTROL_TARGET))
    act["time_usec"] = stamp
    act["controls"][:, :4] = v  # the float32 controls are the doubles' top parts
    return [(mav2.MAVLink_debug_float_array_message, dfa), (mav2.MAVLink_actuator_control_target_message, act)]


def _pack_commands(q: list[_Queued]) -> tuple[bytes, np.ndarray]:
    """DEBUG_FLOAT_ARRAY "cmd" and ACTUATOR_CONTROL_TARGET of each command (``write_command``)."""
    n = len(q)
    _, _, stamp = _times(q)
    first = 2 * np.arange(n)
    rows = [(cls, arr, first + k) for k, (cls, arr) in
            enumerate(_command_payloads(CommandColumns.of([e.sample for e in q]), stamp))]
    return _frames_of(q, rows, 2 * n, first, stamp, first + 1)


def _pack_nav(q: list[_Queued]) -> tuple[bytes, np.ndarray]:
    """Each estimate's NAMED_VALUE_FLOATs (full), DEBUG_FLOAT_ARRAY "nav", GLOBAL_POSITION_INT (full, with a
    position) and LOCAL_POSITION_NED (``write_nav``)."""
    n = len(q)
    _, ms, stamp = _times(q)
    full = np.array([e.extra[0] for e in q], dtype=bool)
    gpi = np.array([e.extra[1] for e in q], dtype=bool)
    count = 2 + 2 * full + gpi
    first = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
    dfa_at = first + 2 * full
    lpn_at = dfa_at + 1 + gpi
    f = _fields([e.sample for e in q], "north_m", "east_m", "down_m", "u_mps", "v_mps", "r_radps", "heading_rad",
                "std_north_m", "std_east_m", "health", "current_speed_mps", "current_dir_rad").reshape(n, 12)
    north, east, down, u, v, hdg, vc, beta = f[:, 0], f[:, 1], f[:, 2], f[:, 3], f[:, 4], f[:, 6], f[:, 10], f[:, 11]
    x, y = _f32a(north), _f32a(east)
    # float32 holds north/east to ~0.1 mm at km; the remainders restore them to ~1e-11 m for replay checks
    data = np.stack([u, v, f[:, 5], hdg, f[:, 7], f[:, 8], f[:, 9], vc, beta, north - x, east - y], axis=1)
    dfa = _dfa_rows(n, stamp, b"nav", ARRAY_NAV2, data)
    cos = np.array([math.cos(h) for h in hdg.tolist()])  # libm's, as the scalar writer had them
    sin = np.array([math.sin(h) for h in hdg.tolist()])
    vn = cos * u - sin * v
    ve = sin * u + cos * v
    lpn = np.zeros(n, dtype=message_dtype(mav2.MAVLINK_MSG_ID_LOCAL_POSITION_NED))
    lpn["time_boot_ms"], lpn["x"], lpn["y"], lpn["z"], lpn["vx"], lpn["vy"] = ms, x, y, down, vn, ve
    rows = [(mav2.MAVLink_debug_float_array_message, dfa, dfa_at),
            (mav2.MAVLink_local_position_ned_message, lpn, lpn_at)]
    if full.any():
        nvf_dt = message_dtype(mav2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT)
        for k, (name, val) in enumerate(((b"cur_spd", vc), (b"cur_dir", beta))):
            nvf = np.zeros(int(full.sum()), dtype=nvf_dt)
            nvf["time_boot_ms"], nvf["name"], nvf["value"] = ms[full], name, val[full]
            rows.append((mav2.MAVLink_named_value_float_message, nvf, first[full] + k))
    if gpi.any():
        g = np.zeros(int(gpi.sum()), dtype=message_dtype(mav2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT))
        for j, i in enumerate(np.flatnonzero(gpi).tolist()):
            e = q[i].sample
            alt_mm = round(-e.down_m * 1e3) if math.isfinite(e.down_m) else 0
            heading = round(math.degrees(e.heading_rad) * 100.0) % 36000 if math.isfinite(e.heading_rad) \
                else _UINT16_UNKNOWN
            g[j] = (int(ms[i]), _deg_e7(e.lat_deg), _deg_e7(e.lon_deg), alt_mm, alt_mm, _cms(float(vn[i])),
                    _cms(float(ve[i])), 0, heading)
        rows.append((mav2.MAVLink_global_position_int_message, g, dfa_at[gpi] + 1))
    return _frames_of(q, rows, int(count.sum()), first, stamp, lpn_at)


def _cms(v: float) -> int:
    """m/s as GLOBAL_POSITION_INT's cm/s (int16, saturated; 0 when unknown)."""
    return int(min(max(round(v * 100.0), -32767), 32767)) if math.isfinite(v) else 0


_PACK_KIND = {_IMU: _pack_imu, _DEPTH: _pack_depth, _CMD: _pack_commands, _NAV: _pack_nav}


# --------------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------------


TICKS_PER_PACK = 8192  # samples packed together by write_ticks (6 records each: about 12 MB of payload rows)


def _packer(msg_class: Any) -> FramePacker:
    packer = _PACKERS.get(msg_class)
    if packer is None:
        packer = _PACKERS[msg_class] = FramePacker(msg_class)
    return packer


class TlogWriter:
    """Writes samples as a MAVLink 2 tlog. Use as a context manager; output depends only on the input.

    The per-sample records (``write_imu``, ``write_command``, ``write_depth``, ``write_nav``: a dozen messages per
    AHRS sample) are queued as they come and packed together, in bulk (``_pack``: each stream's fields as numpy
    columns, the frames by ``drivers.mavframe.tlog_records``), when ``QUEUED_ENTRIES`` have gathered and at every
    ``flush`` and ``close``; what comes rarely (texts, fixes, truth, ground-station traffic) is packed as it
    comes and queued in its place. The bytes are those of packing each message with pymavlink, in the order of
    the calls; sequence numbers are counted per component at the call."""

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
        self._queue: list[Any] = []  # in call order: packed records (bytes) and samples to pack (_Queued)

    # -- context manager --------------------------------------------------------------------------
    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        if not self._f.closed:
            self._pack()
            self._f.close()

    def flush(self) -> None:
        """Pack what is queued and hand it to the system (what a kill then keeps)."""
        self._pack()
        self._f.flush()

    def _queue_put(self, entry: Any) -> None:
        self._queue.append(entry)
        if len(self._queue) >= QUEUED_ENTRIES:
            self._pack()

    def _pack(self) -> None:
        """Write the queue: its samples packed in bulk, per kind, each entry's records in its place."""
        q, self._queue = self._queue, []
        if not q:
            return
        chunks: list[Any] = list(q)
        kinds: dict[int, list[int]] = {}
        for i, e in enumerate(q):
            if type(e) is _Queued:
                kinds.setdefault(e.kind, []).append(i)
        for kind, idx in kinds.items():
            buf, ends = _PACK_KIND[kind]([q[i] for i in idx])
            view = memoryview(buf)
            start = 0
            for i, end in zip(idx, ends.tolist(), strict=True):
                chunks[i] = view[start:end]
                start = end
        self._f.write(b"".join(chunks))

    def _reserve(self, component: int, n: int) -> int:
        """The sequence number of the first of ``n`` messages from ``component``; counts them."""
        seq = self._seq.get(component, 0)
        self._seq[component] = (seq + n) % 256
        self.records += n
        return seq

    # -- low level ---------------------------------------------------------------------------------
    def _put(self, us: int, msg: Any, component: int) -> None:
        # One sequence counter per component, as each would keep on a real link (pymavlink's loss count).
        self._mav.srcComponent = component
        self._mav.seq = self._seq.get(component, 0)
        buf = msg.pack(self._mav)
        self._seq[component] = (self._mav.seq + 1) % 256
        self._queue_put(struct.pack(">Q", us + self._shift_us) + buf)
        self.records += 1

    def _emit(self, us: int, component: int, msg_class: Any, *args: Any) -> None:
        """``_put`` of ``msg_class(*args)`` without building the message (``drivers.mavframe``: same bytes)."""
        packer = _PACKERS.get(msg_class)
        if packer is None:
            packer = _PACKERS[msg_class] = FramePacker(msg_class)
        seq = self._reserve(component, 1)
        self._queue_put(_US.pack(us + self._shift_us) + packer.pack(seq, TLOG_SYSID, component, *args))

    def write_message(self, t_s: float, msg: Any, link: int = 0) -> None:
        """Log any MAVLink message at ``t_s``: a received (or already packed) one byte for byte, with its
        own source ids; a freshly built one is packed here from COMP_SAMPLES. ``link`` (0..3) goes in the
        timestamp's two low bits, where pymavlink reads a tlog record's link number."""
        if not 0 <= link <= TLOG_LINK_MASK:
            raise ValueError(f"link {link!r}: a tlog record carries a link number of 0 to {TLOG_LINK_MASK}")
        us = t_s_to_tlog_us(t_s)
        buf = bytes(msg.get_msgbuf())
        if buf:
            self._queue_put(struct.pack(">Q", us + self._shift_us + link) + buf)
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

    # -- samples ---------------------------------------------------------------------------------
    def write_imu(self, s: ImuSample) -> None:
        """HIGHRES_IMU, ATTITUDE, DEBUG_FLOAT_ARRAY "mti" and ATTITUDE_QUATERNION (module docstring), queued."""
        us = t_s_to_tlog_us(s.t_s)
        self._queue_put(_Queued(_IMU, s, us, self._shift_us, self._reserve(COMP_SAMPLES, 4), COMP_SAMPLES, 4))

    def write_imu_with_commands(self, samples: Sequence[ImuSample], commands: Sequence[ActuatorCommand]) -> None:
        """For each sample in turn, ``write_imu(s)`` then ``write_command`` of ``commands[k]`` logged at the sample's
        time (its own ``t_s`` unused: the command in force at the sample, as the recorder logs it): the same
        records, byte for byte, queued a batch at a time instead of two calls a sample (a sea-trial import writes
        an hour of samples at once). A time that is not finite or out of range raises as ``write_imu`` does."""
        n = len(samples)
        if len(commands) != n:
            raise ValueError(f"write_imu_with_commands: {n} samples but {len(commands)} commands")
        if not n:
            return
        t = np.array([s.t_s for s in samples], dtype=np.float64)
        q = TLOG_TIME_QUANTUM_US
        with np.errstate(invalid="ignore", over="ignore"):
            steps = np.round(t * 1e6 / q)  # round half to even, as t_s_to_tlog_us's round
        if not (np.isfinite(t).all() and (np.abs(steps) < 2**52).all()):
            for s, c in zip(samples, commands, strict=True):  # the per-call path, its errors
                self.write_imu(s)
                self.write_command(replace(c, t_s=s.t_s))
            return
        us = (TLOG_EPOCH_US + steps.astype(np.int64) * q).tolist()
        if not (min(us) >= 0 and max(us) < 2**64):
            raise ValueError(f"t_s={samples[int(np.argmin(t))].t_s!r} is outside what a tlog timestamp can hold")
        comp, shift = COMP_SAMPLES, self._shift_us
        step = QUEUED_ENTRIES // 2
        for a in range(0, n, step):
            seq = self._seq.get(comp, 0)
            for k in range(a, min(a + step, n)):
                u = us[k]
                self._queue.append(_Queued(_IMU, samples[k], u, shift, seq, comp, 4))
                self._queue.append(_Queued(_CMD, commands[k], u, shift, (seq + 4) % 256, comp, 2))
                seq = (seq + 6) % 256
            self._seq[comp] = seq
            self.records += 6 * (min(a + step, n) - a)
            if len(self._queue) >= QUEUED_ENTRIES:
                self._pack()

    def write_gps(self, fix: GpsFix) -> None:
        self._queue_put(self._gps_records(fix, self._reserve(COMP_SAMPLES, 2)))

    def _gps_records(self, fix: GpsFix, seq: int) -> bytes:
        """DEBUG_FLOAT_ARRAY "gps" and GPS_RAW_INT of a fix, sequence numbers ``seq`` and the next."""
        us = t_s_to_tlog_us(fix.t_s)
        fix_type = _GGA_TO_FIX_TYPE.get(int(fix.fix_quality),
                                        mav2.GPS_FIX_TYPE_3D_FIX if fix.fix_quality > 0 else mav2.GPS_FIX_TYPE_NO_FIX)
        utc_us = (TLOG_EPOCH_US + round(fix.utc_time_s * 1e6)) if math.isfinite(fix.utc_time_s) else 0
        cog = round(fix.course_deg * 100.0) % 36000 if math.isfinite(fix.course_deg) else _UINT16_UNKNOWN
        sats = _SATS_UNKNOWN if fix.num_sats < 0 else min(int(fix.num_sats), 254)
        alt_mm = round(fix.alt_m * 1e3) if math.isfinite(fix.alt_m) else 0
        stamp = _US.pack(us + self._shift_us)
        return (stamp + _packer(mav2.MAVLink_debug_float_array_message).pack(
                    seq, TLOG_SYSID, COMP_SAMPLES, us + self._shift_us, b"gps", ARRAY_GPS,
                    _dfa((*_split3(fix.lat_deg), *_split3(fix.lon_deg), *_t_rest(fix.t_s, us))))
                + stamp + _packer(mav2.MAVLink_gps_raw_int_message).pack(
                    (seq + 1) % 256, TLOG_SYSID, COMP_SAMPLES, utc_us, fix_type, _deg_e7(fix.lat_deg),
                    _deg_e7(fix.lon_deg), alt_mm, _u16_or_unknown(fix.hdop, 100.0), _UINT16_UNKNOWN,
                    _u16_or_unknown(fix.speed_mps, 100.0), cog, sats))

    def write_ticks(self, imu: ImuColumns, commands: CommandColumns, fixes: Sequence[GpsFix],
                    fix_at: np.ndarray) -> None:
        """A run of ticks as the recorder logs them, from columns: before sample k, the fixes whose ``fix_at``
        is k (``len(imu)``: after the last), then ``write_imu`` of sample k and ``write_command`` of command k
        logged at the sample's time. The same bytes as those calls in that order (a fix placed before an
        earlier one's place goes where the earlier went, as calls in fix order put it), packed
        ``TICKS_PER_PACK`` samples at a time with no object per sample: a sea-trial import writes an hour of
        samples at once. A time that is not finite or out of range raises as ``write_imu`` does."""
        n = len(imu)
        if len(commands.thruster_rpm) != n or len(fix_at) != len(fixes):
            raise ValueError(f"write_ticks: {n} samples, {len(commands.thruster_rpm)} commands, {len(fixes)} fixes "
                             f"and {len(fix_at)} places")
        t = imu.t_s
        q = TLOG_TIME_QUANTUM_US
        with np.errstate(invalid="ignore", over="ignore"):
            steps = np.round(t * 1e6 / q)  # round half to even, as t_s_to_tlog_us's round
        bad = ~(np.isfinite(t) & (np.abs(steps) < 2**52))
        if bad.any():
            t_s_to_tlog_us(float(t[np.argmax(bad)]))  # raises what write_imu raises
        us_all = TLOG_EPOCH_US + steps.astype(np.int64) * q
        if n and not (int(us_all.min()) >= 0 and int(us_all.max()) < 2**64):
            raise ValueError(f"t_s={float(t[int(np.argmin(t))])!r} is outside what a tlog timestamp can hold")
        self._pack()  # what is queued goes first
        comp, s0 = COMP_SAMPLES, self._seq.get(COMP_SAMPLES, 0)
        pos = np.maximum.accumulate(np.minimum(np.asarray(fix_at, dtype=np.int64), n)) if len(fixes) else \
            np.zeros(0, dtype=np.int64)
        # sample k's first sequence number: 6 per sample and 2 per fix before it
        before = np.searchsorted(pos, np.arange(n), side="right")
        seq_sample = s0 + 6 * np.arange(n, dtype=np.int64) + 2 * before
        seq_fix = s0 + 6 * pos + 2 * np.arange(len(fixes), dtype=np.int64)
        gps = [self._gps_records(f, int(sq) % 256) for f, sq in zip(fixes, seq_fix.tolist(), strict=True)]
        fix_k = 0
        offsets = np.arange(6, dtype=np.int64)
        for a in range(0, max(n, 1), TICKS_PER_PACK):
            b = min(a + TICKS_PER_PACK, n)
            m = b - a
            pieces: list[Any] = []
            if m:
                us = us_all[a:b]
                stamp = us + self._shift_us
                ms = ((us - TLOG_EPOCH_US) // 1000) % 2**32
                first = 6 * np.arange(m)
                c = CommandColumns(*(getattr(commands, f)[a:b] for f in
                                     ("rudder_rad", "stern_plane_rad", "thruster_rpm", "thruster_on")))
                rows = [(cls, arr, first + k) for k, (cls, arr) in
                        enumerate(_imu_payloads(imu.take(slice(a, b)), us, ms, stamp)
                                  + _command_payloads(c, stamp))]
                seq = (seq_sample[a:b, None] + offsets).reshape(-1)
                buf, ends = _records(rows, 6 * m, seq, np.full(6 * m, comp, dtype=np.int64), np.repeat(stamp, 6))
                view = memoryview(buf)
                sample_end = ends[first + 5].tolist()
                start = 0
                while fix_k < len(fixes) and pos[fix_k] < b:
                    k = int(pos[fix_k]) - a
                    cut = sample_end[k - 1] if k > 0 else 0
                    pieces += [view[start:cut], gps[fix_k]]
                    start = cut
                    fix_k += 1
                pieces.append(view[start:])
            if b == n:
                pieces += gps[fix_k:]
                fix_k = len(fixes)
            self._f.write(b"".join(pieces))
        self._seq[comp] = int((s0 + 6 * n + 2 * len(fixes)) % 256)
        self.records += 6 * n + 2 * len(fixes)

    def write_depth(self, s: DepthSample) -> None:
        us = t_s_to_tlog_us(s.t_s)
        self._queue_put(_Queued(_DEPTH, s, us, self._shift_us, self._reserve(COMP_SAMPLES, 1), COMP_SAMPLES, 1))

    def write_command(self, c: ActuatorCommand) -> None:
        """DEBUG_FLOAT_ARRAY "cmd" (the float32 remainders) and ACTUATOR_CONTROL_TARGET, queued."""
        us = t_s_to_tlog_us(c.t_s)
        self._queue_put(_Queued(_CMD, c, us, self._shift_us, self._reserve(COMP_SAMPLES, 2), COMP_SAMPLES, 2))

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
        comp = self._nav_component(e.strategy, us)
        gpi = full and math.isfinite(e.lat_deg) and math.isfinite(e.lon_deg)
        n = 2 + (2 if full else 0) + (1 if gpi else 0)
        self._queue_put(_Queued(_NAV, e, us, self._shift_us, self._reserve(comp, n), comp, (full, gpi)))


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


def warm_up() -> None:
    """Load (or compile, on a cold cache) the writer's compiled packing kernel now, by packing one sample to
    nowhere: the first batch a recorder packs must not pay for it on the app's loop (a fresh install's cold cache
    compiled it there in 3.9 s; ``app.kernel_watch``)."""
    still = ImuSample(t_s=0.0, quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0, heading_rad=0.0,
                      gyro_frd_radps=(0.0, 0.0, 0.0), accel_frd_mps2=(0.0, 0.0, -9.81))
    with TlogWriter(os.devnull) as w:
        w.write_imu(still)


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
    imu: Sequence[ImuSample] = field(default_factory=list)
    gps: Sequence[GpsFix] = field(default_factory=list)
    depth: Sequence[DepthSample] = field(default_factory=list)
    commands: Sequence[ActuatorCommand] = field(default_factory=list)
    truth: Sequence[TruthRecord] = field(default_factory=list)
    nav: Sequence[NavEstimate] = field(default_factory=list)
    texts: list[tuple[float, int, str]] = field(default_factory=list)  # STATUSTEXT of COMP_SAMPLES: t_s, severity
    steps: Sequence[TickStep] = field(default_factory=list)  # read_tlog(steps=True): the samples with their inputs
    origin: Origin | None = None
    message_counts: Counter[str] = field(default_factory=Counter)
    records: int = 0
    bad_records: int = 0  # damaged stretches (bad CRC, garbage, unknown frames) skipped, each counted once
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


class Records(Sequence[Any]):
    """One stream of a tlog: its columns (``rows``, a numpy structured array, one row per sample, the fields
    named as the sample type's) and the project's objects built from them the first time they are asked for.
    Reading a log costs the columns only; a reader that takes the rows (a batch kernel) never builds the
    objects, one that iterates gets the same objects a list would hold."""

    __slots__ = ("_build", "_items", "rows")

    def __init__(self, rows: np.ndarray, build: Any) -> None:
        self.rows = rows
        self._build = build
        self._items: list[Any] | None = None

    def _all(self) -> list[Any]:
        if self._items is None:
            self._items = self._build(self.rows) if len(self.rows) else []
        return self._items

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: Any) -> Any:
        return self._all()[i]

    def __iter__(self) -> Any:
        return iter(self._all())

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Records | list | tuple):
            return self._all() == list(other)
        return NotImplemented

    __hash__ = None  # type: ignore[assignment]

    def __reduce__(self) -> tuple[Any, ...]:
        return (list, (self._all(),))  # pickled (to another process) as the list of its objects

    def __repr__(self) -> str:
        return f"Records({len(self)} rows: {', '.join(self.rows.dtype.names or ())})"


def _keep_mask(streams: Iterable[str] | None, msgid: np.ndarray, comp: np.ndarray) -> np.ndarray | None:
    """The records the named streams need (None: every record), for ``records`` and ``message_counts``."""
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
    keep = (comp == COMP_SAMPLES) & np.isin(msgid, np.array(sorted(samples)))
    if "truth" in want:
        keep |= comp == COMP_TRUTH
    if "nav" in want:
        keep |= (comp >= COMP_NAV_FIRST) & (comp <= COMP_NAV_LAST)
    return keep


# the bytes of DEBUG_FLOAT_ARRAY the reader decodes: the header fields and the first floats of data (the most
# any of the project's arrays holds), not all 58
_DFA_DATA_READ = 25
_DFA_READ_BYTES = message_dtype(mav2.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY).fields["data"][1] + 4 * _DFA_DATA_READ
_READ_BYTES = {mav2.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY: _DFA_READ_BYTES}


class _Source:
    """The records of one source (system, component) of a scanned tlog, with the group rule of the writer:
    the messages of a sample share its record time and its last message (``closer``) completes it; a message
    of a group is the last of its kind since the previous closer, taken when its record time is the closer's.
    Rows are frame rows of the scan (file order)."""

    def __init__(self, scan: TlogScan, mask: np.ndarray, us: np.ndarray, closer: int) -> None:
        self.scan = scan
        self.us = us
        self.mask = mask
        self.clears = self.rows(closer)

    def rows(self, msgid: int, where: Any = None) -> np.ndarray:
        """The frame rows of this source holding ``msgid`` (and for which ``where(decoded rows)`` holds)."""
        every = self.scan.rows_of(msgid)
        sel = self.mask[every]
        if where is not None and len(every):
            sel &= where(self.scan.table(msgid, size=_READ_BYTES.get(msgid)))
        return every[sel]

    def same(self, key_rows: np.ndarray, at: np.ndarray) -> np.ndarray:
        """For each row of ``at``: the last of ``key_rows`` before it in its group with its record time, or -1."""
        if not len(key_rows) or not len(at):
            return np.full(len(at), -1, dtype=np.int64)
        k = np.searchsorted(key_rows, at, side="left") - 1
        cand = np.where(k >= 0, key_rows[np.maximum(k, 0)], -1)
        c = np.searchsorted(self.clears, at, side="left") - 1
        last_clear = np.where(c >= 0, self.clears[np.maximum(c, 0)], -1) if len(self.clears) else np.full(len(at), -1)
        ok = (cand > last_clear) & (self.us[np.maximum(cand, 0)] == self.us[at])
        return np.where(ok, cand, -1)


def _values(scan: TlogScan, msgid: int, rows: np.ndarray) -> np.ndarray:
    """The decoded payloads of frame ``rows`` of one message id (rows may hold -1: a zero row there)."""
    have = rows >= 0
    size = _READ_BYTES.get(msgid)
    if have.all():
        return scan.table(msgid, rows, size)
    out = np.zeros(len(rows), dtype=message_dtype(msgid, size))
    if have.any():
        out[have] = scan.table(msgid, rows[have], size)
    return out


def _ints(v: np.ndarray) -> np.ndarray:
    """Integers the writer carries as floats (status words, counters, health), as int64; a value no integer
    (NaN, out of range: a damaged record whose CRC still checks) as 0 rather than the whole log refused."""
    ok = np.isfinite(v) & (np.abs(v) < 2.0**62)
    return np.where(ok, v, 0.0).astype(np.int64)


def _join3_arr(hi: np.ndarray, mid: np.ndarray, lo: np.ndarray) -> np.ndarray:
    return (hi.astype(np.float64) + mid) + lo  # each sum exact: the parts do not overlap


def _to_ned_arr(o: Origin, lat_deg: np.ndarray, lon_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``Origin.to_ned`` elementwise, operation for operation (the same doubles)."""
    r_n, r_e = o.radii_m
    north = np.radians(lat_deg - o.lat_deg) * (r_n + o.alt_m)
    dlon = (lon_deg - o.lon_deg + 180.0) % 360.0 - 180.0
    east = np.radians(dlon) * (r_e + o.alt_m) * math.cos(math.radians(o.lat_deg))
    return north, east


def _to_geodetic_arr(o: Origin, north_m: np.ndarray, east_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``Origin.to_geodetic`` elementwise, operation for operation."""
    r_n, r_e = o.radii_m
    lat = o.lat_deg + np.degrees(north_m / (r_n + o.alt_m))
    lon = o.lon_deg + np.degrees(east_m / ((r_e + o.alt_m) * math.cos(math.radians(o.lat_deg))))
    return lat, (lon + 180.0) % 360.0 - 180.0


def _text_of(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("utf-8", "replace")


_IMU_DTYPE = np.dtype([("t_s", "f8"), ("quat_wxyz", "f8", (4,)), ("roll_rad", "f8"), ("pitch_rad", "f8"),
                       ("heading_rad", "f8"), ("gyro_frd_radps", "f8", (3,)), ("accel_frd_mps2", "f8", (3,)),
                       ("free_accel_ned_mps2", "f8", (3,)), ("mag_frd", "f8", (3,)), ("status_word", "i8"),
                       ("packet_counter", "i8"), ("sample_time_fine", "i8"), ("record", "i8")])
_GPS_DTYPE = np.dtype([("t_s", "f8"), ("lat_deg", "f8"), ("lon_deg", "f8"), ("alt_m", "f8"), ("fix_quality", "i8"),
                       ("num_sats", "i8"), ("hdop", "f8"), ("speed_mps", "f8"), ("course_deg", "f8"),
                       ("utc_time_s", "f8"), ("record", "i8")])
_DEPTH_DTYPE = np.dtype([("t_s", "f8"), ("depth_m", "f8"), ("record", "i8")])
_CMD_DTYPE = np.dtype([("t_s", "f8"), ("thruster_rpm", "f8"), ("rudder_rad", "f8"), ("stern_plane_rad", "f8"),
                       ("thruster_on", "?"), ("record", "i8")])
_NAV_DTYPE = np.dtype([("t_s", "f8"), ("component", "i8"), ("north_m", "f8"), ("east_m", "f8"), ("heading_rad", "f8"),
                       ("u_mps", "f8"), ("v_mps", "f8"), ("r_radps", "f8"), ("current_speed_mps", "f8"),
                       ("current_dir_rad", "f8"), ("std_north_m", "f8"), ("std_east_m", "f8"), ("down_m", "f8"),
                       ("lat_deg", "f8"), ("lon_deg", "f8"), ("health", "i8"), ("record", "i8")])
_TRUTH_DTYPE = np.dtype([("t_s", "f8"), ("north_m", "f8"), ("east_m", "f8"), ("down_m", "f8"), ("roll_rad", "f8"),
                         ("pitch_rad", "f8"), ("heading_rad", "f8"), ("vel_ned_mps", "f8", (3,)),
                         ("accel_ned_mps2", "f8", (3,)), ("gyro_frd_radps", "f8", (3,)), ("nu_r_mps", "f8", (3,)),
                         ("current_ned_mps", "f8", (3,)), ("wave_heading_rad", "f8"), ("rudder_rad", "f8"),
                         ("stern_plane_rad", "f8"), ("rpm", "f8"), ("record", "i8")])
# a step: the index of its AHRS sample in ``imu``, the fixes gps[gps_start:gps_stop] and depths
# depth[depth_start:depth_stop] handed over with it, and its command's index in ``commands`` (-1: none)
_STEP_DTYPE = np.dtype([("imu", "i8"), ("gps_start", "i8"), ("gps_stop", "i8"), ("depth_start", "i8"),
                        ("depth_stop", "i8"), ("command", "i8")])
_FIX_TYPE_TO_GGA_TABLE = np.array([_FIX_TYPE_TO_GGA.get(k, 1) for k in range(256)], dtype=np.int64)


def _build_imu(r: np.ndarray) -> list[ImuSample]:
    q, g, a, f, m = (r[k].tolist() for k in ("quat_wxyz", "gyro_frd_radps", "accel_frd_mps2", "free_accel_ned_mps2",
                                             "mag_frd"))
    return [ImuSample(t, tuple(qi), ro, pi, he, tuple(gi), tuple(ai), tuple(fi), tuple(mi), sw, pc, st)
            for t, qi, ro, pi, he, gi, ai, fi, mi, sw, pc, st in zip(
                r["t_s"].tolist(), q, r["roll_rad"].tolist(), r["pitch_rad"].tolist(), r["heading_rad"].tolist(),
                g, a, f, m, r["status_word"].tolist(), r["packet_counter"].tolist(), r["sample_time_fine"].tolist(),
                strict=True)]


def _columns(r: np.ndarray, names: Sequence[str]) -> list[list[Any]]:
    return [r[k].tolist() for k in names]


def _build_gps(r: np.ndarray) -> list[GpsFix]:
    cols = _columns(r, [f for f in GpsFix.__dataclass_fields__])
    return [GpsFix(*v) for v in zip(*cols, strict=True)]


def _build_depth(r: np.ndarray) -> list[DepthSample]:
    return [DepthSample(t, d) for t, d in zip(r["t_s"].tolist(), r["depth_m"].tolist(), strict=True)]


def _build_commands(r: np.ndarray) -> list[ActuatorCommand]:
    cols = _columns(r, ("t_s", "thruster_rpm", "rudder_rad", "stern_plane_rad", "thruster_on"))
    return [ActuatorCommand(*v) for v in zip(*cols, strict=True)]


_NAV_FIELDS = ("north_m", "east_m", "heading_rad", "u_mps", "v_mps", "r_radps", "current_speed_mps",
               "current_dir_rad", "std_north_m", "std_east_m", "down_m", "lat_deg", "lon_deg")


def _build_truth(r: np.ndarray) -> list[TruthRecord]:
    out = []
    vecs = ("vel_ned_mps", "accel_ned_mps2", "gyro_frd_radps", "nu_r_mps", "current_ned_mps")
    scal = _columns(r, ("t_s", "north_m", "east_m", "down_m", "roll_rad", "pitch_rad", "heading_rad"))
    tail = _columns(r, ("wave_heading_rad", "rudder_rad", "stern_plane_rad", "rpm"))
    for i, s in enumerate(zip(*scal, strict=True)):
        out.append(TruthRecord(*s, *(np.array(r[k][i]) for k in vecs), *(c[i] for c in tail)))
    return out


def read_tlog(path: str | Path, require: Iterable[str] = (), origin: Origin | None = None,
              allow_truncated: bool = True, streams: Iterable[str] | None = None,
              steps: bool = False) -> TlogContents:
    """Read a tlog written by ``TlogWriter`` back into the project's samples.

    ``require`` names streams (keys of ``STREAMS``) that must be present, else TlogError names their
    messages. With none asked, a file holding none of the streams is an error. A file cut short keeps
    the samples before the cut and sets ``truncated`` / ``truncated_at_byte`` (TlogError instead when
    ``allow_truncated`` is false). ``origin`` overrides the file's GPS_GLOBAL_ORIGIN for the truth.
    ``streams``: build only these (keys of ``STREAMS``, and ``"texts"``); ``records`` and ``message_counts``
    then count the records they need. ``steps``: also group the samples in record order (``TickStep``: each
    AHRS sample with the fixes and depths logged since the one before, and the command logged after it), as
    the app's recorder writes them.

    The records come from ``drivers.tlogscan`` (one compiled pass, then the payloads of each message type
    decoded at once); each stream is a ``Records``: numpy rows, the objects built when first asked for.
    """
    p = Path(path)
    if not p.is_file():
        raise TlogError(f"{p}: no such tlog file")
    out = TlogContents(path=p, file_size=p.stat().st_size)
    if origin is not None:
        out.origin = _quantised_origin(origin)
    scan = scan_tlog(np.fromfile(p, dtype=np.uint8))
    end_of_good = scan.end_of_good
    try:
        with np.errstate(all="ignore"):  # a file's floats can be anything (signalling NaNs, huge values)
            incomplete, last_us = _assemble(scan, out, streams, steps)
    except TlogError:
        raise
    except Exception as e:  # a foreign file can hold anything; name the file and the place
        raise TlogError(f"{p}: unreadable as a MAVLink tlog near byte {end_of_good}: {e}") from e
    out.bad_records = scan.bad_stretches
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


def _assemble(scan: TlogScan, out: TlogContents, streams: Iterable[str] | None,
              steps: bool) -> tuple[int, int | None]:
    """The streams of ``out`` from the scanned records; returns the number of incomplete sample groups and the
    record time (on the fixed epoch) of the last record counted."""
    ids = mav2
    msgid, sysid, comp = scan.msgid, scan.sysid, scan.compid
    n = len(scan)
    want = set(STREAMS) | {"texts"} if streams is None else set(streams)
    keep = _keep_mask(streams, msgid, comp)
    kept = msgid if keep is None else msgid[keep]
    out.records = len(kept)
    uniq, counts = np.unique(kept, return_counts=True)
    out.message_counts = Counter({ids.mavlink_map[int(k)].msgname: int(c) for k, c in zip(uniq, counts, strict=True)})
    if not len(kept):
        return 0, None
    # record times on the fixed epoch, without the link number (a SYSTEM_TIME of COMP_SAMPLES moves the epoch
    # from its record on): every reading below is the same for either stamping
    raw = scan.time_us() & np.uint64(~TLOG_LINK_MASK & 0xFFFFFFFFFFFFFFFF)
    rel = (raw - np.uint64(TLOG_EPOCH_US)).view(np.int64)
    ours = sysid == TLOG_SYSID
    samples = ours & (comp == COMP_SAMPLES)
    st_rows = np.flatnonzero(samples & (msgid == ids.MAVLINK_MSG_ID_SYSTEM_TIME))
    if len(st_rows):
        st = scan.table(ids.MAVLINK_MSG_ID_SYSTEM_TIME, st_rows)
        shifts = (st["time_unix_usec"].astype(np.int64) - st["time_boot_ms"].astype(np.int64) * 1000
                  - TLOG_EPOCH_US)
        k = np.searchsorted(st_rows, np.arange(n), side="right") - 1
        rel = rel - np.where(k >= 0, shifts[np.maximum(k, 0)], 0)
    t_rec = rel / 1e6
    last_us = int(rel[-1] if keep is None else rel[keep][-1]) + TLOG_EPOCH_US
    incomplete = 0

    # -- the samples component ------------------------------------------------------------------------
    src = _Source(scan, samples, rel, ids.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)
    dfa_id = ids.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY

    def dfa_rows(source: _Source, array_id: int) -> np.ndarray:
        return source.rows(dfa_id, lambda t: t["array_id"] == array_id)

    origin_rows = src.rows(ids.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
    origins: list[Origin] = []
    if len(origin_rows):
        og = scan.table(ids.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, origin_rows)
        origins = [Origin(la / 1e7, lo / 1e7, al / 1e3) for la, lo, al in
                   zip(og["latitude"].tolist(), og["longitude"].tolist(), og["altitude"].tolist(), strict=True)]

    def origin_at(rows: np.ndarray) -> np.ndarray:
        """The index into ``origins`` of the file's origin in force at each row (-1: none yet)."""
        return np.searchsorted(origin_rows, rows, side="left") - 1

    aq_rows = src.clears
    imu_ok = np.zeros(0, dtype=bool)
    imu_rows_arr = np.zeros(0, dtype=_IMU_DTYPE)
    if "imu" in want or steps:
        hr_at = src.same(src.rows(ids.MAVLINK_MSG_ID_HIGHRES_IMU), aq_rows)
        imu_ok = hr_at >= 0
        incomplete += int((~imu_ok).sum())
        at = aq_rows[imu_ok]
        hr = _values(scan, ids.MAVLINK_MSG_ID_HIGHRES_IMU, hr_at[imu_ok])
        aq = scan.table(ids.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, at)
        att_at = src.same(src.rows(ids.MAVLINK_MSG_ID_ATTITUDE), at)
        att = _values(scan, ids.MAVLINK_MSG_ID_ATTITUDE, att_at)
        d6_at = src.same(dfa_rows(src, ARRAY_MTI2), at)
        d2_at = src.same(dfa_rows(src, ARRAY_MTI), at)
        dfa_at = np.where(d6_at >= 0, d6_at, d2_at)
        dfa = _values(scan, dfa_id, dfa_at)["data"][:, :25].astype(np.float64)
        r = np.zeros(len(at), dtype=_IMU_DTYPE)
        quat = np.stack([aq["q1"], aq["q2"], aq["q3"], aq["q4"]], axis=1).astype(np.float64)
        has_att = att_at >= 0
        w, x, y, z = quat.T
        roll = np.where(has_att, att["roll"], np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)))
        pitch = np.where(has_att, att["pitch"], np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0)))
        yaw = np.where(has_att, att["yaw"], np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
        has_dfa = dfa_at >= 0
        d = dfa
        r["free_accel_ned_mps2"] = np.where(has_dfa[:, None], d[:, 0:3], 0.0)
        words = _ints(d[:, 3:8])
        r["status_word"] = np.where(has_dfa, (words[:, 0] << 16) | words[:, 1], 0)
        r["packet_counter"] = np.where(has_dfa, words[:, 2], 0)
        r["sample_time_fine"] = np.where(has_dfa, (words[:, 3] << 16) | words[:, 4], 0)
        exact = (d6_at >= 0) & has_att  # the doubles the driver delivered, to the bit
        rest = d[:, 8:22]
        roll = np.where(exact, _join3_arr(roll, rest[:, 0], rest[:, 1]), roll)
        pitch = np.where(exact, _join3_arr(pitch, rest[:, 2], rest[:, 3]), pitch)
        yaw = np.where(exact, _join3_arr(yaw, rest[:, 4], rest[:, 5]), yaw)
        for i in range(4):
            quat[:, i] = np.where(exact, _join3_arr(quat[:, i], rest[:, 6 + 2 * i], rest[:, 7 + 2 * i]), quat[:, i])
        r["t_s"] = np.where(d6_at >= 0, t_rec[at] + _join3_arr(d[:, 22], d[:, 23], d[:, 24]), t_rec[at])
        r["quat_wxyz"] = quat
        r["roll_rad"], r["pitch_rad"], r["heading_rad"] = roll, pitch, yaw
        r["gyro_frd_radps"] = np.stack([hr["xgyro"], hr["ygyro"], hr["zgyro"]], axis=1)
        r["accel_frd_mps2"] = np.stack([hr["xacc"], hr["yacc"], hr["zacc"]], axis=1)
        r["mag_frd"] = np.stack([hr["xmag"], hr["ymag"], hr["zmag"]], axis=1)
        r["record"] = at
        imu_rows_arr = r
    if "imu" in want:
        out.imu = Records(imu_rows_arr, _build_imu)

    gps_rows = src.rows(ids.MAVLINK_MSG_ID_GPS_RAW_INT)
    if "gps" in want or steps:
        m = scan.table(ids.MAVLINK_MSG_ID_GPS_RAW_INT, gps_rows)
        ex_at = src.same(dfa_rows(src, ARRAY_GPS), gps_rows)
        ex = _values(scan, dfa_id, ex_at)["data"][:, :9].astype(np.float64)
        has = ex_at >= 0
        r = np.zeros(len(gps_rows), dtype=_GPS_DTYPE)
        fix_type = m["fix_type"].astype(np.int64)
        nofix = (fix_type <= 1) & (m["lat"] == 0) & (m["lon"] == 0)
        lat = np.where(nofix, np.nan, m["lat"] / 1e7)
        lon = np.where(nofix, np.nan, m["lon"] / 1e7)
        r["lat_deg"] = np.where(has, _join3_arr(ex[:, 0], ex[:, 1], ex[:, 2]), lat)
        r["lon_deg"] = np.where(has, _join3_arr(ex[:, 3], ex[:, 4], ex[:, 5]), lon)
        r["t_s"] = np.where(has, t_rec[gps_rows] + _join3_arr(ex[:, 6], ex[:, 7], ex[:, 8]), t_rec[gps_rows])
        r["alt_m"] = m["alt"] / 1e3
        r["fix_quality"] = _FIX_TYPE_TO_GGA_TABLE[fix_type]
        r["num_sats"] = np.where(m["satellites_visible"] != _SATS_UNKNOWN, m["satellites_visible"], 0)
        r["hdop"] = np.where(m["eph"] != _UINT16_UNKNOWN, m["eph"] / 100.0, np.nan)
        r["speed_mps"] = np.where(m["vel"] != _UINT16_UNKNOWN, m["vel"] / 100.0, np.nan)
        r["course_deg"] = np.where(m["cog"] != _UINT16_UNKNOWN, m["cog"] / 100.0, np.nan)
        tu = m["time_usec"]
        r["utc_time_s"] = np.where(tu != 0, (tu - np.uint64(TLOG_EPOCH_US)).view(np.int64) / 1e6, np.nan)
        r["record"] = gps_rows
        out.gps = Records(r, _build_gps)

    depth_rows = src.rows(ids.MAVLINK_MSG_ID_SCALED_PRESSURE)
    if "depth" in want or steps:
        m = scan.table(ids.MAVLINK_MSG_ID_SCALED_PRESSURE, depth_rows)
        r = np.zeros(len(depth_rows), dtype=_DEPTH_DTYPE)
        r["t_s"] = t_rec[depth_rows]
        r["depth_m"] = press_abs_hpa_to_depth_m(m["press_abs"].astype(np.float64))
        r["record"] = depth_rows
        out.depth = Records(r, _build_depth)

    cmd_rows = src.rows(ids.MAVLINK_MSG_ID_ACTUATOR_CONTROL_TARGET)
    if "commands" in want or steps:
        m = scan.table(ids.MAVLINK_MSG_ID_ACTUATOR_CONTROL_TARGET, cmd_rows)
        c = m["controls"].astype(np.float64)
        rest_at = src.same(dfa_rows(src, ARRAY_CMD), cmd_rows)
        d = _values(scan, dfa_id, rest_at)["data"][:, :6].astype(np.float64)
        has = rest_at >= 0  # the doubles the tick used, to the bit
        r = np.zeros(len(cmd_rows), dtype=_CMD_DTYPE)
        r["t_s"] = t_rec[cmd_rows]
        r["rudder_rad"] = np.where(has, _join3_arr(c[:, 0], d[:, 0], d[:, 1]), c[:, 0])
        r["stern_plane_rad"] = np.where(has, _join3_arr(c[:, 1], d[:, 2], d[:, 3]), c[:, 1])
        r["thruster_rpm"] = np.where(has, _join3_arr(c[:, 2], d[:, 4], d[:, 5]), c[:, 2])
        r["thruster_on"] = c[:, 3] > 0.5
        r["record"] = cmd_rows
        out.commands = Records(r, _build_commands)

    if steps:
        out.steps = _steps(out, imu_rows_arr, gps_rows, depth_rows)

    text_rows = src.rows(ids.MAVLINK_MSG_ID_STATUSTEXT)
    if "texts" in want and len(text_rows):
        tt = scan.table(ids.MAVLINK_MSG_ID_STATUSTEXT, text_rows)
        chunks: dict[int, list[str]] = {}
        for t, sev, raw, ident in zip(t_rec[text_rows].tolist(), tt["severity"].tolist(), tt["text"].tolist(),
                                      tt["id"].tolist(), strict=True):
            text = _statustext(raw, int(ident), chunks)
            if text is not None:
                out.texts.append((t, int(sev), text))

    # -- the truth ------------------------------------------------------------------------------------
    truth_src = _Source(scan, ours & (comp == COMP_TRUTH), rel, ids.MAVLINK_MSG_ID_SIM_STATE)
    ss_rows = truth_src.clears
    if "truth" in want and len(ss_rows):
        oi = origin_at(ss_rows)
        if out.origin is None and (oi < 0).any():
            first = int(ss_rows[np.flatnonzero(oi < 0)[0]])
            raise TlogError(f"{out.path}: SIM_STATE truth at byte {int(scan.end[first])} but no "
                            "GPS_GLOBAL_ORIGIN before it to turn lat/lon into north/east (pass origin=)")
        m = scan.table(ids.MAVLINK_MSG_ID_SIM_STATE, ss_rows)
        dfa_at = truth_src.same(truth_src.rows(dfa_id), ss_rows)
        dv = _values(scan, dfa_id, dfa_at)
        extra = np.where(((dfa_at >= 0) & (dv["array_id"] == ARRAY_TRUTH))[:, None],
                         dv["data"][:, :10].astype(np.float64), np.nan)
        r = np.zeros(len(ss_rows), dtype=_TRUTH_DTYPE)
        lat_i, lon_i = m["lat_int"] / 1e7, m["lon_int"] / 1e7
        for k in np.unique(oi):
            sel = oi == k
            use = out.origin if out.origin is not None else origins[int(k)]
            r["north_m"][sel], r["east_m"][sel] = _to_ned_arr(use, lat_i[sel], lon_i[sel])
            r["down_m"][sel] = use.alt_m - m["alt"][sel].astype(np.float64)
        r["t_s"] = t_rec[ss_rows]
        r["roll_rad"], r["pitch_rad"], r["heading_rad"] = m["roll"], m["pitch"], m["yaw"]
        r["vel_ned_mps"] = np.stack([m["vn"], m["ve"], m["vd"]], axis=1)
        r["accel_ned_mps2"] = np.stack([m["xacc"], m["yacc"], m["zacc"]], axis=1)
        r["gyro_frd_radps"] = np.stack([m["xgyro"], m["ygyro"], m["zgyro"]], axis=1)
        r["nu_r_mps"] = extra[:, 0:3]
        r["current_ned_mps"] = extra[:, 3:6]
        r["wave_heading_rad"], r["rudder_rad"] = extra[:, 6], extra[:, 7]
        r["stern_plane_rad"], r["rpm"] = extra[:, 8], extra[:, 9]
        r["record"] = ss_rows
        out.truth = Records(r, _build_truth)

    # -- the navigation strategies, one component each ---------------------------------------------------
    if "nav" in want:
        incomplete += _nav(scan, out, ours, comp, rel, t_rec, origins, origin_at)
    if out.origin is None and origins:
        out.origin = origins[-1]
    return incomplete, last_us


def _steps(out: TlogContents, imu: np.ndarray, gps_rows: np.ndarray, depth_rows: np.ndarray) -> Records:
    """Each AHRS sample with the fixes and depths logged since the one before and the command after it."""
    at = imu["record"]
    n = len(at)
    s = np.zeros(n, dtype=_STEP_DTYPE)
    s["imu"] = np.arange(n)
    g_stop = np.searchsorted(gps_rows, at)
    d_stop = np.searchsorted(depth_rows, at)
    s["gps_stop"], s["depth_stop"] = g_stop, d_stop
    s["gps_start"][1:], s["depth_start"][1:] = g_stop[:-1], d_stop[:-1]
    s["command"] = -1
    cmds = out.commands.rows if isinstance(out.commands, Records) else np.zeros(0, dtype=_CMD_DTYPE)
    if n and len(cmds):
        # a command goes with the last sample before it when it has that sample's time, the first such only
        step_of = np.searchsorted(at, cmds["record"]) - 1
        ok = step_of >= 0
        ok[ok] = cmds["t_s"][ok] == imu["t_s"][step_of[ok]]
        first_steps, first_idx = np.unique(step_of[ok], return_index=True)
        s["command"][first_steps] = np.flatnonzero(ok)[first_idx]
    imu_recs = out.imu if isinstance(out.imu, Records) else Records(imu, _build_imu)
    gps, depth, commands = out.gps, out.depth, out.commands

    def build(rows: np.ndarray) -> list[TickStep]:
        im, gp, dp, cm = list(imu_recs), list(gps), list(depth), list(commands)
        return [TickStep(im[i], tuple(gp[g0:g1]), tuple(dp[d0:d1]), cm[c] if c >= 0 else None)
                for i, g0, g1, d0, d1, c in rows.tolist()]

    return Records(s, build)


def _nav(scan: TlogScan, out: TlogContents, ours: np.ndarray, comp: np.ndarray, rel: np.ndarray,
         t_rec: np.ndarray, origins: list[Origin], origin_at: Any) -> int:
    ids = mav2
    dfa_id = ids.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY
    nav_mask = ours & (comp >= COMP_NAV_FIRST) & (comp <= COMP_NAV_LAST)
    parts: list[np.ndarray] = []
    names_of: list[np.ndarray] = []
    incomplete = 0
    for c in np.unique(comp[nav_mask]).tolist():
        src = _Source(scan, nav_mask & (comp == c), rel, ids.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
        lpn = src.clears
        if not len(lpn):
            continue
        # the strategy's name: the last "nav strategy: NAME" STATUSTEXT of the component before the estimate
        st_rows = src.rows(ids.MAVLINK_MSG_ID_STATUSTEXT)
        named_rows, named = [], []
        if len(st_rows):
            for row, raw in zip(st_rows.tolist(), scan.table(ids.MAVLINK_MSG_ID_STATUSTEXT, st_rows)["text"].tolist(),
                                strict=True):
                text = _text_of(raw)
                if text.startswith(NAV_STRATEGY_PREFIX):
                    named_rows.append(row)
                    named.append(text[len(NAV_STRATEGY_PREFIX):])
        k = np.searchsorted(np.array(named_rows, dtype=np.int64), lpn) - 1
        if (k < 0).any():
            fallback = f"component {c}"
            if fallback not in out.warnings:
                out.warnings.append(f"nav estimates from component {c} without a "
                                    f"'{NAV_STRATEGY_PREFIX}' STATUSTEXT: named {fallback!r}")
        else:
            fallback = ""
        labels = np.array([*named, fallback], dtype=object)
        m = scan.table(ids.MAVLINK_MSG_ID_LOCAL_POSITION_NED, lpn)
        dfa_at = src.same(src.rows(dfa_id), lpn)
        dv = _values(scan, dfa_id, dfa_at)
        aid = dv["array_id"]
        d = dv["data"][:, :11].astype(np.float64)
        nav2 = (dfa_at >= 0) & (aid == ARRAY_NAV2)
        nav1 = (dfa_at >= 0) & (aid == ARRAY_NAV)
        nvf = ids.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT
        spd_at = src.same(src.rows(nvf, lambda t: t["name"] == b"cur_spd"), lpn)
        dir_at = src.same(src.rows(nvf, lambda t: t["name"] == b"cur_dir"), lpn)
        nav1 &= (spd_at >= 0) & (dir_at >= 0)
        ok = nav1 | nav2
        incomplete += int((~ok).sum())
        x, y = m["x"].astype(np.float64), m["y"].astype(np.float64)
        north, east = np.where(nav2, x + d[:, 9], x), np.where(nav2, y + d[:, 10], y)
        vc = np.where(nav2, d[:, 7], _values(scan, nvf, spd_at)["value"])
        beta = np.where(nav2, d[:, 8], _values(scan, nvf, dir_at)["value"])
        gpi_at = src.same(src.rows(ids.MAVLINK_MSG_ID_GLOBAL_POSITION_INT), lpn)
        gpi = _values(scan, ids.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, gpi_at)
        lat = np.where(gpi_at >= 0, gpi["lat"] / 1e7, np.nan)
        lon = np.where(gpi_at >= 0, gpi["lon"] / 1e7, np.nan)
        oi = origin_at(lpn)
        for j in np.unique(oi).tolist():
            use = out.origin if out.origin is not None else (origins[j] if j >= 0 else None)
            if use is None:
                continue
            sel = (oi == j) & (gpi_at < 0)
            la, lo = _to_geodetic_arr(use, north[sel], east[sel])
            lat[sel], lon[sel] = la, lo
        r = np.zeros(int(ok.sum()), dtype=_NAV_DTYPE)
        r["t_s"] = t_rec[lpn][ok]
        r["component"] = c
        r["north_m"], r["east_m"] = north[ok], east[ok]
        r["heading_rad"], r["u_mps"], r["v_mps"], r["r_radps"] = d[ok, 3], d[ok, 0], d[ok, 1], d[ok, 2]
        r["current_speed_mps"], r["current_dir_rad"] = vc[ok], beta[ok]
        r["std_north_m"], r["std_east_m"] = d[ok, 4], d[ok, 5]
        r["down_m"] = m["z"][ok]
        r["lat_deg"], r["lon_deg"] = lat[ok], lon[ok]
        r["health"] = _ints(d[ok, 6])
        r["record"] = lpn[ok]
        parts.append(r)
        names_of.append(labels[np.where(k >= 0, k, len(named))][ok])
    if not parts:
        return incomplete
    rows = np.concatenate(parts)
    names = np.concatenate(names_of)
    order = np.argsort(rows["record"], kind="stable")
    rows, names = rows[order], names[order]

    def build(r: np.ndarray, names: np.ndarray = names) -> list[NavEstimate]:
        cols = _columns(r, ("t_s", *_NAV_FIELDS))
        health = r["health"].tolist()
        return [NavEstimate(v[0], s, *v[1:], None, h)
                for v, s, h in zip(zip(*cols, strict=True), names.tolist(), health, strict=True)]

    out.nav = Records(rows, build)
    return incomplete


def _statustext(raw: bytes, ident: int, chunks: dict[int, list[str]]) -> str | None:
    """A whole STATUSTEXT line: a lone one, or the chunks of one ``id`` joined once one under 50 bytes ends it.
    ``raw``: the text field as numpy holds it (trailing zeros stripped)."""
    text = _text_of(raw)
    if ident == 0:
        return text
    parts = chunks.setdefault(ident, [])
    parts.append(text)
    if len(raw) < STATUSTEXT_LEN or b"\0" in raw:
        return "".join(chunks.pop(ident))
    return None
