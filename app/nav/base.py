"""What every navigation strategy shares: the step protocol and the start values (no strategy imports another).

Every strategy steps once per AHRS sample on the same inputs and returns a ``NavEstimate``::

    step(imu: ImuSample, cmd: ActuatorCommand, gps: GpsFix | None) -> NavEstimate

``cmd`` is the command in force from this sample on (the vehicle tick, ``app/vehicle.py``, produces it
from this sample); ``gps`` is the fix the tick placed on this sample, if any. ``app/nav/strategy.py``
builds them by name; the strategies themselves (``mains``, ``baseline``) import only this module, so
the factory can import them without a cycle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from app.config import Config
from drivers.vocab.messages import ActuatorCommand, GpsFix, ImuSample, NavEstimate


@runtime_checkable
class NavStrategy(Protocol):
    name: str

    def step(self, imu: ImuSample, cmd: ActuatorCommand, gps: GpsFix | None) -> NavEstimate: ...


@dataclass(frozen=True, slots=True)
class StrategyInit:
    """What a strategy is told at the start (then never the truth again).

    ``u_mps``/``v_mps`` are water-relative body velocities; ``rpm``/``rudder_rad`` the actuators' state at
    the start. ``current_speed_mps``/``current_dir_rad`` are the filters' initial current (the direction
    is what the identification manoeuvre gave); None takes ``nav.current_speed0_mps`` and
    ``nav.current_direction_deg`` from the config.
    """

    t_s: float = 0.0
    north_m: float = 0.0
    east_m: float = 0.0
    heading_rad: float = 0.0
    u_mps: float = 0.0
    v_mps: float = 0.0
    r_radps: float = 0.0
    rpm: float = 0.0
    rudder_rad: float = 0.0
    current_speed_mps: float | None = None
    current_dir_rad: float | None = None
    # how well the start's current is known (the identification manoeuvre's standard error); None: the
    # config's p0 (nav.noise.p0_vc_mps, nav.baseline.p0_current_mps), for a current that is only guessed
    current_speed_std_mps: float | None = None

    def current_speed(self, cfg: Config) -> float:
        return cfg.nav.current_speed0_mps if self.current_speed_mps is None else float(self.current_speed_mps)

    def current_dir(self, cfg: Config) -> float:
        d = math.radians(cfg.nav.current_direction_deg) if self.current_dir_rad is None else self.current_dir_rad
        return (float(d) + math.pi) % (2.0 * math.pi) - math.pi

    def ground_velocity_ned(self, cfg: Config) -> tuple[float, float]:
        """``R(psi) [u, v] + V_c [cos beta_c, sin beta_c]``: the start's velocity over ground."""
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        vc, b = self.current_speed(cfg), self.current_dir(cfg)
        return (c * self.u_mps - s * self.v_mps + vc * math.cos(b),
                s * self.u_mps + c * self.v_mps + vc * math.sin(b))
