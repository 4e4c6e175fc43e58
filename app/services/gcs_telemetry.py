"""The ground-station face's outgoing messages built from the vehicle's status: identity, telemetry, STATUSTEXT.

Pure builders (``VehicleStatus`` in, pymavlink message objects out; no I/O) used by ``app/services/gcs.py``,
which documents the rates, the bits and the conventions. Conventions kept here, once:

- time_boot_ms: the navigation time ``status.t_s`` in ms when finite, else monotonic ms since the service
  started; time_usec likewise in us.
- Ground velocity (GLOBAL_POSITION_INT, LOCAL_POSITION_NED, VFR_HUD groundspeed): the estimate's water-relative
  (u, v) rotated by the heading, plus the estimated current: what the vehicle makes over the ground.
- The current (WIND_COV, NAMED_VALUE_FLOAT): the water's velocity in NED, beta_c where the water flows *to*:
  wind_x = V_c cos beta_c (north), wind_y = V_c sin beta_c (east).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import drivers  # noqa: F401  (sets MAVLINK20 before pymavlink is imported)
from app.mission import MissionState
from app.services.status import DeviceHealth, VehicleStatus
from drivers.vocab.messages import NavEstimate, ssa

# isort: split
from pymavlink.dialects.v20 import ardupilotmega as mavlink

Msg = mavlink.MAVLink_message

STATUSTEXT_CHUNK_BYTES = 50  # STATUSTEXT.text is char[50]
NAMED_VALUE_NAME_BYTES = 10  # NAMED_VALUE_FLOAT.name is char[10]
UINT16_MAX = 0xFFFF

# SYS_STATUS bits per device (module docstring of app/services/gcs.py)
AHRS_BITS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
             | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_AHRS)
GPS_BITS = mavlink.MAV_SYS_STATUS_SENSOR_GPS
DEPTH_BITS = mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
# the autopilot drives the thruster and the fins: its link is the vehicle's "motor outputs"
AUTOPILOT_BITS = mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS

# MAVLink wants exactly one parameter encoding; C_CAST as ArduPilot (every value is REAL32 anyway)
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)

# NMEA GGA quality -> GPS_FIX_TYPE (6 dead reckoning is no satellite fix: 2D at best)
_GGA_TO_FIX_TYPE = {
    0: mavlink.GPS_FIX_TYPE_NO_FIX, 1: mavlink.GPS_FIX_TYPE_3D_FIX, 2: mavlink.GPS_FIX_TYPE_DGPS,
    3: mavlink.GPS_FIX_TYPE_3D_FIX, 4: mavlink.GPS_FIX_TYPE_RTK_FIXED, 5: mavlink.GPS_FIX_TYPE_RTK_FLOAT,
    6: mavlink.GPS_FIX_TYPE_2D_FIX, 7: mavlink.GPS_FIX_TYPE_3D_FIX, 8: mavlink.GPS_FIX_TYPE_3D_FIX,
}


def package_version() -> str:
    try:
        return importlib.metadata.version("hrc-auv")
    except importlib.metadata.PackageNotFoundError:  # run from a source tree that was never installed
        return "0.0.0"


def flight_sw_version(version: str) -> int:
    """AUTOPILOT_VERSION.flight_sw_version: major, minor, patch, release type, one byte each."""
    nums = []
    for part in version.split(".")[:3]:
        digits = "".join(ch for ch in part if ch.isdigit()) or "0"
        nums.append(min(int(digits), 255))
    nums += [0] * (3 - len(nums))
    dev = any(tag in version for tag in ("dev", "a", "b", "rc", "+"))
    kind = mavlink.FIRMWARE_VERSION_TYPE_DEV if dev else mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
    return (nums[0] << 24) | (nums[1] << 16) | (nums[2] << 8) | kind


def vehicle_uid(name: str, sysid: int) -> int:
    """A stable 64-bit uid: the same vehicle name and system id give the same uid on every run."""
    return int.from_bytes(hashlib.blake2b(f"{name}/{sysid}".encode(), digest_size=8).digest(), "little")


def _i32(x: float) -> int:
    """An int32 field (0 for a value that is not a number: a builder never raises on a NaN status)."""
    return max(-(2**31), min(2**31 - 1, round(x))) if math.isfinite(x) else 0


def _i16(x: float) -> int:
    return max(-(2**15), min(2**15 - 1, round(x))) if math.isfinite(x) else 0


def _heading_deg(heading_rad: float) -> int:
    """VFR_HUD.heading: whole degrees 0..359 (0 when unknown)."""
    return round(math.degrees(heading_rad) % 360.0) % 360 if math.isfinite(heading_rad) else 0


def _deg_e7(x: float) -> int:
    return _i32(x * 1e7)


def _finite(x: float, default: float = 0.0) -> float:
    return x if math.isfinite(x) else default


@dataclass
class TelemetryContext:
    """What the builders need besides the status: the service's start (monotonic) and a few settings."""

    sysid: int
    vehicle_name: str
    rpm_max: float
    clock: Callable[[], float] = time.monotonic
    t0_s: float = math.nan

    def __post_init__(self) -> None:
        if not math.isfinite(self.t0_s):
            self.t0_s = self.clock()

    def seconds(self, st: VehicleStatus) -> float:
        return st.t_s if math.isfinite(st.t_s) else self.clock() - self.t0_s

    def boot_ms(self, st: VehicleStatus) -> int:
        return int(max(0.0, self.seconds(st)) * 1e3) & 0xFFFFFFFF

    def usec(self, st: VehicleStatus) -> int:
        return int(max(0.0, self.seconds(st)) * 1e6)


