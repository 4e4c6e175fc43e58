"""What the app's services know of the vehicle as a whole: one status snapshot, and the one door to change it.

``VehicleView`` is how the ground-station face (and any other service) sees the vehicle: ``status()`` a
frozen snapshot (the tick's state plus the devices' health, which only the services know: they watch
wall-clock timeouts), ``apply(event)`` an event into the tick with its answer at once (``app.vehicle``),
``mission_items`` the mission held. The nav service (``app/services/nav.py``) implements it; tests use
their own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from app.mission import MissionState
from app.vehicle import EventResult, VehicleEvent
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, GpsFix, ImuSample, MissionItem, NavEstimate


@dataclass(frozen=True, slots=True)
class DeviceHealth:
    """SYS_STATUS's three bits for one device: fitted (present), used (enabled), working (healthy)."""

    present: bool = False
    enabled: bool = False
    healthy: bool = False
    detail: str = ""  # why not healthy, for people


@dataclass(frozen=True, slots=True)
class VehicleStatus:
    t_s: float  # navigation time of the last AHRS sample processed (NaN before the first)
    state: MissionState
    armed: bool
    current_seq: int  # item being flown (MISSION_CURRENT), -1 outside RUNNING
    mission_count: int
    estimate: NavEstimate | None  # the steering strategy's latest estimate (None before initialisation)
    imu: ImuSample | None  # the last AHRS sample
    gps: GpsFix | None  # the last fix received from the receiver (any quality)
    depth_m: float  # from the autopilot's pressure sensor, NaN before the first reading
    command: ActuatorCommand | None  # the last command sent to the autopilot
    battery_v: float  # from the autopilot, NaN when unknown
    ahrs: DeviceHealth
    gps_health: DeviceHealth
    depth: DeviceHealth
    autopilot: DeviceHealth
    origin: Origin  # the mission origin: the local NED plane's (0, 0)
    home_lat_deg: float  # the launch point (where the mission started), else the first fix, else the origin
    home_lon_deg: float
    failsafe: str = ""  # the active failsafe's reason, "" when none
    current_speed_var_m2ps2: float = math.nan  # variance of the current speed estimate


@dataclass(frozen=True, slots=True)
class AppliedEvent:
    """An event applied to the tick and its answer (published on ``Topic.EVENT``, logged by the recorder)."""

    t_s: float  # the tick's time when it was applied (after the sample of this time)
    event: VehicleEvent
    result: EventResult


class VehicleView(Protocol):
    def status(self) -> VehicleStatus: ...

    def apply(self, event: VehicleEvent) -> EventResult: ...

    @property
    def mission_items(self) -> tuple[MissionItem, ...]: ...


@dataclass(frozen=True, slots=True)
class GcsTraffic:
    """One MAVLink message to or from a ground station (published on ``Topic.GCS`` for the recorder)."""

    direction: str  # "in" or "out"
    link: str  # the link's URI
    msg: object  # the pymavlink message (received, or as sent: ``get_msgbuf()`` gives its bytes)
