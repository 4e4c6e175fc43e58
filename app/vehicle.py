"""The vehicle tick: one pure step per AHRS sample, the same for the in-process harness, the app, the SITL
and the replay (docs/app.md, 'One step per AHRS sample').

    out = tick.step(imu_k, gps=fixes_since_last, depth=depths_since_last)

The order of work in one step, a contract:

1. The inputs that arrived since the last sample are queued by their ``t_s``; each GPS fix and depth
   reading goes with the *first AHRS sample at or after its t_s* (one rule, ``PLACEMENT_TOL_S``). A fix
   that arrives after its sample was processed goes with the first sample processed after it (it cannot
   go back); when several fixes fall on one sample the newest is used and the others are counted as
   superseded. Depth: the newest reading placed at or before this sample.
2. Navigation is initialised, if it is not yet, from the first valid fix placed (position) and this
   sample's AHRS heading, the current from the config (``nav.current_speed0_mps``,
   ``nav.current_direction_deg``), unless a start was given (``init``: the harness's scenarios).
3. The pilot (mission, guidance, autopilot: ``app.pilot``) steps on sample k and the *steering
   strategy's estimate of sample k-1* (position and heading; depth always from the pressure sensor),
   giving command k. An external command (open-loop test manoeuvres) replaces the pilot's.
4. Every navigation strategy steps on (sample k, command k, the fix placed on k).
5. The circle manoeuvre's fixes are collected while CURRENT_ID; when it ends (sample k) the current's
   identification (``app.nav.current_id``) is handed to the fit runner, and from the first sample at or
   after t_k + ``nav.fit_apply_delay_s`` the strategies restart from their present estimate with the
   identified current (speed, direction, standard error). Where the fit ran (the app's worker thread, or
   inline in the simulation and the replay) and how long it took change nothing: the data fix the sample.
0. Before all of it, the AHRS sample's heading is corrected by the vehicle's deviation curve
   (``app.nav.heading_cal``), so navigation and control both see the corrected heading. While CURRENT_ID
   the raw samples are binned (compass against gyro); when the circle ends the curve's B..E are fitted
   (``nav.heading_cal``) beside the current, laid over the curve in use (A kept: the circle cannot see it)
   at the sample the current acts and applied from the next; the restart of step 5 starts the strategies
   on the corrected heading. A, from the straight legs, is fitted the same way when the mission stops
   running. The new curve comes out once in ``TickOutput.heading_cal`` for the app to keep.

Events from the ground station, the command line or the app's failsafes (``Arm``, ``StartMission``,
``UploadMission``, ``SetParams``, ``Failsafe``, ...) go through ``apply(event)`` *between* samples: they
take effect at the time of the last sample processed (``t_s``) and act from the next sample on, and the
answer (``EventResult``) comes back at once, so a ground station's command is acknowledged even when the
AHRS is silent. A recorder that logs each event after the sample it followed lets a replay apply it at
the same place.

Pure: no I/O, no asyncio, and no clock decides anything (one is read only to say how long the tick waited
for a fit that was not done at its sample). ``Outcome`` and ``Severity`` copy MAVLink's MAV_RESULT and
MAV_SEVERITY numbers (a test pins them to pymavlink's).
"""

from __future__ import annotations

import contextlib
import math
import time
from array import array
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from dataclasses import replace as dc_replace
from enum import IntEnum
from typing import Any, NamedTuple, Protocol

import numpy as np

from app.config import Config, ConfigError, replace
from app.guidance.current import FlowEstimate, flow_from_estimate
from app.mission import CommandRefusedError, MissionError, MissionOutput, MissionResult, MissionState
from app.nav.base import EST_WIDTH, N_INP, Inp, NavStrategy, RowStrategy, StrategyInit
from app.nav.current_id import CircleFixes, CurrentIdError, CurrentIdResult, identify_fixes
from app.nav.heading_cal import (
    DeviationCurve,
    HeadingCalError,
    TurnAccumulator,
    correct_imu,
    fit_leg_rows,
    fit_turn,
    straight_legs,
    turn_start_s,
)
from app.nav.strategy import make_strategy
from app.pilot import Pilot
from app.placement import PLACEMENT_TOL_S  # re-exported: the rule is declared in app.placement
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, DepthSample, GpsFix, ImuSample, MissionItem, NavEstimate

LEG_COLUMNS = 7  # a straight-leg row: t, heading, u, v, GPS vN, vE, the filtered rate
EST_CHUNK = 256  # estimate rows allocated at a time (a sample's rows stay valid as long as its output is held)
# the input row's columns as plain ints: the step writes them through a memoryview (a numpy item set costs 3x)
_I_T, _I_ROLL, _I_PITCH, _I_HEADING, _I_R_GYRO = int(Inp.T), int(Inp.ROLL), int(Inp.PITCH), int(Inp.HEADING), \
    int(Inp.R_GYRO)
_I_FX, _I_FY, _I_FZ, _I_N_CMD, _I_D_CMD = int(Inp.FX), int(Inp.FY), int(Inp.FZ), int(Inp.N_CMD), int(Inp.D_CMD)
_I_GPS_VALID, _I_GPS_N, _I_GPS_E = int(Inp.GPS_VALID), int(Inp.GPS_N), int(Inp.GPS_E)
_NAN = math.nan


class Outcome(IntEnum):
    """The answer to an event: MAVLink MAV_RESULT's numbers (pinned to pymavlink by a test)."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class Severity(IntEnum):
    """How much a notice matters: MAVLink MAV_SEVERITY's numbers (pinned to pymavlink by a test)."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


class FailsafeAction(IntEnum):
    """What a failsafe does (``FS_GCS_ACTION`` takes these numbers)."""

    CONTINUE = 0  # say so, carry on
    ABORT = 1  # thruster off, planes to rise (mission ABORT)
    SURFACE = 2  # end the mission and come up on the thruster (mission COMPLETE)


# --------------------------------------------------------------------------------------------------
# Events into the vehicle
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Arm:
    source: str = ""


@dataclass(frozen=True, slots=True)
class Disarm:
    source: str = ""


@dataclass(frozen=True, slots=True)
class StartMission:
    """Fly the mission from its first item (the circle manoeuvre first when ``mission.current_id_enable``).
    Only the whole mission is flown: ``first_seq`` other than 0 is refused."""

    first_seq: int = 0
    source: str = ""


@dataclass(frozen=True, slots=True)
class StartCurrentId:
    """The circle manoeuvre on demand (ARMED only); ``then_start``: the mission follows it."""

    then_start: bool = False
    source: str = ""