# --------------------------------------------------------------------------------------------------
# Identity
# --------------------------------------------------------------------------------------------------


def base_mode(st: VehicleStatus) -> int:
    """SAFETY_ARMED while armed, AUTO_ENABLED while the vehicle flies by itself; never CUSTOM_MODE_ENABLED
    (pymavlink would read custom_mode with ArduSub's table and MAVSDK with PX4's layout)."""
    mode = 0
    if st.armed:
        mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if st.state in (MissionState.CURRENT_ID, MissionState.RUNNING):
        mode |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    return mode


def system_status(st: VehicleStatus) -> int:
    if st.state == MissionState.ABORT or st.failsafe:
        return mavlink.MAV_STATE_CRITICAL
    if st.state in (MissionState.CURRENT_ID, MissionState.RUNNING):
        return mavlink.MAV_STATE_ACTIVE
    return mavlink.MAV_STATE_STANDBY


def heartbeat(st: VehicleStatus, ctx: TelemetryContext) -> list[Msg]:
    return [mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_GENERIC, base_mode(st), int(st.state), system_status(st),
        3)]  # mavlink_version: 3 for MAVLink 1.0 and later (the field's definition)


def autopilot_version(ctx: TelemetryContext) -> Msg:
    return mavlink.MAVLink_autopilot_version_message(
        CAPABILITIES, flight_sw_version(package_version()), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
        vehicle_uid(ctx.vehicle_name, ctx.sysid))


# --------------------------------------------------------------------------------------------------
# Telemetry
# --------------------------------------------------------------------------------------------------


def ground_velocity_ne(est: NavEstimate) -> tuple[float, float]:
    """(north, east) m/s over the ground: (u, v) rotated by the heading plus the current (module docstring)."""
    psi = est.heading_rad
    u, v = _finite(est.u_mps), _finite(est.v_mps)
    vn = u * math.cos(psi) - v * math.sin(psi)
    ve = u * math.sin(psi) + v * math.cos(psi)
    cn, ce = current_ne(est)
    return vn + _finite(cn), ve + _finite(ce)


def current_ne(est: NavEstimate) -> tuple[float, float]:
    vc, beta = est.current_speed_mps, est.current_dir_rad
    return vc * math.cos(beta), vc * math.sin(beta)


def _depth(st: VehicleStatus) -> float:
    if math.isfinite(st.depth_m):
        return st.depth_m
    if st.estimate is not None and math.isfinite(st.estimate.down_m):
        return st.estimate.down_m
    return 0.0


def estimate_lat_lon(st: VehicleStatus) -> tuple[float, float] | None:
    est = st.estimate
    if est is None:
        return None
    if math.isfinite(est.lat_deg) and math.isfinite(est.lon_deg):
        return est.lat_deg, est.lon_deg
    if math.isfinite(est.north_m) and math.isfinite(est.east_m):
        return st.origin.to_geodetic(est.north_m, est.east_m)
    return None


