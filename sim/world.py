"""The vehicle's world without its software: plant (NLDM), environment (current, waves) and sensor models.

One step per AHRS period (``sim.dt_s``):

    ws = world.sense()          the environment advances to t = k dT, the truth is sampled, the sensor
                                models give the AHRS sample, a GPS fix (when due and the antenna is dry
                                and the scenario allows GPS) and a depth reading (when due)
    world.advance(cmd)          the NLDM integrates the actuator command (rudder, stern plane, rpm) over
                                [k dT, (k+1) dT]

Everything random comes from one ``numpy.random.Generator`` seeded per run, consumed in that order, so
a seed means the same sea and the same sensor errors for whoever flies the world: the in-process harness
(``sim/harness.py``: world + the vehicle tick in a loop) and the SITL process (``sim/sitl.py``: world +
the device twins on pseudo-terminals and UDP).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from app.config import Config, replace
from drivers.vocab.geo import Origin
from drivers.vocab.messages import DepthSample, GpsFix, ImuSample
from drivers.vocab.truth_columns import TC
from sim.environment import Environment, EnvSample
from sim.nldm import Nldm, X, ground_motion
from sim.scenarios import Scenario
from sim.sensors import SensorSuite
from sim.truth import TruthSample


def scenario_config(cfg: Config, scenario: Scenario) -> Config:
    """The run's config: the scenario's environment laid over the vehicle file."""
    return replace(cfg, {"environment": {
        "current": {"speed_mps": scenario.current_speed_mps, "direction_deg": scenario.current_dir_deg},
        "waves": {"sea_state": scenario.sea_state},
    }})


@dataclass(frozen=True, slots=True)
class WorldSample:
    """What the world gives at one step: the truth and what the sensors make of it."""

    k: int
    t_s: float
    truth: TruthSample
    env: EnvSample
    imu: ImuSample
    gps: GpsFix | None
    depth: DepthSample | None


def _truth_sample(x: np.ndarray, gm: np.ndarray, env: EnvSample, t_s: float) -> TruthSample:
    return TruthSample(
        t_s=t_s, north_m=float(x[X.N]), east_m=float(x[X.E]), down_m=float(x[X.D]),
        roll_rad=float(x[X.PHI]), pitch_rad=float(x[X.THETA]), heading_rad=float(x[X.PSI]),
        vel_ned_mps=gm[0:3].copy(), accel_ned_mps2=gm[3:6].copy(), gyro_frd_radps=x[X.P:X.R + 1].copy(),
        nu_r_mps=x[X.UR:X.WR + 1].copy(), current_ned_mps=env.current_ned_mps,
        wave_heading_rad=env.wave_heading_rad, rudder_rad=float(x[X.DELTA_R]),
        stern_plane_rad=float(x[X.DELTA_S]), rpm=float(x[X.RPM]),
    )


class World:
    """One scenario's world with one seed. ``at_rest``: start stopped (thruster off, no way on) instead of
    at the scenario's initial speed and shaft speed, as a vehicle waiting at the surface for its mission."""

    def __init__(self, cfg: Config, scenario: Scenario, *, seed: int | None = None, plant: Nldm | None = None,
                 at_rest: bool = False) -> None:
        self.cfg = scenario_config(cfg, scenario)
        self.scenario = scenario
        self.seed = self.cfg.sim.seed if seed is None else seed
        self.dt_s = self.cfg.sim.dt_s
        self.plant = plant or Nldm.from_config(self.cfg.vehicle)
        self.rng = np.random.default_rng(self.seed)
        self.origin = Origin(self.cfg.sensors.gps.origin_lat_deg, self.cfg.sensors.gps.origin_lon_deg)
        g = self.cfg.vehicle.hull.gravity_mps2
        self.env = Environment(self.cfg.environment, self.rng, self.dt_s, gravity_mps2=g)
        self.sensors = SensorSuite(self.cfg.sensors, self.rng, self.dt_s, self.origin, gravity_mps2=g)
        init = scenario.initial
        self.x = self.plant.initial_state(north_m=init.north_m, east_m=init.east_m, down_m=init.depth_m,
                                          heading_rad=math.radians(init.heading_deg),
                                          u_mps=0.0 if at_rest else init.u_mps, rpm=0.0 if at_rest else init.rpm)
        self._x_next = np.empty_like(self.x)
        self._xdot = np.empty_like(self.x)
        self._gm = np.empty(9)
        self.cmd_vec = np.zeros(3)
        self.k = 0
        self._env: EnvSample | None = None

    @property
    def t_s(self) -> float:
        """Time of the next ``sense()``."""
        return self.k * self.dt_s

    @property
    def steps_total(self) -> int:
        return round(self.scenario.duration_s / self.dt_s)

    def sense(self) -> WorldSample:
        """Advance the environment to this step's time and sample the truth and the sensors."""
        t = self.k * self.dt_s
        x = self.x
        env = self.env.step(t, float(x[X.D]))
        self.plant.xdot(x, self.cmd_vec, env.current_ned_mps, env.wave_body_mps, out=self._xdot)
        ground_motion(x, self._xdot, env.current_ned_mps, env.wave_body_mps, self._gm)
        ts = _truth_sample(x, self._gm, env, t)
        s = self.sensors
        imu = s.ahrs.sample(ts)
        gps = s.gps.sample(ts)
        if gps is not None and not self.scenario.gps_allowed(t):
            gps = None
        depth = s.depth.sample(ts)
        self._env = env
        return WorldSample(k=self.k, t_s=t, truth=ts, env=env, imu=imu, gps=gps, depth=depth)

    def record(self, row: np.ndarray) -> None:
        """This step's ``TRUTH_COLUMNS`` row (after ``set_command``, before ``advance``)."""
        env = self._env
        assert env is not None, "record() after sense()"
        _record(row, self.k * self.dt_s, self.x, self._gm, env.current_ned_mps, env.current_speed_mps,
                env.current_dir_rad, env.wave_heading_rad, self.cmd_vec)

    def set_command(self, rudder_rad: float, stern_plane_rad: float, rpm: float) -> None:
        """The plant input from now on (held until changed)."""
        self.cmd_vec[0] = rudder_rad
        self.cmd_vec[1] = stern_plane_rad
        self.cmd_vec[2] = rpm

    def advance(self) -> None:
        """Integrate the command in force over one step."""
        env = self._env
        assert env is not None, "advance() after sense()"
        self.plant.step(self.x, self.cmd_vec, env.current_ned_mps, env.wave_body_mps, self.dt_s, self._x_next)
        self.x, self._x_next = self._x_next, self.x
        self.k += 1