@dataclass(frozen=True, slots=True)
class Abort:
    reason: str = "abort commanded"
    source: str = ""


@dataclass(frozen=True, slots=True)
class UploadMission:
    """A new mission (validated; refused with its MAV_MISSION_RESULT, the mission held before is kept)."""

    items: tuple[MissionItem, ...]
    source: str = ""


@dataclass(frozen=True, slots=True)
class ClearMission:
    source: str = ""


@dataclass(frozen=True, slots=True)
class SetParams:
    """Config values changed in flight: nested overrides of ``Config`` (validated against the schema)."""

    overrides: Mapping[str, Any]
    source: str = ""


@dataclass(frozen=True, slots=True)
class Failsafe:
    """A failsafe the app's services detected (AHRS, autopilot link, ground-station link)."""

    kind: str  # "ahrs", "autopilot", "gcs", ...
    reason: str
    action: FailsafeAction = FailsafeAction.ABORT
    source: str = "failsafe"


VehicleEvent = Arm | Disarm | StartMission | StartCurrentId | Abort | UploadMission | ClearMission | SetParams \
    | Failsafe


@dataclass(frozen=True, slots=True)
class EventResult:
    outcome: Outcome
    text: str
    mission_result: MissionResult = MissionResult.ACCEPTED  # for UploadMission / ClearMission

    @property
    def accepted(self) -> bool:
        return self.outcome == Outcome.ACCEPTED


@dataclass(frozen=True, slots=True)
class Notice:
    """Something the vehicle says (STATUSTEXT to the ground station, a line in the log)."""

    t_s: float
    severity: Severity
    text: str


# --------------------------------------------------------------------------------------------------
# The step's output
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SteerInput:
    """What the guidance steers on instead of the estimate (the harness's "steer on truth")."""

    nav: Any  # has north_m, east_m, down_m, heading_rad
    u_mps: float = math.nan
    flow: FlowEstimate | None = None  # the water as the guidance may use it (None: the tick's estimate's)


class NavRows(Mapping[str, NavEstimate]):
    """One sample's estimates of every strategy, as the rows the compiled steps wrote (``app.nav.base.Est``);
    each ``NavEstimate`` is built the first time someone asks for it (the publish rates, the recorder, the
    pilot), then kept. A strategy outside the row protocol gives its estimate built (``built``)."""

    __slots__ = ("_builders", "_built", "_index", "_out", "_slot")

    def __init__(self, index: Mapping[str, int], builders: Sequence[Any], out: np.ndarray, slot: int,
                 built: dict[str, NavEstimate] | None = None) -> None:
        self._index, self._builders, self._out, self._slot = index, builders, out, slot
        self._built = built

    def __getitem__(self, name: str) -> NavEstimate:
        b = self._built
        if b is not None:
            est = b.get(name)
            if est is not None:
                return est
        else:
            b = self._built = {}
        j = self._index[name]
        est = b[name] = self._builders[j].estimate_from(self._out[self._slot, j])
        return est

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def __iter__(self) -> Iterator[str]:
        return iter(self._index)

    def __len__(self) -> int:
        return len(self._index)

    def row(self, name: str) -> np.ndarray | None:
        """The raw estimate row of a row strategy (``app.nav.base.Est`` columns), None for the others."""
        j = self._index[name]
        return None if self._builders[j] is None else self._out[self._slot, j]


_NO_NAV = NavRows({}, (), np.empty((0, 0, 0)), 0)


@dataclass(slots=True)
class TickOutput:
    t_s: float
    command: ActuatorCommand
    nav: Mapping[str, NavEstimate]  # this sample's estimate of every strategy (empty before initialisation)
    mission: MissionOutput | None  # None when the command was given from outside
    gps: GpsFix | None  # the fix placed on this sample
    depth_m: float  # the depth reading in use (NaN before the first)
    notices: tuple[Notice, ...] = ()
    current_id: CurrentIdResult | None = None  # the identification acting from this sample (restart)
    heading_cal: DeviationCurve | None = None  # the deviation curve learnt at this sample (applied from the next)


@dataclass
class TickCounters:
    samples: int = 0
    gps_placed: int = 0
    gps_superseded: int = 0  # several fixes on one sample: the older ones
    gps_late: int = 0  # arrived after their sample had been processed
    gps_invalid: int = 0  # no fix (quality 0) or not finite
    depth_placed: int = 0
    events: int = 0
    events_refused: int = 0


class FitHandle(Protocol):
    """A fit handed to a runner (``concurrent.futures.Future`` is one)."""

    def done(self) -> bool: ...

    def result(self) -> Any: ...  # the fit's value, or its exception raised again


class FitRunner(Protocol):
    """Where the manoeuvres' fits run, off the sample path (``concurrent.futures.Executor`` is one: the app's
    worker thread)."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> FitHandle: ...


@dataclass(frozen=True, slots=True)
class _Done:
    value: Any = None
    error: Exception | None = None

    def done(self) -> bool:
        return True

    def result(self) -> Any:
        if self.error is not None:
            raise self.error
        return self.value


class InlineFits:
    """The fit runner of the simulation, the replay and the tests: each fit at once, on the tick's thread. Its
    result still acts at the sample the data fix, as the app's worker's does: the same estimate either way."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> FitHandle:
        try:
            return _Done(fn(*args, **kwargs))
        except Exception as e:  # the fit's refusal (or a fault), raised again where its result is taken
            return _Done(error=e)


@dataclass(slots=True)
class _PendingFits:
    """A manoeuvre's fits, handed to the runner at its end, and the time from which their results act."""

    due_t_s: float
    what: str  # "circle" or "straight legs", for the notice of a wait
    current: FitHandle | None = None  # identify_fixes
    turn: FitHandle | None = None  # fit_turn
    legs: FitHandle | None = None  # fit_leg_rows
    legs_base: DeviationCurve | None = None  # the curve the legs were flown on
    legs_known_current: bool = False  # the legs' fit took the circle's current as known (one heading)


class _NavPoint(NamedTuple):
    """What the guidance steers on this sample (a named tuple: built every sample, cheaper than a dataclass)."""

    north_m: float
    east_m: float
    down_m: float
    heading_rad: float


# the states the step compares with, as module constants (an enum member's lookup costs an attribute access)
_RUNNING, _CURRENT_ID, _ARMED = MissionState.RUNNING, MissionState.CURRENT_ID, MissionState.ARMED