def _cdeg(heading_rad: float) -> int:
    if not math.isfinite(heading_rad):
        return UINT16_MAX
    return round(math.degrees(heading_rad) % 360.0 * 100.0) % 36000


def global_position_int(st: VehicleStatus, ctx: TelemetryContext) -> list[Msg]:
    ll = estimate_lat_lon(st)
    if ll is None or st.estimate is None:
        return []  # nothing before the estimate exists
    lat, lon = _deg_e7(ll[0]), _deg_e7(ll[1])
    if lat == 0 and lon == 0:  # QGroundControl drops exactly 0,0 as "no position"
        return []
    depth = _depth(st)
    vn, ve = ground_velocity_ne(st.estimate)
    return [mavlink.MAVLink_global_position_int_message(
        ctx.boot_ms(st), lat, lon, _i32((st.origin.alt_m - depth) * 1e3), _i32(-depth * 1e3), _i16(vn * 100.0),
        _i16(ve * 100.0), 0, _cdeg(st.estimate.heading_rad))]


def local_position_ned(st: VehicleStatus, ctx: TelemetryContext) -> list[Msg]:
    est = st.estimate
    if est is None or not (math.isfinite(est.north_m) and math.isfinite(est.east_m)):
        return []
    vn, ve = ground_velocity_ne(est)
    return [mavlink.MAVLink_local_position_ned_message(ctx.boot_ms(st), est.north_m, est.east_m, _depth(st), vn, ve,
                                                       0.0)]


def attitude(st: VehicleStatus, ctx: TelemetryContext) -> list[Msg]:
    imu = st.imu
    if imu is None:
        return []
    p, q, r = imu.gyro_frd_radps
    return [mavlink.MAVLink_attitude_message(ctx.boot_ms(st), imu.roll_rad, imu.pitch_rad, ssa(imu.heading_rad),
                                             p, q, r)]


def _bits(h: DeviceHealth, bits: int) -> tuple[int, int, int]:
    return (bits if h.present else 0, bits if h.enabled else 0, bits if h.healthy else 0)


def sys_status(st: VehicleStatus, ctx: TelemetryContext) -> list[Msg]:
    present = enabled = health = 0
    for h, bits in ((st.ahrs, AHRS_BITS), (st.gps_health, GPS_BITS), (st.depth, DEPTH_BITS),
                    (st.autopilot, AUTOPILOT_BITS)):
        p, e, k = _bits(h, bits)
        present, enabled, health = present | p, enabled | e, health | k
    # no geofence, and none breached: its health bit set (not present, not enabled), as ArduPilot reports
    # the sensors it lacks; MAVProxy's fence module otherwise says "fence breach" on connect
    health |= mavlink.MAV_SYS_STATUS_GEOFENCE
    mv = round(st.battery_v * 1e3) if math.isfinite(st.battery_v) and 0.0 <= st.battery_v < 65.535 else UINT16_MAX
    # current -1 and remaining -1: not measured
    return [mavlink.MAVLink_sys_status_message(present, enabled, health, 0, mv, -1, -1, 0, 0, 0, 0, 0, 0)]


def gps_raw_int(st: VehicleStatus, ctx: TelemetryContext) -> list[Msg]:
    fix = st.gps
    if fix is None:
        fix_type = mavlink.GPS_FIX_TYPE_NO_FIX if st.gps_health.present else mavlink.GPS_FIX_TYPE_NO_GPS
        return [mavlink.MAVLink_gps_raw_int_message(ctx.usec(st), fix_type, 0, 0, 0, UINT16_MAX, UINT16_MAX,
                                                    UINT16_MAX, UINT16_MAX, 255)]
    fix_type = _GGA_TO_FIX_TYPE.get(fix.fix_quality, mavlink.GPS_FIX_TYPE_3D_FIX) if fix.valid \
        else mavlink.GPS_FIX_TYPE_NO_FIX
    eph = round(fix.hdop * 100.0) if math.isfinite(fix.hdop) and 0 <= fix.hdop < 655.35 else UINT16_MAX
    vel = round(fix.speed_mps * 100.0) if math.isfinite(fix.speed_mps) and 0 <= fix.speed_mps < 655.35 else UINT16_MAX
    cog = round(fix.course_deg % 360.0 * 100.0) % 36000 if math.isfinite(fix.course_deg) else UINT16_MAX
    t_us = int(fix.t_s * 1e6) if math.isfinite(fix.t_s) and fix.t_s >= 0 else ctx.usec(st)
    return [mavlink.MAVLink_gps_raw_int_message(
        t_us, fix_type, _deg_e7(_finite(fix.lat_deg)), _deg_e7(_finite(fix.lon_deg)), _i32(_finite(fix.alt_m) * 1e3),
        eph, UINT16_MAX, vel, cog, min(max(fix.num_sats, 0), 254))]


