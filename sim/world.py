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
from enum import IntEnum

import numba
import numpy as np

from app.config import Config, replace
from drivers.vocab.geo import Origin
from drivers.vocab.messages import DepthSample, GpsFix, ImuSample
from drivers.vocab.truth_columns import TC
from sim.environment import Environment, EnvOut, EnvSample, env_at, env_sample
from sim.nldm import STATE_DIM, Nldm, X, derivatives, ground_motion, rk4_step
from sim.scenarios import Scenario
from sim.sensors import AhrsOut, SensorSuite, ahrs_outputs
from sim.truth import TruthSample


def scenario_config(cfg: Config, scenario: Scenario) -> Config:
    """The run's config: the scenario's environment laid over the vehicle file."""
    return replace(cfg, {"environment": {
        "current": {"speed_mps": scenario.current_speed_mps, "direction_deg": scenario.current_dir_deg},
        "waves": {"sea_state": scenario.sea_state},
    }})


class G(IntEnum):
    """Slots of ``sim.nldm.ground_motion``'s output: ground velocity and kinematic acceleration (NED), ground
    velocity (body)."""

    VN = 0
    VE = 1
    VD = 2
    AN = 3
    AE = 4
    AD = 5
    U = 6
    V = 7
    W = 8


class WS(IntEnum):
    """Offsets of the parts of one step's sample buffer that ``_sense`` fills: the plant state (``X`` slots),
    the ground motion (``G`` slots), the environment (``sim.environment.EnvOut``), the AHRS outputs
    (``sim.sensors.AhrsOut``)."""

    X = 0
    GM = STATE_DIM
    ENV = STATE_DIM + len(G)
    AHRS = STATE_DIM + len(G) + len(EnvOut)
    SIZE = STATE_DIM + len(G) + len(EnvOut) + len(AhrsOut)


def _truth_sample(t_s: float, buf: np.ndarray, v: list[float]) -> TruthSample:
    """The ``TruthSample`` of a step's sample buffer ``buf`` (``v``: its values as floats); the arrays are views."""
    env, gm = WS.ENV, WS.GM
    return TruthSample(
        t_s=t_s, north_m=v[X.N], east_m=v[X.E], down_m=v[X.D], roll_rad=v[X.PHI], pitch_rad=v[X.THETA],
        heading_rad=v[X.PSI], vel_ned_mps=buf[gm + G.VN:gm + G.VD + 1], accel_ned_mps2=buf[gm + G.AN:gm + G.AD + 1],
        gyro_frd_radps=buf[X.P:X.R + 1], nu_r_mps=buf[X.UR:X.WR + 1],
        current_ned_mps=buf[env + EnvOut.CUR_N:env + EnvOut.CUR_D + 1],
        wave_heading_rad=v[env + EnvOut.WAVE_HEADING], rudder_rad=v[X.DELTA_R], stern_plane_rad=v[X.DELTA_S],
        rpm=v[X.RPM],
    )


class WorldSample:
    """What the world gives at one step: the sensors' samples, and the truth and the environment they were made
    from (built from the step's sample buffer when first asked for: most steps of most runs never look)."""

    __slots__ = ("_env", "_truth", "_v", "buf", "depth", "gps", "imu", "k", "t_s")

    def __init__(self, k: int, t_s: float, buf: np.ndarray, v: list[float], imu: ImuSample, gps: GpsFix | None,
                 depth: DepthSample | None, truth: TruthSample | None = None) -> None:
        self.k, self.t_s, self.buf, self._v = k, t_s, buf, v
        self.imu, self.gps, self.depth = imu, gps, depth
        self._truth = truth
        self._env: EnvSample | None = None

    @property
    def truth(self) -> TruthSample:
        if self._truth is None:
            self._truth = _truth_sample(self.t_s, self.buf, self._v)
        return self._truth

    @property
    def env(self) -> EnvSample:
        if self._env is None:
            self._env = env_sample(self.t_s, self.buf, WS.ENV)
        return self._env


@numba.njit(cache=True)
def _sense(x: np.ndarray, cmd: np.ndarray, p: np.ndarray, minv: np.ndarray, strip_x: np.ndarray,
           strip_w: np.ndarray, env_blk: np.ndarray, env_i: int, env_c: np.ndarray, t_s: float, ahrs_blk: np.ndarray,
           ahrs_i: int, ahrs_c: np.ndarray, xdot: np.ndarray, out: np.ndarray) -> None:
    """One step's sample buffer (``WS``): the environment at ``t_s`` and the hull's depth, the plant's
    derivative under the command in force, the ground motion, the AHRS outputs (compiled, in one call: the
    same functions ``Environment.step``, ``Nldm.xdot`` and ``Ahrs.sample`` run one by one)."""
    for j in range(x.shape[0]):
        out[WS.X + j] = x[j]
    env_at(env_blk, env_i, t_s, x[X.D], env_c, out, WS.ENV)
    cur = out[WS.ENV + EnvOut.CUR_N:WS.ENV + EnvOut.CUR_D + 1]
    wave = out[WS.ENV + EnvOut.WAVE_X:WS.ENV + EnvOut.WAVE_Z + 1]
    derivatives(x, cmd, cur, wave, p, minv, strip_x, strip_w, xdot)
    ground_motion(x, xdot, cur, wave, out[WS.GM:WS.GM + G.W + 1])
    ahrs_outputs(x[X.PHI], x[X.THETA], x[X.PSI], out[WS.GM + G.AN], out[WS.GM + G.AE], out[WS.GM + G.AD],
                  x[X.P], x[X.Q], x[X.R], out[WS.ENV + EnvOut.WAVE_HEADING], ahrs_blk, ahrs_i, ahrs_c, out, WS.AHRS)