def _neutral(t_s: float) -> ActuatorCommand:
    return ActuatorCommand(t_s=t_s, thruster_rpm=0.0, rudder_rad=0.0, stern_plane_rad=0.0, thruster_on=False)


class VehicleTick:
    """One vehicle's per-sample step (module docstring).

    ``strategies``: names for ``app.nav.strategy.make_strategy``, built at initialisation; or ``estimators``,
    already built (the harness's own). ``steer_on``: the strategy whose estimate the guidance steers on.
    ``init``: the navigation start (else the first fix); ``noise``: an EM calibration for the MA-INS
    (``app.nav.calibration_data.FilterNoise``). ``pilot``: False for a tick without mission and autopilot
    (every step then needs an external command); a ``Pilot`` to use one built elsewhere. ``fits``: where the
    manoeuvres' fits run (the app passes a worker thread; default ``InlineFits``).
    """

    def __init__(self, cfg: Config, *, strategies: Sequence[str] = ("mains",), steer_on: str | None = None,
                 init: StrategyInit | None = None, noise: Any = None, pilot: Pilot | bool = True,
                 estimators: Mapping[str, NavStrategy] | None = None, origin: Origin | None = None,
                 heading_cal: DeviationCurve | None = None, fits: FitRunner | None = None) -> None:
        self.cfg = cfg
        self.fits: FitRunner = fits if fits is not None else InlineFits()
        self._pending: list[_PendingFits] = []  # fits handed to the runner, in the order they act
        # the vehicle's AHRS deviation curve in use (a calibration file, or learnt in a circle); none: raw
        self.heading_curve = heading_cal if heading_cal is not None else DeviationCurve()
        self._turn: TurnAccumulator | None = None  # the raw samples of the circle flying now
        self._turn_start_s = math.nan
        # per fix while RUNNING: t, heading, u, v, GPS vN, vE, r est, flat in doubles (56 bytes a fix where a
        # tuple of floats took ~300: a long mission's soak reads the list's growth in the app's RSS)
        self._legs = array("d")
        self._legs_state_was_running = False
        # the transit before the dive (mission.transit_s): when RUNNING began, and whether its A was asked for
        self._running_since_s = math.nan
        self._transit_done = False
        # every A applied: (the sample it was learnt at, acting from the next; A rad, its std error rad, what it
        # was learnt from), for the logs
        self.offsets_learnt: list[tuple[float, float, float, str]] = []
        gps = cfg.sensors.gps
        self.origin = origin or Origin(gps.origin_lat_deg, gps.origin_lon_deg)
        self.pilot: Pilot | None = pilot if isinstance(pilot, Pilot) else (Pilot(cfg) if pilot else None)
        self.names: tuple[str, ...] = tuple(estimators) if estimators is not None else tuple(strategies)
        self.steer_on = steer_on if steer_on is not None else (self.names[0] if self.names else None)
        if self.steer_on is not None and self.steer_on not in self.names:
            raise ValueError(f"steer_on {self.steer_on!r} is not one of the strategies {list(self.names)}")
        self.noise = noise
        self.estimators: dict[str, NavStrategy] = dict(estimators) if estimators is not None else {}
        # navigation on arrays: one input row per sample (written through a memoryview), each strategy's
        # estimate a row of ``_est[slot]`` (``bind_rows``: a caller's array instead of the chunks)
        self._row = np.zeros(N_INP)
        self._row_mv = memoryview(self._row)
        self._est = np.empty((0, len(self.names), EST_WIDTH))
        self._slot = -1
        self._index: dict[str, int] = {}
        self._builders: list[Any] = []  # per strategy: itself when it takes rows, else None
        self._row_steps: list[tuple[int, Any]] = []  # (j, step_row) of the row strategies
        self._obj_steps: list[tuple[str, NavStrategy]] = []  # the others (a harness's own estimator)
        self._planned: object = None  # the estimators the lists above were made for
        self.init: StrategyInit | None = init
        # the current is known well enough for guidance: identified (and applied), or given at the start
        self._current_identified = init is not None and init.current_dir_rad is not None
        # the estimate (and its identification flag) whose flow the last samples did not build, nothing reading it
        self._flow_skipped: tuple[NavEstimate, bool] | None = None
        if estimators is None and init is not None:
            self._build(init)
        self.t_s = math.nan  # time of the last sample processed: the vehicle's "now"
        self.last_imu: ImuSample | None = None
        self.last_nav: Mapping[str, NavEstimate] = {}
        self.last_gps: GpsFix | None = None  # the last valid fix placed
        self.depth_m = math.nan
        self.last_command: ActuatorCommand | None = None
        self.last_mission: MissionOutput | None = None
        self.home: tuple[float, float] | None = None  # launch point (north, east): where the mission started
        self.current_id: CurrentIdResult | None = None
        self.circle = CircleFixes(cfg.nav.current_id)
        self.counters = TickCounters()
        self._gps_queue: list[GpsFix] = []
        self._depth_queue: list[DepthSample] = []
        self._notices: list[Notice] = []
        # a replay without a pilot: the mission state the logged run was in (``replay_transition``)
        self.replayed_state: MissionState | None = None

    @property
    def heading_curve(self) -> DeviationCurve:
        """The AHRS deviation curve in use (its ``any`` kept: the step asks it every sample)."""
        return self._heading_curve

    @heading_curve.setter
    def heading_curve(self, curve: DeviationCurve) -> None:
        self._heading_curve = curve
        self._correct_heading = curve.any

    def nav_clock(self) -> float:
        """The navigation timeline's now: ``t_s``, NaN before the first sample. The app's one clock: the
        composition root hands it at construction to whoever stamps what arrives (the GPS and autopilot
        drivers, the recorder); in the SITL's lockstep it is the simulated time of the samples."""
        return self.t_s

    # ---------------------------------------------------------------- navigation start

    @property
    def initialised(self) -> bool:
        """Navigation has a start (given, or the first fix); a tick without strategies needs none."""
        return bool(self.estimators) or self.init is not None or not self.names

    def _build(self, init: StrategyInit) -> None:
        # the strategies get the AHRS heading as this tick corrects it: with the curve in use or without it
        init = dc_replace(init, heading_calibrated=self._heading_curve.corrects_turns)
        self.init = init
        if init.current_dir_rad is not None:  # an identified current applied, or a known one given
            self._current_identified = True
        out: dict[str, NavStrategy] = {}
        for name in self.names:
            if name == "mains" and self.noise is not None:
                # the MA-INS's compiled module loads when a filter is built (app.nav.strategy does the same)
                from app.nav.calibration_data import calibrated_strategy

                out[name] = calibrated_strategy(self.cfg, self.origin, init, self.noise, name=name)
            else:
                out[name] = make_strategy(name, self.cfg, self.origin, init)
        self.estimators = out
        self._plan()

    def refresh_steps(self) -> None:
        """Take the strategies' step methods again: a wrapper replaced them on the instances (the bench's step
        timing, ``app.services.step_times``), and the tick holds the bound methods it took."""
        self._plan()

    def _plan(self) -> None:
        """Which strategies step on the shared input row (``RowStrategy`` on this tick's origin: the fix in the
        row is in its NED), which on the messages."""
        self._planned = self.estimators
        self._index = {name: j for j, name in enumerate(self.estimators)}
        self._builders, self._row_steps, self._obj_steps = [], [], []
        for j, (name, est) in enumerate(self.estimators.items()):
            if isinstance(est, RowStrategy) and getattr(est, "origin", None) == self.origin:
                self._builders.append(est)
                self._row_steps.append((j, est.step_row))
            else:
                self._builders.append(None)
                self._obj_steps.append((name, est))

    def bind_rows(self, out: np.ndarray) -> None:
        """Write every strategy's estimate of sample ``k`` (the ``k``-th ``step`` from now) into ``out[k]``
        (``(samples, strategies, width)``, width ``app.nav.base.EST_SMALL`` for the estimate without its
        covariance): a replay keeps its rows without copying them. Rows of samples before navigation started
        are left as they are."""
        if out.ndim != 3 or out.shape[1] != len(self.names):
            raise ValueError(f"rows must be (samples, {len(self.names)}, width), got {out.shape}")
        self._est, self._slot = out, -1

    def warm_up(self) -> None:
        """Build the strategies once and step them on a still sample, then forget them: the compiled kernels
        load and the models are built before the first real sample (at the first fix this took 0.4 s, during
        which 40 samples waited and their overrides with them)."""
        if self.estimators or not self.names:
            return
        saved = self.init
        self._build(StrategyInit())
        still = ImuSample(t_s=0.0, quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0, heading_rad=0.0,
                          gyro_frd_radps=(0.0, 0.0, 0.0), accel_frd_mps2=(0.0, 0.0, -9.81))
        cmd = _neutral(0.0)
        for k in range(3):
            for est in self.estimators.values():
                est.step(dc_replace(still, t_s=0.01 * k), cmd, None)
        self.estimators = {}
        self.init = saved
        self._plan()

    def _restart_with_current(self, t_s: float, res: CurrentIdResult, heading_rad: float | None = None) -> None:
        """The strategies start again from the steering estimate with the identified current (``heading_rad``:
        the heading to start from instead of the estimate's, when the deviation curve changed)."""
        est = self.last_nav.get(self.steer_on) if self.steer_on else None
        base = self.init or StrategyInit()
        if est is None:
            return
        cmd = self.last_command
        init = StrategyInit(t_s=t_s, north_m=est.north_m, east_m=est.east_m,
                            heading_rad=est.heading_rad if heading_rad is None else heading_rad,
                            u_mps=est.u_mps if math.isfinite(est.u_mps) else base.u_mps,
                            v_mps=est.v_mps if math.isfinite(est.v_mps) else 0.0,
                            r_radps=est.r_radps if math.isfinite(est.r_radps) else 0.0,
                            rpm=(cmd.thruster_rpm if cmd is not None and cmd.thruster_on else 0.0),
                            rudder_rad=cmd.rudder_rad if cmd is not None else 0.0,
                            current_speed_mps=res.V_c_mps, current_dir_rad=math.radians(res.beta_c_deg),
                            current_speed_std_mps=max(res.V_c_se_mps, 1e-3))
        self._build(init)

    def replay_transition(self, t_s: float, to_state: MissionState) -> None:
        """A replay without a pilot (external commands) tells the tick the logged run's mission transitions,
        each before the first sample at or after its ``t_s``: entering CURRENT_ID starts collecting the circle
        manoeuvre's fixes at ``t_s`` as the event did onboard, and leaving it identifies the current and
        restarts the strategies at the same sample as onboard."""
        if to_state == MissionState.CURRENT_ID and self.replayed_state != MissionState.CURRENT_ID:
            self.circle.start(t_s)
        self.replayed_state = to_state

    # ---------------------------------------------------------------- events

    def notice(self, severity: Severity, text: str) -> None:
        self._notices.append(Notice(self.t_s if math.isfinite(self.t_s) else 0.0, severity, text))

    def take_notices(self) -> tuple[Notice, ...]:
        """The notices not yet handed out (those an event produced between samples: the next step's output
        would carry them otherwise)."""
        out = tuple(self._notices)
        self._notices.clear()
        return out

    @property
    def state(self) -> MissionState:
        return self.pilot.mission.state if self.pilot is not None else MissionState.IDLE

    @property
    def armed(self) -> bool:
        return self.state != MissionState.IDLE

    def apply(self, event: VehicleEvent, t_s: float | None = None) -> EventResult:
        """Apply one event now (at ``t_s``, default the last sample's time); the answer at once."""
        t = t_s if t_s is not None else (self.t_s if math.isfinite(self.t_s) else 0.0)
        self.counters.events += 1
        res = self._apply(event, t)
        if not res.accepted:
            self.counters.events_refused += 1
        return res

    def _apply(self, ev: VehicleEvent, t: float) -> EventResult:
        ok = Outcome.ACCEPTED
        src = f" ({ev.source})" if ev.source else ""
        if isinstance(ev, SetParams):
            try:
                cfg = replace(self.cfg, dict(ev.overrides))
            except ConfigError as e:
                return EventResult(Outcome.DENIED, f"parameters refused: {e}")
            self.cfg = cfg
            if self.pilot is not None:
                self.pilot.configure(cfg)
            self.circle.cfg = cfg.nav.current_id
            return EventResult(ok, "parameters set")
        if self.pilot is None:
            return EventResult(Outcome.UNSUPPORTED, "this vehicle tick has no mission (external commands)")
        m = self.pilot.mission
        try:
            if isinstance(ev, Arm):
                if m.state in (MissionState.ARMED, MissionState.CURRENT_ID, MissionState.RUNNING):
                    return EventResult(ok, f"already armed ({m.state.name})")
                m.arm(t, f"armed{src}")
                return EventResult(ok, "armed")
            if isinstance(ev, Disarm):
                if m.state == MissionState.IDLE:
                    return EventResult(ok, "already disarmed")
                if m.state in (MissionState.RUNNING, MissionState.CURRENT_ID):
                    return EventResult(Outcome.DENIED, f"disarm refused while {m.state.name}: abort first")
                m.disarm(t, f"disarmed{src}")
                return EventResult(ok, "disarmed")
            if isinstance(ev, StartMission):
                if ev.first_seq != 0:
                    return EventResult(Outcome.DENIED, f"mission start at item {ev.first_seq} refused: "
                                       "only the whole mission is flown (first = 0)")
                if m.state in (MissionState.RUNNING, MissionState.CURRENT_ID):
                    return EventResult(ok, f"mission already {m.state.name}")
                if not self.initialised:
                    return EventResult(Outcome.TEMPORARILY_REJECTED,
                                       "mission start refused: navigation not initialised (no GPS fix yet)")
                if self.cfg.mission.current_id_enable:
                    m.start_current_id(t, then_start=True, reason=f"mission start{src}: circle manoeuvre first")
                    self.circle.start(t)
                else:
                    m.start(t, f"mission start{src}")
                return EventResult(ok, "mission started")
            if isinstance(ev, StartCurrentId):
                if m.state == MissionState.CURRENT_ID:
                    return EventResult(ok, "circle manoeuvre already flying")
                if not self.initialised:
                    return EventResult(Outcome.TEMPORARILY_REJECTED,
                                       "circle manoeuvre refused: navigation not initialised (no GPS fix yet)")
                m.start_current_id(t, then_start=ev.then_start, reason=f"current identification{src}")
                self.circle.start(t)
                return EventResult(ok, "circle manoeuvre started")
            if isinstance(ev, Abort):
                tr = m.abort(t, f"{ev.reason}{src}")
                return EventResult(ok, "aborted" if tr is not None else "already aborted")
            if isinstance(ev, Failsafe):
                return self._failsafe(ev, t)
            if isinstance(ev, UploadMission):
                self._refresh_flow(m)
                warnings = m.load(ev.items, t, home_ne=self.home)  # the leg from launch too, once known
                for w in warnings:
                    self.notice(Severity.WARNING, f"mission: {w}")
                return EventResult(ok, f"mission of {len(ev.items)} items accepted"
                                   + (f" ({len(warnings)} warnings)" if warnings else ""))
            if isinstance(ev, ClearMission):
                m.clear()
                return EventResult(ok, "mission cleared")
        except MissionError as e:
            return EventResult(Outcome.DENIED, str(e), mission_result=e.code)
        except CommandRefusedError as e:
            return EventResult(Outcome.DENIED, str(e))
        return EventResult(Outcome.UNSUPPORTED, f"unknown event {type(ev).__name__}")

    def _failsafe(self, ev: Failsafe, t: float) -> EventResult:
        assert self.pilot is not None
        m = self.pilot.mission
        text = f"failsafe {ev.kind}: {ev.reason}"
        if m.state == MissionState.IDLE:  # disarmed: nothing moves, nothing to abort or surface from
            self.notice(Severity.WARNING, text + " (disarmed: nothing to do)")
            return EventResult(Outcome.ACCEPTED, text)
        if ev.action == FailsafeAction.ABORT:
            m.abort(t, text)
        elif ev.action == FailsafeAction.SURFACE:
            if m.surface(t, text) is None:
                self.notice(Severity.WARNING, text + " (nothing to surface from)")
        else:
            self.notice(Severity.WARNING, text + " (carrying on)")
        return EventResult(Outcome.ACCEPTED, text)

    # ---------------------------------------------------------------- the step

    def _place(self, t: float, gps: Sequence[GpsFix], depth: Sequence[DepthSample]) -> GpsFix | None:
        if not (gps or depth or self._gps_queue or self._depth_queue):
            return None  # most samples: nothing arrived and nothing waits
        c = self.counters
        if gps:
            self._gps_queue.extend(gps)
        due: GpsFix | None = None
        if self._gps_queue:
            keep = []
            for f in self._gps_queue:
                if f.t_s <= t + PLACEMENT_TOL_S:
                    if not f.valid:
                        c.gps_invalid += 1
                        continue
                    # stamped before the last sample processed: it could have gone with an earlier one (the
                    # drivers stamp an arrival with the last sample's time: that is on time)
                    if math.isfinite(self.t_s) and f.t_s < self.t_s - PLACEMENT_TOL_S:
                        c.gps_late += 1
                    if due is not None:
                        c.gps_superseded += 1
                        if f.t_s < due.t_s:
                            continue
                    due = f
                else:
                    keep.append(f)
            self._gps_queue = keep
        if depth:
            self._depth_queue.extend(depth)
        if self._depth_queue:
            keep_d = []
            for d in self._depth_queue:
                if d.t_s <= t + PLACEMENT_TOL_S:
                    if math.isfinite(d.depth_m):
                        self.depth_m = d.depth_m
                        c.depth_placed += 1
                else:
                    keep_d.append(d)
            self._depth_queue = keep_d
        if due is not None:
            c.gps_placed += 1
        return due

    def step(self, imu: ImuSample, gps: Sequence[GpsFix] = (), depth: Sequence[DepthSample] = (), *,
             command: ActuatorCommand | None = None, steer: SteerInput | None = None) -> TickOutput:
        """One AHRS sample (module docstring). ``command``: an external command instead of the pilot's;
        ``steer``: what the guidance steers on instead of the steering strategy's estimate."""
        t = imu.t_s
        self.counters.samples += 1
        raw = imu
        if self._correct_heading:
            imu = correct_imu(imu, self._heading_curve)
        if self.circle.active and self.cfg.nav.heading_cal.learn:
            if self._turn is None or self._turn_start_s != self.circle.t_start_s:  # a circle (re)started
                begin = turn_start_s(self.circle.t_start_s, self.cfg.nav.current_id.settle_s)
                self._turn, self._turn_start_s = TurnAccumulator(t_begin_s=begin), self.circle.t_start_s
            self._turn.add(raw)
        fix = None
        if gps or depth or self._gps_queue or self._depth_queue:  # most samples: nothing arrived, nothing waits
            fix = self._place(t, gps, depth)
            if fix is not None:
                self.last_gps = fix
        if not self.estimators and self.names and fix is not None:
            n, e = self.origin.to_ned(fix.lat_deg, fix.lon_deg)
            self._build(StrategyInit(t_s=t, north_m=n, east_m=e, heading_rad=imu.heading_rad))
            self.notice(Severity.INFO, f"navigation initialised at the GPS fix {fix.lat_deg:.6f}, {fix.lon_deg:.6f}")

        mission_out: MissionOutput | None = None
        if command is None:
            if self.pilot is None:
                raise ValueError("a tick without a pilot needs an external command at every step")
            nav, u = self._steering(imu, steer)
            if steer is not None:
                flow = steer.flow
                self._flow_skipped = None
            elif (g := self.pilot.mission.gcfg).current_feedforward or g.fillet_turns:
                # the guidance uses the current (feed-forward, fillets): this estimate's flow
                flow = flow_from_estimate(est, identified=self._current_identified) if (
                    est := self.estimate) is not None else None
                self._flow_skipped = None
            else:  # nothing reads it this sample: kept to build if a mission is loaded (_refresh_flow)
                flow = None
                if (est := self.estimate) is not None:
                    self._flow_skipped = (est, self._current_identified)
            was = self.pilot.mission.state
            po = self.pilot.step(t, imu, self.depth_m if math.isfinite(self.depth_m) else 0.0, nav, u, flow)
            mission_out, command = po.mission, po.command
            if was != _RUNNING and mission_out.state == _RUNNING and self.home is None:
                self.home = (nav.north_m, nav.east_m)
        self.last_command = command
        self.last_mission = mission_out

        estimates = self._navigate(imu, command, fix)

        if self.circle.active and fix is not None:
            n, e = self.origin.to_ned(fix.lat_deg, fix.lon_deg)
            self.circle.add(fix.t_s, n, e)
        state = mission_out.state if mission_out is not None else self.replayed_state
        if self.circle.active and state is not None and state != _CURRENT_ID:
            pending = _PendingFits(due_t_s=t + self.cfg.nav.fit_apply_delay_s, what="circle")
            pending.current = self._identify(t, state)
            if state in (_RUNNING, _ARMED):  # flown to its end, not cut short
                pending.turn = self._learn_heading()
            if pending.current is not None or pending.turn is not None:
                self._pending.append(pending)
            self._turn = None
        hc = self.cfg.nav.heading_cal
        if hc.learn_offset and fix is not None and state == _RUNNING and self.steer_on in estimates:
            # a fix at the surface while the mission runs: a row for A (straight legs, GPS velocity)
            est = estimates[self.steer_on]
            # under way only: stopped, the speed through the water says nothing of the heading (the full stop)
            if math.isfinite(fix.speed_mps) and math.isfinite(fix.course_deg) and est.u_mps > 0.5 * self.cfg.nav.u0_mps:
                c = math.radians(fix.course_deg)
                self._legs.extend((t, imu.heading_rad, est.u_mps, est.v_mps, fix.speed_mps * math.cos(c),
                                   fix.speed_mps * math.sin(c), est.r_radps))  # the filtered rate: a raw
                # gyro sample has 0.3 deg/s of noise at 100 Hz, the straight-leg threshold's size
        running = state == _RUNNING
        if running and not self._legs_state_was_running:
            self._running_since_s, self._transit_done = t, False
        mc = self.cfg.mission
        if running and mc.transit_s > 0.0 and not self._transit_done and (
                t >= self._running_since_s + mc.transit_max_s or (fix is not None and self._transit_flown(hc))):
            # the transit's end, the dive next: A from its one heading against the circle's current, applied now
            self._transit_done = True
            if self.pilot is not None:
                self.pilot.mission.release_transit()
            if hc.learn_offset:
                if self._legs:
                    self._learn_offset(t, self.heading_curve, current=self.current_id, what="the transit leg")
                else:
                    self.notice(Severity.WARNING, "heading offset A not learnt at the transit's end: no GPS fix "
                                "under way on it")
                self._legs = array("d")
        if self._legs and state is not None and not running and self._legs_state_was_running:
            self._learn_offset(t, self.heading_curve)
            self._legs = array("d")
        self._legs_state_was_running = running
        identified: CurrentIdResult | None = None
        learnt: DeviationCurve | None = None
        if self._pending and t >= self._pending[0].due_t_s - PLACEMENT_TOL_S:
            identified, learnt = self._take_fits(t)
        self.t_s = t
        self.last_imu = imu
        self.last_nav = estimates
        if learnt is not None:
            if identified is None and self.estimators:
                # no restart: the strategies carry on with the AHRS heading moved by the change of A (a
                # straight-leg fit), their heading error states relabelled with it (shift_heading_reference)
                delta = learnt.coeffs_rad[0] - self._heading_curve.coeffs_rad[0]
                if delta != 0.0:
                    for est in self.estimators.values():
                        shift = getattr(est, "shift_heading_reference", None)
                        if shift is not None:
                            shift(delta)
            self.heading_curve = learnt
        if identified is not None:
            self._restart_with_current(t, identified, heading_rad=self.heading_curve.true_heading_rad(raw.heading_rad)
                                       if learnt is not None else None)
        notices: tuple[Notice, ...] = ()
        if self._notices:
            notices = tuple(self._notices)
            self._notices.clear()
        # positional: this runs 100 times a second, and keywords cost a third of the construction
        return TickOutput(t, command, estimates, mission_out, fix, self.depth_m, notices, identified, learnt)

    def _navigate(self, imu: ImuSample, command: ActuatorCommand, fix: GpsFix | None) -> Mapping[str, NavEstimate]:
        """Step 4: the input row written once, one compiled call per row strategy into this sample's estimate
        rows; the others on the messages."""
        self._slot = slot = self._slot + 1
        out = self._est
        if slot >= out.shape[0]:  # a new chunk: the old one stays as long as an output refers to it
            out = self._est = np.empty((EST_CHUNK, out.shape[1], out.shape[2]))
            self._slot = slot = 0
        if not self.estimators:
            return _NO_NAV
        if self.estimators is not self._planned:  # replaced from outside
            self._plan()
        r = self._row_mv
        r[_I_T] = imu.t_s
        r[_I_ROLL] = imu.roll_rad
        r[_I_PITCH] = imu.pitch_rad
        r[_I_HEADING] = imu.heading_rad
        r[_I_R_GYRO] = imu.gyro_frd_radps[2]
        a = imu.accel_frd_mps2
        r[_I_FX] = a[0]
        r[_I_FY] = a[1]
        r[_I_FZ] = a[2]
        r[_I_N_CMD] = command.thruster_rpm if command.thruster_on else 0.0
        r[_I_D_CMD] = command.rudder_rad
        if fix is not None and fix.fix_quality > 0:
            r[_I_GPS_VALID] = 1.0
            r[_I_GPS_N], r[_I_GPS_E] = self.origin.to_ned(fix.lat_deg, fix.lon_deg)
        else:
            r[_I_GPS_VALID] = 0.0
            r[_I_GPS_N] = _NAN
            r[_I_GPS_E] = _NAN
        row = self._row
        for j, step_row in self._row_steps:
            step_row(row, out, slot, j)
        built = None
        if self._obj_steps:
            built = {name: est.step(imu, command, fix) for name, est in self._obj_steps}
        return NavRows(self._index, self._builders, out, slot, built)

    def _take_fits(self, t: float) -> tuple[CurrentIdResult | None, DeviationCurve | None]:
        """The results of the fits due at this sample (``t``), each said: the identified current and the deviation
        curve to apply (None each when there is none). A fit not done yet is waited for here, the one long tick
        left, and the wait is said (``nav.fit_apply_delay_s`` too short for this computer)."""
        due = [p for p in self._pending if t >= p.due_t_s - PLACEMENT_TOL_S]
        self._pending = [p for p in self._pending if t < p.due_t_s - PLACEMENT_TOL_S]
        identified: CurrentIdResult | None = None
        learnt: DeviationCurve | None = None
        for p in due:
            handles = [h for h in (p.current, p.turn, p.legs) if h is not None]
            if not all(h.done() for h in handles):
                w0 = time.perf_counter()
                for h in handles:
                    with contextlib.suppress(Exception):  # a refusal is taken and said below
                        h.result()
                self.notice(Severity.WARNING, f"the {p.what} fits were not done at their sample: the tick waited "
                            f"{1e3 * (time.perf_counter() - w0):.0f} ms for them (nav.fit_apply_delay_s "
                            f"{self.cfg.nav.fit_apply_delay_s:g} s is too short for this computer)")
            if p.current is not None:
                identified = self._identified(p.current) or identified
            if p.turn is not None:
                learnt = self._learnt_heading(p.turn, learnt or self.heading_curve) or learnt
            if p.legs is not None and p.legs_base is not None:
                learnt = self._learnt_offset(t, p.legs, p.legs_base, learnt or self.heading_curve, p.what,
                                             p.legs_known_current) or learnt
        return identified, learnt

    def _transit_flown(self, hc: Any) -> bool:
        """The GPS rows kept since the mission started hold ``mission.transit_s`` of straight leg, as the fit of A
        finds its legs (``straight_legs``: the turn out of the circle and each leg's settling not counted)."""
        if len(self._legs) < 2 * LEG_COLUMNS:
            return False
        # a copy, not a view: a view exports the buffer the next fix's row resizes, and anything that keeps this
        # frame a moment (a sampling profiler: Dask's workers run one) keeps the export, and the tick's extend
        # raises BufferError (seen in a campaign: two S5 runs of 32 died so); 1 Hz of a few thousand floats
        rows = np.array(self._legs, dtype=float).reshape(-1, LEG_COLUMNS)
        t, r = rows[:, 0], rows[:, 6]
        legs = straight_legs(t, r, max_rate_radps=math.radians(hc.leg_max_rate_degps), min_leg_s=hc.leg_min_s)
        return sum(float(t[b - 1] - t[a]) for a, b in legs) >= self.cfg.mission.transit_s

    def _learn_offset(self, t: float, base: DeviationCurve, *, current: CurrentIdResult | None = None,
                      what: str = "straight legs") -> None:
        """A from the straight legs the mission just flew at the surface (the GPS velocity against the heading,
        corrected for B..E by ``base``, the curve in use): handed to the fit runner, acting from
        ``nav.fit_apply_delay_s`` on (``_learnt_offset``); said when the legs cannot give it. ``current``: the
        circle's identified current, taken as known with its standard errors (``fit_legs``: one heading is
        then enough, the transit before a dive)."""
        hc = self.cfg.nav.heading_cal
        if not all(base.identified[1:]):  # B..E uncorrected would read as A on each leg's heading
            self.notice(Severity.INFO, f"heading offset A not learnt from {what}: the deviation's B..E are not "
                        "calibrated yet (the circle manoeuvre learns them)")
            return
        rows = np.array(self._legs, dtype=float)  # a copy: the worker's, the tick's buffer starts again
        known: dict[str, Any] = {}
        if current is not None:
            b, v = math.radians(current.beta_c_deg), current.V_c_mps
            jac = np.array([[math.cos(b), -v * math.sin(b)], [math.sin(b), v * math.cos(b)]])
            cov = jac @ np.diag([current.V_c_se_mps ** 2, math.radians(current.beta_c_se_deg) ** 2]) @ jac.T
            # and its wander since the circle's centres (their reference time) to the leg's middle, as the filters
            # model the current: a random walk of nav.noise.q_vc_mps_rthz per component (the error states carry
            # the current across beta_c as the speed along it)
            lag_s = max(0.0, t - 0.5 * self.cfg.mission.transit_s - current.t_ref_s)
            cov = cov + (self.cfg.nav.noise.q_vc_mps_rthz ** 2 * lag_s) * np.eye(2)
            known = {"current_ne_mps": (v * math.cos(b), v * math.sin(b)), "current_cov_m2ps2": cov}
        handle = self.fits.submit(fit_leg_rows, rows, LEG_COLUMNS, max_rate_radps=math.radians(hc.leg_max_rate_degps),
                                  min_leg_s=hc.leg_min_s, **known)
        self._pending.append(_PendingFits(due_t_s=t + self.cfg.nav.fit_apply_delay_s, what=what,
                                          legs=handle, legs_base=base, legs_known_current=bool(known)))

    def _learnt_offset(self, t: float, handle: FitHandle, base: DeviationCurve, curve: DeviationCurve,
                       what: str = "straight legs", one_heading: bool = False) -> DeviationCurve | None:
        """The straight legs' A, added to ``base``'s (the legs saw the heading as corrected then), laid over
        ``curve`` at sample ``t``; None, said, when the fit failed or is not good enough (``max_se_deg``).
        ``one_heading`` (the transit, the current given): the fit combined with A's prior
        (``offset_prior_std_deg``) instead of the threshold, so a poorly known current corrects less."""
        hc = self.cfg.nav.heading_cal
        try:
            fit, n_legs = handle.result()
        except HeadingCalError as e:
            self.notice(Severity.INFO, f"heading offset A not learnt from {what}: {e}")
            return None
        a, se = fit.curve.coeffs_rad[0], fit.curve.se_rad[0]
        shrunk = ""
        if one_heading:
            # one heading: A and the current across it are told apart only by the circle's current, whose error
            # reads as A (0.30 deg per 0.01 m/s at 1.9 m/s); the fit is combined with A's prior, always applied
            prior = math.radians(hc.offset_prior_std_deg)
            k = prior * prior / (prior * prior + se * se)
            shrunk = (f" (the leg's fit {math.degrees(a):+.2f} +- {math.degrees(se):.2f} deg with the prior "
                      f"{hc.offset_prior_std_deg:g} deg)")
            a, se = k * a, math.sqrt(k) * se
        elif not se <= math.radians(hc.max_se_deg):
            self.notice(Severity.WARNING, f"heading offset A not applied: {math.degrees(a):+.2f} deg with std error "
                        f"{math.degrees(se):.2f} deg above nav.heading_cal.max_se_deg {hc.max_se_deg:g}")
            return None
        total = DeviationCurve(coeffs_rad=(base.coeffs_rad[0] + a, 0.0, 0.0, 0.0, 0.0),
                               se_rad=(se, *fit.curve.se_rad[1:]), identified=fit.curve.identified,
                               sources=fit.curve.sources,
                               residual_rms_rad=base.residual_rms_rad, n_samples=fit.n_fixes)
        self.notice(Severity.INFO, f"heading offset A learnt from {what} ({n_legs} straight, headings "
                    f"{', '.join(f'{h:.0f}' for h in fit.headings_deg)} deg): {math.degrees(total.coeffs_rad[0]):+.2f}"
                    f" +- {math.degrees(se):.2f} deg (current {fit.current_north_mps:+.3f}, "
                    f"{fit.current_east_mps:+.3f} m/s N, E){shrunk}, corrected from now on")
        self.offsets_learnt.append((t, total.coeffs_rad[0], se, what))
        return curve.merged(total)

    def _learn_heading(self) -> FitHandle | None:
        """B..E from the circle just flown (compass against gyro), handed to the fit runner (``_learnt_heading``
        takes the result); None when not learning."""
        hc = self.cfg.nav.heading_cal
        if not hc.learn or self._turn is None:
            return None
        t, pm, pg = self._turn.arrays()
        return self.fits.submit(fit_turn, t, pm, pg, slow_knot_s=hc.slow_knot_s, hac_lag_bins=hc.hac_lag_bins,
                                min_turns=hc.min_turns)

    def _learnt_heading(self, handle: FitHandle, curve: DeviationCurve) -> DeviationCurve | None:
        """The circle's B..E laid over ``curve``; None, said, when the circle could not give them to
        ``nav.heading_cal.max_se_deg``."""
        hc = self.cfg.nav.heading_cal
        try:
            fit = handle.result()
        except HeadingCalError as e:
            self.notice(Severity.WARNING, f"heading deviation not learnt: {e}")
            return None
        c, se = fit.curve.coeffs_rad, fit.curve.se_rad
        worst = max(se[1:])
        text = ", ".join(f"{n} {math.degrees(c[i]):+.2f}" for i, n in enumerate("ABCDE") if i > 0)
        if not worst <= math.radians(hc.max_se_deg):
            self.notice(Severity.WARNING, f"heading deviation not applied: std error {math.degrees(worst):.2f} deg "
                        f"above nav.heading_cal.max_se_deg {hc.max_se_deg:g} ({text} deg)")
            return None
        self.notice(Severity.INFO, f"heading deviation learnt from {fit.turns:.1f} turns: {text} deg "
                    f"(+-{math.degrees(worst):.2f}), RMS {math.degrees(fit.curve.rms_rad):.2f} deg")
        return curve.merged(fit.curve)

    def _identify(self, t: float, state: MissionState) -> FitHandle | None:
        """The circle's fixes handed to the fit runner (``_identified`` takes the result); None, said, when the
        manoeuvre was cut short."""
        if state not in (MissionState.RUNNING, MissionState.ARMED):
            self.circle.t_start_s = math.nan  # the manoeuvre was cut short (abort, disarm): nothing to fit
            self.notice(Severity.WARNING, f"circle manoeuvre cut short ({state.name}): current not identified")
            return None
        return self.fits.submit(identify_fixes, *self.circle.take(), self.circle.cfg)

    def _identified(self, handle: FitHandle) -> CurrentIdResult | None:
        try:
            res = handle.result()
        except CurrentIdError as e:
            self.notice(Severity.WARNING, f"current not identified: {e}; navigation keeps "
                        f"{self.cfg.nav.current_speed0_mps:g} m/s to {self.cfg.nav.current_direction_deg:g} deg")
            return None
        self.current_id = res
        self.notice(Severity.INFO, f"current identified: {res.V_c_mps:.3f} +- {res.V_c_se_mps:.3f} m/s to "
                    f"{res.beta_c_deg:.1f} +- {res.beta_c_se_deg:.1f} deg from {res.n_centres_used} centres")
        return res

    def _refresh_flow(self, m: Any) -> None:
        """The mission's flow as the samples would have given it had they built it (a mission checked against
        the current it will fly in, even if the fillets were switched on since the last sample)."""
        if self._flow_skipped is not None:
            est, identified = self._flow_skipped
            m.flow = flow_from_estimate(est, identified=identified)
            self._flow_skipped = None

    def _steering(self, imu: ImuSample, steer: SteerInput | None) -> tuple[Any, float]:
        if steer is not None:
            return steer.nav, steer.u_mps
        depth = self.depth_m if math.isfinite(self.depth_m) else 0.0
        est = self.last_nav.get(self.steer_on) if self.steer_on is not None else None
        if est is not None:
            return _NavPoint(est.north_m, est.east_m, depth, est.heading_rad), est.u_mps
        if self.init is not None:  # before the steering strategy's first estimate: where it was told it starts
            return _NavPoint(self.init.north_m, self.init.east_m, depth, self.init.heading_rad), math.nan
        if self.last_gps is not None:
            n, e = self.origin.to_ned(self.last_gps.lat_deg, self.last_gps.lon_deg)
            return _NavPoint(n, e, depth, imu.heading_rad), math.nan
        return _NavPoint(0.0, 0.0, depth, imu.heading_rad), math.nan

    # ---------------------------------------------------------------- read-outs

    @property
    def estimate(self) -> NavEstimate | None:
        """The steering strategy's latest estimate (what the vehicle reports as its position)."""
        return self.last_nav.get(self.steer_on) if self.steer_on is not None else None

    @property
    def mission_items(self) -> tuple[MissionItem, ...]:
        return self.pilot.mission.items if self.pilot is not None else ()

    def neutral_command(self) -> ActuatorCommand:
        return _neutral(self.t_s if math.isfinite(self.t_s) else 0.0)