def vfr_hud(st: VehicleStatus, ctx: TelemetryContext) -> list[Msg]:
    est = st.estimate
    depth = _depth(st)
    cmd = st.command
    throttle = 0
    if cmd is not None and cmd.thruster_on and ctx.rpm_max > 0 and math.isfinite(cmd.thruster_rpm):
        throttle = max(0, min(100, round(cmd.thruster_rpm / ctx.rpm_max * 100.0)))
    if est is None:
        heading = _heading_deg(st.imu.heading_rad) if st.imu is not None else 0
        return [mavlink.MAVLink_vfr_hud_message(0.0, 0.0, heading, throttle, -depth, 0.0)]
    vn, ve = ground_velocity_ne(est)
    heading = _heading_deg(est.heading_rad)
    # airspeed: the speed through the water
    return [mavlink.MAVLink_vfr_hud_message(_finite(est.u_mps), math.hypot(vn, ve), heading, throttle, -depth, 0.0)]


def home_position(st: VehicleStatus, ctx: TelemetryContext) -> list[Msg]:
    n, e = st.origin.to_ned(st.home_lat_deg, st.home_lon_deg)
    return [mavlink.MAVLink_home_position_message(
        _deg_e7(st.home_lat_deg), _deg_e7(st.home_lon_deg), _i32(st.origin.alt_m * 1e3), n, e, 0.0,
        [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, ctx.usec(st))]


def gps_global_origin(st: VehicleStatus, ctx: TelemetryContext) -> list[Msg]:
    o = st.origin
    return [mavlink.MAVLink_gps_global_origin_message(_deg_e7(o.lat_deg), _deg_e7(o.lon_deg), _i32(o.alt_m * 1e3),
                                                      ctx.usec(st))]


def wind_cov(st: VehicleStatus, ctx: TelemetryContext) -> list[Msg]:
    est = st.estimate
    if est is None or not (math.isfinite(est.current_speed_mps) and math.isfinite(est.current_dir_rad)):
        return []
    cn, ce = current_ne(est)
    var = st.current_speed_var_m2ps2
    acc = math.sqrt(var) if math.isfinite(var) and var >= 0 else math.nan
    return [mavlink.MAVLink_wind_cov_message(ctx.usec(st), cn, ce, 0.0, var, math.nan, -_depth(st), acc, math.nan)]


def _named(st: VehicleStatus, ctx: TelemetryContext, name: str, value: float) -> Msg:
    return mavlink.MAVLink_named_value_float_message(ctx.boot_ms(st), name.encode()[:NAMED_VALUE_NAME_BYTES], value)


def named_values(st: VehicleStatus, ctx: TelemetryContext) -> list[Msg]:
    est = st.estimate
    if est is None:
        return []
    pos_std = math.hypot(est.std_north_m, est.std_east_m)  # radial (DRMS) horizontal position std
    return [_named(st, ctx, "cur_spd", est.current_speed_mps),
            _named(st, ctx, "cur_dir", math.degrees(est.current_dir_rad) % 360.0),
            _named(st, ctx, "pos_std", pos_std)]


def mission_current_seq(st: VehicleStatus) -> int:
    if st.state == MissionState.COMPLETE and st.mission_count > 0:
        return st.mission_count - 1
    return max(st.current_seq, 0)


def mission_current(st: VehicleStatus, ctx: TelemetryContext) -> list[Msg]:
    if st.mission_count == 0:
        state = mavlink.MISSION_STATE_NO_MISSION
    elif st.state in (MissionState.IDLE, MissionState.ARMED):
        state = mavlink.MISSION_STATE_NOT_STARTED
    elif st.state in (MissionState.CURRENT_ID, MissionState.RUNNING):
        state = mavlink.MISSION_STATE_ACTIVE
    elif st.state == MissionState.COMPLETE:
        state = mavlink.MISSION_STATE_COMPLETE
    else:  # ABORT: the mission neither goes on nor finished
        state = mavlink.MISSION_STATE_UNKNOWN
    mode = 1 if st.state in (MissionState.CURRENT_ID, MissionState.RUNNING) else 0
    return [mavlink.MAVLink_mission_current_message(mission_current_seq(st), min(st.mission_count, UINT16_MAX - 1),
                                                    state, mode)]


def extended_sys_state(st: VehicleStatus, ctx: TelemetryContext) -> list[Msg]:
    # a submarine neither flies nor lands: both states undefined (MAVSDK asks for the message at 1 Hz)
    return [mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED,
                                                       mavlink.MAV_LANDED_STATE_UNDEFINED)]


