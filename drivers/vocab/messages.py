"""Typed, timestamped samples shared by drivers, the simulator, the estimators and the services.

Every sample carries ``t_s``: seconds on the one navigation timeline derived from the sensor
clocks (MTi SampleTimeFine, unwrapped), never the wall clock. Frames: earth NED on a local tangent
plane at the mission origin, body FRD, heading clockwise from north. Drivers and ``sim/sensors.py``
produce these same types, so nothing downstream can tell real from simulated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np


class NavState(IntEnum):
    """Index of the MA-INS / VDNM state vector (the paper's nine states). Never index by bare numbers."""

    U = 0  # water-relative surge, m/s
    V = 1  # water-relative sway, m/s
    R = 2  # yaw rate, rad/s
    X = 3  # north, m
    Y = 4  # east, m
    PSI = 5  # heading, rad
    XH1 = 6  # wave state 1
    XH2 = 7  # wave state 2 (wave-induced heading, rad)
    VC = 8  # current speed, m/s


NAV_STATE_DIM = len(NavState)


def ssa(angle_rad: float) -> float:
    """Smallest signed angle: wrap to [-pi, pi). Heading residuals and errors go through this."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One AHRS sample, already converted to NED/FRD at the driver boundary."""

    t_s: float
    quat_wxyz: tuple[float, float, float, float]  # body FRD to NED
    roll_rad: float
    pitch_rad: float
    heading_rad: float  # clockwise from north, AHRS output (magnetometer referenced)
    gyro_frd_radps: tuple[float, float, float]  # body rates p, q, r
    accel_frd_mps2: tuple[float, float, float]  # specific force, body
    free_accel_ned_mps2: tuple[float, float, float] = (0.0, 0.0, 0.0)  # specific force minus gravity, NED
    mag_frd: tuple[float, float, float] = (0.0, 0.0, 0.0)  # normalised magnetic field, body
    status_word: int = 0
    packet_counter: int = 0
    sample_time_fine: int = 0  # raw 10 kHz ticks as the device sent them (wrapping u32)


@dataclass(frozen=True, slots=True)
class GpsFix:
    """One GPS fix. ``north_m``/``east_m`` are relative to the mission origin (set by the consumer)."""

    t_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0
    fix_quality: int = 1  # NMEA GGA quality: 0 invalid, 1 GPS, 2 DGPS, ...
    num_sats: int = 0
    hdop: float = float("nan")
    speed_mps: float = float("nan")
    course_deg: float = float("nan")  # true track over ground
    utc_time_s: float = float("nan")  # seconds since midnight UTC, as the receiver reported

    @property
    def valid(self) -> bool:
        return self.fix_quality > 0 and math.isfinite(self.lat_deg) and math.isfinite(self.lon_deg)


@dataclass(frozen=True, slots=True)
class DepthSample:
    t_s: float
    depth_m: float  # positive down


@dataclass(frozen=True, slots=True)
class ActuatorCommand:
    """What control asks of the actuators. Positive rudder turns to starboard (r > 0); positive stern plane
    pitches the nose down (dives), as in Prestero's convention (see sim/nldm.py)."""

    t_s: float
    thruster_rpm: float
    rudder_rad: float
    stern_plane_rad: float
    thruster_on: bool = True


@dataclass(frozen=True, slots=True)
class ActuatorFeedback:
    """What the autopilot reports it is putting out (SERVO_OUTPUT_RAW and friends)."""

    t_s: float
    thruster_pwm: int
    rudder_pwm: int
    stern_plane_pwm: int
    armed: bool
    battery_v: float = float("nan")


@dataclass(frozen=True, slots=True)
class GuidanceReference:
    t_s: float
    heading_ref_rad: float
    depth_ref_m: float
    thruster_on: bool
    heading_ref_rate_radps: float = 0.0
    active_waypoint: int = -1
    distance_to_waypoint_m: float = float("nan")
    thruster_rpm_setpoint: float = float("nan")  # NaN: the battery's rpm (control.thruster_mode)


class NavHealth(IntEnum):
    """Bit flags of ``NavEstimate.health``."""

    OK = 0
    NO_IMU = 1
    NO_GPS = 2
    REJECTED_INPUT = 4
    COVARIANCE_RESET = 8


@dataclass(frozen=True, slots=True)
class NavEstimate:
    t_s: float
    strategy: str
    north_m: float
    east_m: float
    heading_rad: float
    u_mps: float
    v_mps: float
    r_radps: float
    current_speed_mps: float
    current_dir_rad: float  # where the water flows to, clockwise from north
    std_north_m: float
    std_east_m: float
    down_m: float = 0.0
    lat_deg: float = float("nan")
    lon_deg: float = float("nan")
    covariance: np.ndarray | None = field(default=None, compare=False)
    health: int = 0


class MissionCommand(IntEnum):
    """MAVLink MAV_CMD values the mission accepts."""

    NAV_WAYPOINT = 16
    NAV_LOITER_TIME = 19
    NAV_RETURN_TO_LAUNCH = 20
    DO_CHANGE_SPEED = 178


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One mission item. ``depth_m`` is positive down (QGC's altitude field carries -depth)."""

    seq: int
    command: int
    lat_deg: float
    lon_deg: float
    depth_m: float = 0.0
    acceptance_radius_m: float = 0.0  # 0 means: use the config default
    hold_s: float = 0.0
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    north_m: float = float("nan")  # filled once projected on the mission origin
    east_m: float = float("nan")
