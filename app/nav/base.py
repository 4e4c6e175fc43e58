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
from enum import IntEnum
from typing import Protocol, runtime_checkable

import numpy as np

from app.config import Config
from drivers.vocab.messages import ActuatorCommand, GpsFix, ImuSample, NavEstimate, NavHealth


class Inp(IntEnum):
    """Columns of the strategies' input rows (one row per AHRS sample: what the vehicle tick fills, and the
    MA-INS's batch input)."""

    T = 0
    ROLL = 1
    PITCH = 2
    HEADING = 3
    R_GYRO = 4
    FX = 5
    FY = 6
    FZ = 7
    N_CMD = 8
    D_CMD = 9
    GPS_VALID = 10  # 1: a fix arrived with this sample
    GPS_N = 11
    GPS_E = 12


N_INP = len(Inp)


class Est(IntEnum):
    """Columns of an estimate row: what a strategy's compiled step writes per sample (``RowStrategy``), raw from
    its state; the ``NavEstimate`` (wrapped heading, current as speed and direction, lat/lon) is built from the
    row only when someone asks (``RowStrategy.estimate_from``). ``A1..A6`` are the strategy's own quantities
    (each strategy's row enum names them); ``COV`` the covariance, row-major, in the online rows only."""

    T = 0
    NORTH = 1
    EAST = 2
    PSI = 3  # heading as the state holds it (not wrapped)
    A1 = 4
    A2 = 5
    A3 = 6
    A4 = 7
    A5 = 8
    A6 = 9
    VAR_N = 10  # the position's variances (NaN: none)
    VAR_E = 11
    HEALTH = 12  # NavHealth bits
    COV = 13  # first of the covariance's N_COV * N_COV, row-major (online rows)


# NavHealth's bits as plain ints (the compiled steps write the health into the row)
H_NO_IMU, H_NO_GPS, H_REJECTED, H_COV_RESET = (int(NavHealth.NO_IMU), int(NavHealth.NO_GPS),
                                               int(NavHealth.REJECTED_INPUT), int(NavHealth.COVARIANCE_RESET))
N_COV = 9  # the published covariance: the strategy's first nine states
EST_SMALL = int(Est.COV)  # a row without the covariance (a replay's rows)
EST_WIDTH = EST_SMALL + N_COV * N_COV  # with it (the online rows: the publish rates read it)


@runtime_checkable
class NavStrategy(Protocol):
    name: str

    def step(self, imu: ImuSample, cmd: ActuatorCommand, gps: GpsFix | None) -> NavEstimate: ...


@runtime_checkable
class RowStrategy(Protocol):
    """A strategy on preallocated arrays (what the vehicle tick drives): ``step_row`` runs one compiled call on
    the shared input row (``Inp`` columns) and writes row ``slot`` of ``out[:, j]`` (``Est``
    columns; the covariance when ``out`` is ``EST_WIDTH`` wide); ``estimate_from`` builds the ``NavEstimate``
    of such a row (bit for bit what ``step`` returns)."""

    name: str
    has_covariance: bool

    def step_row(self, row: np.ndarray, out: np.ndarray, slot: int, j: int) -> None: ...

    def estimate_from(self, r: np.ndarray) -> NavEstimate: ...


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
    # the AHRS heading the strategy gets is corrected by a learnt deviation curve's heading-dependent terms (B..E):
    # the MA-INS's heading error state is then the curve's residual (nav.heading_bias_std_deg), else the
    # uncorrected compass's (nav.heading_bias_uncalibrated_std_deg). False unless told: a raw AHRS is uncorrected
    heading_calibrated: bool = False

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