Builder = Callable[[VehicleStatus, TelemetryContext], list[Msg]]


@dataclass(frozen=True, slots=True)
class Stream:
    msg_id: int
    name: str
    default_hz: float  # 0: not streamed unless asked (SET_MESSAGE_INTERVAL); still sent on REQUEST_MESSAGE
    build: Builder


# The default rates (the table in app/services/gcs.py's docstring); HEARTBEAT's is links.gcs.heartbeat_rate_hz.
STREAMS: tuple[Stream, ...] = (
    Stream(mavlink.MAVLINK_MSG_ID_SYS_STATUS, "SYS_STATUS", 1.0, sys_status),
    Stream(mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, "GPS_RAW_INT", 1.0, gps_raw_int),
    Stream(mavlink.MAVLINK_MSG_ID_ATTITUDE, "ATTITUDE", 10.0, attitude),
    Stream(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "LOCAL_POSITION_NED", 4.0, local_position_ned),
    Stream(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, "GLOBAL_POSITION_INT", 4.0, global_position_int),
    Stream(mavlink.MAVLINK_MSG_ID_MISSION_CURRENT, "MISSION_CURRENT", 1.0, mission_current),
    Stream(mavlink.MAVLINK_MSG_ID_VFR_HUD, "VFR_HUD", 4.0, vfr_hud),
    Stream(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, "GPS_GLOBAL_ORIGIN", 0.1, gps_global_origin),
    Stream(mavlink.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION", 0.1, home_position),
    Stream(mavlink.MAVLINK_MSG_ID_WIND_COV, "WIND_COV", 1.0, wind_cov),
    Stream(mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, "NAMED_VALUE_FLOAT", 1.0, named_values),
    Stream(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, "EXTENDED_SYS_STATE", 0.0, extended_sys_state),
)
STREAM_BY_ID: dict[int, Stream] = {s.msg_id: s for s in STREAMS}


# --------------------------------------------------------------------------------------------------
# STATUSTEXT
# --------------------------------------------------------------------------------------------------


def statustext_chunks(severity: int, text: str, text_id: int) -> list[Msg]:
    """One STATUSTEXT for a text of at most 50 bytes (id 0); longer ones in MAVLink 2 chunks sharing the id
    ``text_id`` (1..65535) with chunk_seq 0, 1, ...; the last chunk is shorter than 50 bytes (an empty one
    follows a text of an exact multiple of 50), which is how a receiver knows the text is whole."""
    raw = text.encode("ascii", errors="replace")  # the field is ASCII; pymavlink decodes it so
    n = STATUSTEXT_CHUNK_BYTES
    if len(raw) <= n:
        return [mavlink.MAVLink_statustext_message(severity, raw, 0, 0)]
    pieces = [raw[i:i + n] for i in range(0, len(raw), n)]
    if len(pieces[-1]) == n:
        pieces.append(b"")
    return [mavlink.MAVLink_statustext_message(severity, p, text_id, k % 256) for k, p in enumerate(pieces)]