@numba.njit(cache=True)
def _advance(x: np.ndarray, cmd: np.ndarray, buf: np.ndarray, p: np.ndarray, minv: np.ndarray,
             strip_x: np.ndarray, strip_w: np.ndarray, dt: float, out: np.ndarray) -> None:
    """The plant step (``sim.nldm.rk4_step``) over this step's environment in the sample buffer."""
    rk4_step(x, cmd, buf[WS.ENV + EnvOut.CUR_N:WS.ENV + EnvOut.CUR_D + 1],
             buf[WS.ENV + EnvOut.WAVE_X:WS.ENV + EnvOut.WAVE_Z + 1], p, minv, strip_x, strip_w, dt, out)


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
        self._strip_x = np.ascontiguousarray(self.plant.hydro.strip_x, dtype=float)
        self._strip_w = np.ascontiguousarray(self.plant.hydro.strip_w, dtype=float)
        self.cmd_vec = np.zeros(3)
        self.k = 0
        self._buf: np.ndarray | None = None  # the last sense()'s sample buffer (WS)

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
        env_blk, env_i = self.env.take()
        s = self.sensors
        ahrs = s.ahrs
        ahrs_blk, ahrs_i = ahrs.take()
        buf = np.empty(WS.SIZE)
        pl = self.plant
        _sense(self.x, self.cmd_vec, pl.params, pl.minv, self._strip_x, self._strip_w, env_blk, env_i,
               self.env.consts, t, ahrs_blk, ahrs_i, ahrs.consts, self._xdot, buf)
        v = buf.tolist()
        imu = ahrs.imu_sample(t, v, WS.AHRS)
        truth = None
        gps = None
        epoch = s.gps.due(t)
        if epoch >= 0:
            truth = _truth_sample(t, buf, v)
            gps = s.gps.fix(epoch, truth)
            if gps is not None and not self.scenario.gps_allowed(t):
                gps = None
        depth = s.depth.reading(t, v[X.D])
        self._buf = buf
        return WorldSample(self.k, t, buf, v, imu, gps, depth, truth)

    def record(self, row: np.ndarray) -> None:
        """This step's ``TRUTH_COLUMNS`` row (after ``set_command``, before ``advance``)."""
        buf = self._buf
        assert buf is not None, "record() after sense()"
        _record(row, self.k * self.dt_s, buf, self.cmd_vec)

    def set_command(self, rudder_rad: float, stern_plane_rad: float, rpm: float) -> None:
        """The plant input from now on (held until changed)."""
        self.cmd_vec[0] = rudder_rad
        self.cmd_vec[1] = stern_plane_rad
        self.cmd_vec[2] = rpm

    def advance(self) -> None:
        """Integrate the command in force over one step."""
        buf = self._buf
        assert buf is not None, "advance() after sense()"
        pl = self.plant
        _advance(self.x, self.cmd_vec, buf, pl.params, pl.minv, self._strip_x, self._strip_w, self.dt_s,
                 self._x_next)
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
def _record(row: np.ndarray, t: float, buf: np.ndarray, cmd_vec: np.ndarray) -> None:
    """One row of TRUTH_COLUMNS from the step's sample buffer (compiled: it runs at every step)."""
    row[_T] = t
    row[_N:_HEADING + 1] = buf[WS.X + X.N:WS.X + X.PSI + 1]
    row[_U:_W + 1] = buf[WS.GM + G.U:WS.GM + G.W + 1]
    row[_UR:_R + 1] = buf[WS.X + X.UR:WS.X + X.R + 1]
    row[_CUR_N] = buf[WS.ENV + EnvOut.CUR_N]
    row[_CUR_E] = buf[WS.ENV + EnvOut.CUR_E]
    row[_CUR_SPEED] = buf[WS.ENV + EnvOut.SPEED]
    row[_CUR_DIR] = buf[WS.ENV + EnvOut.DIR]
    row[_WAVE] = buf[WS.ENV + EnvOut.WAVE_HEADING]
    row[_RPM] = buf[WS.X + X.RPM]
    row[_RUDDER] = buf[WS.X + X.DELTA_R]
    row[_STERN] = buf[WS.X + X.DELTA_S]
    row[_RPM_CMD] = cmd_vec[2]
    row[_RUDDER_CMD] = cmd_vec[0]
    row[_STERN_CMD] = cmd_vec[1]