# the truth row's columns (drivers.vocab.truth_columns), as compile-time constants of _record
_T, _N, _HEADING = TC["t_s"], TC["north_m"], TC["heading_rad"]
_U, _W = TC["u_mps"], TC["w_mps"]
_UR, _R = TC["ur_mps"], TC["r_radps"]
_CUR_N, _CUR_E, _CUR_SPEED, _CUR_DIR = (TC["current_north_mps"], TC["current_east_mps"], TC["current_speed_mps"],
                                        TC["current_dir_rad"])
_WAVE, _RPM, _RUDDER, _STERN = TC["wave_heading_rad"], TC["rpm"], TC["rudder_rad"], TC["stern_plane_rad"]
_RPM_CMD, _RUDDER_CMD, _STERN_CMD = TC["rpm_cmd"], TC["rudder_cmd_rad"], TC["stern_plane_cmd_rad"]


@numba.njit(cache=True)
def _record(row: np.ndarray, t: float, x: np.ndarray, gm: np.ndarray, current_ned: np.ndarray, current_speed: float,
            current_dir: float, wave_heading: float, cmd_vec: np.ndarray) -> None:
    """One row of TRUTH_COLUMNS (compiled: it runs at every step)."""
    row[_T] = t
    row[_N:_HEADING + 1] = x[X.N:X.PSI + 1]
    row[_U:_W + 1] = gm[6:9]
    row[_UR:_R + 1] = x[X.UR:X.R + 1]
    row[_CUR_N] = current_ned[0]
    row[_CUR_E] = current_ned[1]
    row[_CUR_SPEED] = current_speed
    row[_CUR_DIR] = current_dir
    row[_WAVE] = wave_heading
    row[_RPM] = x[X.RPM]
    row[_RUDDER] = x[X.DELTA_R]
    row[_STERN] = x[X.DELTA_S]
    row[_RPM_CMD] = cmd_vec[2]
    row[_RUDDER_CMD] = cmd_vec[0]
    row[_STERN_CMD] = cmd_vec[1]
