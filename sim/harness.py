"""The in-process closed loop: the world (``sim/world.py``: plant, environment, sensors) and the vehicle
tick (``app/vehicle.py``: mission, guidance, autopilot and the navigation strategies) in a for-loop, no I/O.

One step per AHRS period (0.01 s): the world senses (the sensor models produce the same message types
the drivers do), the tick turns the samples into an ActuatorCommand and every strategy's estimate, and
the NLDM integrates the command over the step. The tick is the one the app, the SITL and the replay run.
A scenario flown open loop (a rudder/rpm schedule) or by a test's own controller gives the tick its
command from outside (``VehicleTick.step(command=...)``); a mission (``MissionController``) is flown by
the tick's own pilot. Everything random comes from one ``numpy.random.Generator`` seeded per run: same
seed, same bits.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from dataclasses import replace as dc_replace
from typing import Protocol

import numpy as np

from app.config import Config, replace
from app.guidance.current import FlowEstimate
from app.mission import MissionLog
from app.nav.metrics import strategy_metrics
from app.nav.strategy import StrategyInit, make_strategy
from app.pilot import Pilot
from app.vehicle import Arm, StartMission, SteerInput, TickOutput, VehicleTick
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, DepthSample, GpsFix, ImuSample, NavEstimate
from drivers.vocab.truth_columns import TC, TRUTH_COLUMNS
from sim.nldm import Nldm
from sim.scenarios import Scenario, mission_config
from sim.truth import TruthSample
from sim.world import World, WorldSample, scenario_config

__all__ = ["TC", "TRUTH_COLUMNS", "Controller", "DepthKeeper", "Estimator", "Harness", "MissionController",
           "OpenLoopController", "RunResult", "StepContext", "make_estimators", "scenario_config", "strategy_init"]


class StepContext:
    """What a controller sees at one step: the sensor samples (never the truth, unless it asks: ``truth`` is
    built from the world's sample only then)."""

    __slots__ = ("_sample", "depth", "gps", "imu", "last_depth", "nav", "t_s")

    def __init__(self, t_s: float, imu: ImuSample, gps: GpsFix | None, depth: DepthSample | None,
                 last_depth: DepthSample | None, sample: WorldSample, nav: dict[str, NavEstimate]) -> None:
        self.t_s, self.imu, self.gps, self.depth, self.last_depth, self.nav = t_s, imu, gps, depth, last_depth, nav
        self._sample = sample

    @property
    def truth(self) -> TruthSample:
        return self._sample.truth


class Controller(Protocol):
    def __call__(self, ctx: StepContext) -> ActuatorCommand: ...


class Estimator(Protocol):
    def step(self, imu: ImuSample, cmd: ActuatorCommand, gps: GpsFix | None) -> NavEstimate: ...


@dataclass
class DepthKeeper:
    """Stern plane holding a depth from the measured depth and the AHRS pitch (cascade P / PD).

    Stands in for the planes when a scenario is open loop in the horizontal plane. Positive stern
    plane dives; so the pitch reference is nose-down (negative) when the vehicle must go deeper.
    """

    depth_ref_m: float = 0.0
    k_depth_rad_per_m: float = 0.15
    max_pitch_rad: float = 0.25
    k_pitch: float = 2.0
    k_q_s: float = 3.0
    limit_rad: float = 0.5236

    def __call__(self, depth_m: float, pitch_rad: float, q_radps: float) -> float:
        lim = self.max_pitch_rad
        theta_ref = -min(lim, max(-lim, self.k_depth_rad_per_m * (self.depth_ref_m - depth_m)))
        d = self.k_pitch * (pitch_rad - theta_ref) + self.k_q_s * q_radps
        return min(self.limit_rad, max(-self.limit_rad, d))


@dataclass
class OpenLoopController:
    """The scenario's rudder/rpm schedule, with the planes holding the scenario's depth."""

    scenario: Scenario
    keeper: DepthKeeper

    def __call__(self, ctx: StepContext) -> ActuatorCommand:
        assert self.scenario.schedule is not None
        rudder, rpm = self.scenario.schedule.at(ctx.t_s)
        depth = ctx.last_depth.depth_m if ctx.last_depth is not None else 0.0
        stern = self.keeper(depth, ctx.imu.pitch_rad, ctx.imu.gyro_frd_radps[1])
        return ActuatorCommand(t_s=ctx.t_s, thruster_rpm=rpm, rudder_rad=rudder, stern_plane_rad=stern,
                               thruster_on=rpm > 0.0)


@dataclass
class RunResult:
    scenario: Scenario
    seed: int
    dt_s: float
    truth: np.ndarray  # rows per recorded step, columns TRUTH_COLUMNS
    origin: Origin = field(default_factory=lambda: Origin(0.0, 0.0))  # mission origin of the local NED plane
    imu: list[ImuSample] = field(default_factory=list)
    gps: list[GpsFix] = field(default_factory=list)
    depth: list[DepthSample] = field(default_factory=list)
    commands: list[ActuatorCommand] = field(default_factory=list)
    nav: dict[str, list[NavEstimate]] = field(default_factory=dict)
    truth_samples: list[TruthSample] = field(default_factory=list)
    # the AHRS's deviation curve of this run (A..E, rad): the truth a heading calibration is checked against
    deviation_coeffs_rad: np.ndarray | None = None

    def column(self, name: str) -> np.ndarray:
        return self.truth[:, TC[name]]

    @property
    def distance_m(self) -> float:
        n, e = self.column("north_m"), self.column("east_m")
        return float(np.sum(np.hypot(np.diff(n), np.diff(e))))

    def nav_array(self, name: str, field_name: str) -> np.ndarray:
        """One field of one strategy's estimates, one value per step."""
        est = self.nav[name]
        return np.fromiter((getattr(e, field_name) for e in est), float, len(est))

    def metrics(self):  # -> dict[str, app.nav.metrics.StrategyMetrics]
        """Each strategy's accuracy against the truth over the whole run (app/nav/metrics.py)."""
        t = self.column("t_s")
        out = {}
        for name in self.nav:
            out[name] = strategy_metrics(
                name, t, self.nav_array(name, "north_m"), self.nav_array(name, "east_m"),
                self.column("north_m"), self.column("east_m"),
                est_current_speed_mps=self.nav_array(name, "current_speed_mps"),
                est_current_dir_rad=self.nav_array(name, "current_dir_rad"),
                true_current_speed_mps=self.column("current_speed_mps"),
                true_current_dir_rad=self.column("current_dir_rad"))
        return out

    @property
    def sim_time_s(self) -> float:
        return float(self.truth[-1, 0]) if len(self.truth) else 0.0


def strategy_init(scenario: Scenario, *, current_speed_mps: float | None = None,
                  current_dir_deg: float | None = None):  # -> app.nav.strategy.StrategyInit
    """What the estimators are told at the start: the start pose, and the current as identified before the
    mission (by default the scenario's true mean; ``NavInit`` or the arguments override it)."""
    ini, nav = scenario.initial, scenario.nav_init
    vc = current_speed_mps if current_speed_mps is not None else (
        nav.current_speed_mps if nav.current_speed_mps is not None else scenario.current_speed_mps)
    beta = current_dir_deg if current_dir_deg is not None else (
        nav.current_dir_deg if nav.current_dir_deg is not None else scenario.current_dir_deg)
    return StrategyInit(t_s=0.0, north_m=ini.north_m + nav.position_error_m[0],
                        east_m=ini.east_m + nav.position_error_m[1], heading_rad=math.radians(ini.heading_deg),
                        u_mps=ini.u_mps, rpm=ini.rpm, current_speed_mps=vc, current_dir_rad=math.radians(beta),
                        current_speed_std_mps=nav.current_speed_std_mps)


def make_estimators(cfg: Config, scenario: Scenario, names: Iterable[str], origin: Origin, *,
                    current_speed_mps: float | None = None, current_dir_deg: float | None = None,
                    noise=None, heading_calibrated: bool = False) -> dict[str, Estimator]:
    """The named strategies, all started alike; ``noise`` (an EM calibration, ``FilterNoise``) goes to the MA-INS;
    ``heading_calibrated``: the AHRS heading they get is corrected by a learnt curve (``StrategyInit``)."""
    init = dc_replace(strategy_init(scenario, current_speed_mps=current_speed_mps, current_dir_deg=current_dir_deg),
                      heading_calibrated=heading_calibrated)
    out: dict[str, Estimator] = {}
    for name in names:
        if name == "mains" and noise is not None:
            # the MA-INS's compiled module loads when a filter is built (app.nav.strategy does the same)
            from app.nav.calibration_data import calibrated_strategy

            out[name] = calibrated_strategy(cfg, origin, init, noise, name=name)
        else:
            out[name] = make_strategy(name, cfg, origin, init)
    return out


class Harness:
    """Flies one scenario with one seed. ``controller`` None: the scenario's open-loop schedule; a
    ``MissionController``: the tick's pilot flies the scenario's mission; any other controller gives the
    tick its command at every step."""

    def __init__(self, cfg: Config, scenario: Scenario, *, seed: int | None = None,
                 controller: Controller | None = None, estimators: dict[str, Estimator] | None = None,
                 plant: Nldm | None = None, keep_truth_samples: bool = False, nav: Iterable[str] = (),
                 nav_current_speed_mps: float | None = None, nav_current_dir_deg: float | None = None,
                 nav_cfg: Config | None = None, nav_noise=None, heading_cal=None) -> None:
        self.world = World(cfg, scenario, seed=seed, plant=plant)
        self.cfg = self.world.cfg
        self.scenario = scenario
        self.seed = self.world.seed
        self.dt_s = self.world.dt_s
        self.plant = self.world.plant
        self.origin = self.world.origin
        if controller is None:
            if scenario.schedule is None:
                raise ValueError(f"scenario {scenario.name} has no open-loop schedule: give a controller")
            controller = OpenLoopController(scenario, DepthKeeper(depth_ref_m=scenario.depth_m))
        self.controller = controller
        self.estimators = dict(estimators or {})
        if nav:
            # the estimators get the vehicle file's config (nav section, calibration), not the truth's
            self.estimators.update(make_estimators(nav_cfg or cfg, scenario, nav, self.origin,
                                                   current_speed_mps=nav_current_speed_mps,
                                                   current_dir_deg=nav_current_dir_deg, noise=nav_noise,
                                                   heading_calibrated=heading_cal is not None
                                                   and heading_cal.corrects_turns))
        self.keep_truth_samples = keep_truth_samples
        self._vehicle_cfg = cfg
        self.heading_cal = heading_cal  # an app.nav.heading_cal.DeviationCurve the tick corrects the AHRS by
        self.tick = self._make_tick()

    def _make_tick(self) -> VehicleTick:
        """The vehicle tick on the harness's estimators (built at ``run``: a caller may replace them first)."""
        mc = self.controller if isinstance(self.controller, MissionController) else None
        steer = mc.steer_on if mc is not None and mc.steer_on != "truth" else None
        if steer is not None and steer not in self.estimators:
            raise ValueError(f"steer_on {steer!r}: no such estimator in the harness ({', '.join(self.estimators)})")
        return VehicleTick(mc.pilot.cfg if mc is not None else self._vehicle_cfg,
                           pilot=mc.pilot if mc is not None else False, estimators=self.estimators, steer_on=steer,
                           origin=self.origin, init=strategy_init(self.scenario), heading_cal=self.heading_cal)

    @property
    def x(self) -> np.ndarray:
        return self.world.x

    def run(self, progress: Callable[[float], None] | None = None,
            hooks: Iterable[Callable[[StepContext, ActuatorCommand], None]] = ()) -> RunResult:
        if self.tick.estimators != self.estimators:  # replaced after construction
            self.tick = self._make_tick()
        world, tick = self.world, self.tick
        n_steps = round(self.scenario.duration_s / self.dt_s)
        truth = np.empty((n_steps, len(TRUTH_COLUMNS)))
        res = RunResult(scenario=self.scenario, seed=self.seed, dt_s=self.dt_s, truth=truth, origin=self.origin,
                        nav={k: [] for k in self.estimators},
                        deviation_coeffs_rad=np.array(world.sensors.ahrs.deviation_coeffs_rad, dtype=float))
        last_depth: DepthSample | None = None
        hooks = tuple(hooks)
        mc = self.controller if isinstance(self.controller, MissionController) else None
        if mc is not None:
            mc.begin(tick)
        every = max(1, n_steps // 200)
        for k in range(n_steps):
            ws = world.sense()
            t, imu, gps, depth = ws.t_s, ws.imu, ws.gps, ws.depth
            if depth is not None:
                last_depth = depth
                res.depth.append(depth)
            res.imu.append(imu)
            if gps is not None:
                res.gps.append(gps)
            ctx = StepContext(t, imu, gps, depth, last_depth, ws, tick.last_nav)
            fixes = (gps,) if gps is not None else ()
            depths = (depth,) if depth is not None else ()
            if mc is not None:
                out = tick.step(imu, fixes, depths, steer=mc.steer(ctx))
                mc.observe(out)
            else:
                out = tick.step(imu, fixes, depths, command=self.controller(ctx))
            cmd = out.command
            res.commands.append(cmd)
            for name, est in out.nav.items():
                res.nav[name].append(est)
            for h in hooks:
                h(ctx, cmd)
            if self.keep_truth_samples:
                res.truth_samples.append(ws.truth)
            world.set_command(cmd.rudder_rad, cmd.stern_plane_rad, cmd.thruster_rpm if cmd.thruster_on else 0.0)
            world.record(truth[k])
            world.advance()
            if progress is not None and k % every == 0:
                progress(t)
        return res


class MissionController:
    """The scenario's waypoints flown by the vehicle tick's pilot (``app.pilot``: mission, guidance, autopilot).

    ``steer_on`` is ``"truth"`` (the plant's position: the switch to steer on truth) or the name of an
    estimator in the harness, whose latest ``NavEstimate`` the guidance then steers on. The autopilot's
    inner loops always use the sensors (AHRS, depth). Armed and started at the first step, without the
    circle manoeuvre (the scenarios tell the filters the current as identified before the mission), or with
    it (``current_id``: the circle of ``cfg.mission`` first, as the vehicle flies it; the current identified
    and the heading deviation learnt onboard). Keeps the mission's log and, with ``record``, the heading
    reference at every step.
    """

    def __init__(self, cfg: Config, scenario: Scenario, *, steer_on: str = "truth", record: bool = True,
                 current_id: bool = False) -> None:
        # the scenario's profiles (S1..S5: the paper's guidance) over the run's config
        self.pilot = Pilot(replace(mission_config(cfg, scenario), {"mission": {"current_id_enable": current_id}}))
        self.warnings = self.pilot.load(scenario.waypoints)
        self.steer_on = steer_on
        self.log = MissionLog()
        self.record = record
        # per step: t_s, heading_ref_rad, heading_ref_rate_radps, mission state, active item
        self.reference: list[tuple[float, float, float, int, int]] = []

    @property
    def mission(self):  # -> app.mission.Mission
        return self.pilot.mission

    def begin(self, tick: VehicleTick) -> None:
        """Arm and start at the first step (the events go through the tick, as a ground station's would)."""
        for ev in (Arm(source="scenario start"), StartMission(source="scenario start")):
            r = tick.apply(ev, t_s=0.0)
            if not r.accepted:
                raise RuntimeError(f"scenario start: {r.text}")

    def steer(self, ctx: StepContext) -> SteerInput | None:
        """Steering on truth: the plant's position, speed through the water and current (known exactly);
        else the tick's estimate."""
        if self.steer_on == "truth":
            u = float(ctx.truth.nu_r_mps[0])
            cn, ce = (float(c) for c in ctx.truth.current_ned_mps[:2])
            return SteerInput(ctx.truth, u, FlowEstimate(u, cn, ce, 0.0, True))
        return None

    def observe(self, out: TickOutput) -> None:
        m = out.mission
        assert m is not None
        self.log.add(m)
        if self.record:
            r = m.reference
            self.reference.append((out.t_s, r.heading_ref_rad, r.heading_ref_rate_radps, int(m.state),
                                   m.current_seq))

    def __call__(self, ctx: StepContext) -> ActuatorCommand:
        raise TypeError("a MissionController is flown by the harness's vehicle tick, not called")
