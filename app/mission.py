"""The mission: validation of a waypoint list and the state machine that flies it.

States and their outputs (every change is a ``Transition`` with its time and reason, for the GCS):

    IDLE        disarmed: thruster off, fins centred
    ARMED       ready: thruster off, fins centred, waiting for a start
    CURRENT_ID  the paper's circle manoeuvre: the rudder held at ``current_id_rudder_rad``,
                the thruster at ``current_id_rpm``, the planes holding the depth; it ends after
                ``current_id_turns`` turns (heading change unwrapped) or ``current_id_duration_s``
    RUNNING     the items in order: LOS legs (app.guidance) to each waypoint, timed stops, speed changes;
                first at the surface whatever the items' depths until released (``release_transit``: the
                transit before a dive, ``transit_s`` of straight leg whose GPS gives the heading offset A,
                counted by ``app.vehicle``) or for ``transit_max_s`` at most
    COMPLETE    the last item done: drive up to the surface on the thruster if deeper than
                ``surface_depth_m``, then thruster off, fins centred
    ABORT       any failsafe: thruster off, rudder centred, stern plane at ``abort_stern_plane_rad`` (rise)

Items (MAVLink MAV_CMD, ``drivers.vocab.messages.MissionCommand``):

    NAV_WAYPOINT (16)     go to lat/lon at depth (alt = -depth in the files); param1 hold s = a timed stop
                          there (thruster off), param2 acceptance radius (0: config)
    NAV_LOITER_TIME (19)  go to lat/lon (both 0: here), then stop: thruster off for param1 s. A torpedo
                          cannot hover, so "loiter" is a full stop, drifting with the current
    NAV_RETURN_TO_LAUNCH  go back to the launch point (where RUNNING began), at the surface
    DO_CHANGE_SPEED (178) param2 speed m/s (-1: no change): the thruster's rpm setpoint in
                          ``rpm_setpoint`` mode; 0 is refused (a stop without an end: use LOITER_TIME)

Validation names the offending item and refuses with a MAVLink MAV_MISSION_RESULT code
(``MissionError(item_seq, rule, code, message)``); legs under ``min_leg_m`` between manoeuvres, and (with
``guidance.fillet_turns``) legs too short for the fillets at their ends, are warned about or refused
per ``short_leg_policy``.

Corners: by default each leg is flown as a line to the point, reached within its acceptance radius or
passed (its square line crossed: "missed", with the closest approach). With ``guidance.fillet_turns``, each
waypoint passed through (no stop, another point after it) is flown as an arc of the turn radius the
heading-rate limit allows for the speed and the current (``app.guidance.fillet``); such a corner is reached
when the arc's midpoint line is passed: "reached" if the vehicle came within the acceptance radius of the
midpoint, else "missed" by its closest approach to it. The arcs flown are kept in ``Mission.fillets``.

Loops (``guidance.loop_turns``, with fillets): a crossing between two corners turning the same way, too short for
their two fillets (a lawnmower's), is flown as one loop of the full radius outside the pattern
(``app.guidance.loop``), decided when the leg before it begins (the flow then) and built for the flow when it
begins. The line into the crossing is flown to its end: its corner is reached as a waypoint (within the
acceptance radius, or its square line passed), with no fillet. The crossing's item is reached when the loop's
last arc ends, on the next line at its course: "reached" if the vehicle came within the acceptance radius of the
item's point (the loop ends on it), else "missed" by its closest approach; MISSION_ITEM_REACHED either way. The
next line begins at that point, straight. The loops flown are kept in ``Mission.loops`` (by the item each ends
at), their arcs logged (``arc_text(..., loop=True)``).

The current enters the LOS law per ``guidance.current_feedforward`` and ``integral_los`` (``app.guidance.current``),
from the ``flow`` given to ``step``.

Pure: events in (``arm``, ``start``, ``abort``, ... with ``t_s``), ``step(nav, t_s) -> MissionOutput``
out; no wall clock, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from dataclasses import replace as dc_replace
from enum import IntEnum
from typing import NamedTuple, Protocol

from app.config import Config, ControlConfig, GuidanceConfig, MissionConfig
from app.control.autopilot import ActuatorOverride
from app.guidance.current import CurrentCompensation, FlowEstimate
from app.guidance.fillet import Fillet, FilletLeg, leg_start_m, make_fillet, turn_of, turn_radius_m
from app.guidance.loop import LoopLeg, UTurn, plan_uturn
from app.guidance.los import LegStatus, LineOfSight
from app.guidance.plan_check import LegShortfall, LoopPlan, PathNode, leg_shortfalls, plan_loops
from app.guidance.rate_limiter import DepthReference, HeadingRateLimiter
from drivers.vocab.geo import Origin
from drivers.vocab.messages import GuidanceReference, MissionCommand, MissionItem, ssa


class MissionResult(IntEnum):
    """MAVLink MAV_MISSION_RESULT (common.xml), the codes a MISSION_ACK carries."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_PARAM2 = 7
    INVALID_PARAM3 = 8
    INVALID_PARAM4 = 9
    INVALID_PARAM5_X = 10
    INVALID_PARAM6_Y = 11
    INVALID_PARAM7 = 12
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15


class MissionError(ValueError):
    """A mission (or one item of it) refused: which item, which rule, the MAV_MISSION_RESULT code."""

    def __init__(self, item_seq: int, rule: str, code: MissionResult | int, message: str) -> None:
        self.item_seq = item_seq
        self.rule = rule
        self.code = MissionResult(code)
        self.message = message
        where = f"item {item_seq}" if item_seq >= 0 else "mission"
        super().__init__(f"{where}: {rule}: {message} [MAV_MISSION_{self.code.name}]")


@dataclass(frozen=True, slots=True)
class MissionIssue:
    """A rule an item breaks; ``refuse`` issues become a ``MissionError``, the others are warnings."""

    item_seq: int
    rule: str
    code: MissionResult
    message: str
    refuse: bool

    def error(self) -> MissionError:
        return MissionError(self.item_seq, self.rule, self.code, self.message)

    def __str__(self) -> str:
        where = f"item {self.item_seq}" if self.item_seq >= 0 else "mission"
        return f"{where}: {self.rule}: {self.message}"


SUPPORTED_COMMANDS = frozenset(int(c) for c in MissionCommand)
POSITIONAL_COMMANDS = frozenset({int(MissionCommand.NAV_WAYPOINT), int(MissionCommand.NAV_LOITER_TIME)})


def command_name(command: int) -> str:
    try:
        return MissionCommand(command).name
    except ValueError:
        return f"MAV_CMD {command}"


def item_has_position(item: MissionItem) -> bool:
    """A positional item: a waypoint, or a loiter with a position (lat = lon = 0 means "where it is")."""
    if item.command == MissionCommand.NAV_WAYPOINT:
        return True
    if item.command == MissionCommand.NAV_LOITER_TIME:
        return not (item.lat_deg == 0.0 and item.lon_deg == 0.0)
    return False


def project(items: tuple[MissionItem, ...] | list[MissionItem], origin: Origin) -> tuple[MissionItem, ...]:
    """The items with ``north_m``/``east_m`` filled on the origin's tangent plane (positional items)."""
    out = []
    for it in items:
        if item_has_position(it) and math.isfinite(it.lat_deg) and math.isfinite(it.lon_deg):
            n, e = origin.to_ned(it.lat_deg, it.lon_deg)
            it = dc_replace(it, north_m=n, east_m=e)
        out.append(it)
    return tuple(out)


def find_issues(items: tuple[MissionItem, ...] | list[MissionItem], cfg: GuidanceConfig, origin: Origin,
                home_ne: tuple[float, float] | None = None,
                current_ne_mps: tuple[float, float] | None = None) -> list[MissionIssue]:
    """Every rule the mission breaks, in item order (refusals and warnings). ``current_ne_mps``: the current
    as identified, for the fillets (None: ``guidance.plan_current_mps`` in any direction)."""
    issues: list[MissionIssue] = []

    def add(seq: int, rule: str, code: MissionResult, msg: str, refuse: bool = True) -> None:
        issues.append(MissionIssue(seq, rule, code, msg, refuse))

    prev_pos: tuple[int, float, float] | None = None
    if home_ne is not None:
        prev_pos = (-1, home_ne[0], home_ne[1])
    for i, it in enumerate(items):
        name = command_name(it.command)
        if it.seq != i:
            add(it.seq, "sequence", MissionResult.INVALID_SEQUENCE,
                f"sequence number {it.seq} where {i} was expected (items must be numbered 0, 1, 2, ...)")
        if it.command not in SUPPORTED_COMMANDS:
            supported = ", ".join(f"{c.name} ({int(c)})" for c in MissionCommand)
            add(it.seq, "unsupported command", MissionResult.UNSUPPORTED,
                f"command {it.command} is not supported by this vehicle; supported: {supported}")
            continue
        if it.command == MissionCommand.DO_CHANGE_SPEED:
            speed = it.params[1]
            if not (math.isfinite(speed) and (speed > 0.0 or speed == -1.0)):
                add(it.seq, "speed", MissionResult.INVALID_PARAM2,
                    f"DO_CHANGE_SPEED speed (param2) {speed} m/s refused: it must be > 0, or -1 for no change; "
                    "a speed of 0 would stop the vehicle with no end (use NAV_LOITER_TIME for a timed stop)")
            continue
        if it.command == MissionCommand.NAV_RETURN_TO_LAUNCH:
            continue
        # NAV_WAYPOINT, NAV_LOITER_TIME
        if not (math.isfinite(it.hold_s) and it.hold_s >= 0.0):
            add(it.seq, "hold time", MissionResult.INVALID_PARAM1,
                f"{name} hold/stop time (param1) {it.hold_s} s must be finite and >= 0")
        if not (math.isfinite(it.acceptance_radius_m) and it.acceptance_radius_m >= 0.0):
            add(it.seq, "acceptance radius", MissionResult.INVALID_PARAM2,
                f"{name} acceptance radius {it.acceptance_radius_m} m must be finite and >= 0 (0: the config's)")
        if not (math.isfinite(it.depth_m) and 0.0 <= it.depth_m <= cfg.max_depth_m):
            add(it.seq, "depth", MissionResult.INVALID_PARAM7,
                f"{name} depth {it.depth_m} m is outside [0, {cfg.max_depth_m}] m (guidance.max_depth_m; "
                "the files carry depth as negative altitude)")
        if not item_has_position(it):
            continue
        if not (math.isfinite(it.lat_deg) and -90.0 <= it.lat_deg <= 90.0):
            add(it.seq, "latitude", MissionResult.INVALID_PARAM5_X,
                f"{name} latitude {it.lat_deg} deg is outside [-90, 90] deg")
            continue
        if not (math.isfinite(it.lon_deg) and -180.0 <= it.lon_deg <= 180.0):
            add(it.seq, "longitude", MissionResult.INVALID_PARAM6_Y,
                f"{name} longitude {it.lon_deg} deg is outside [-180, 180] deg")
            continue
        n, e = origin.to_ned(it.lat_deg, it.lon_deg)
        rng = math.hypot(n, e)
        if rng > cfg.max_range_m:
            add(it.seq, "range", MissionResult.INVALID_PARAM5_X,
                f"{name} at {it.lat_deg:.6f}, {it.lon_deg:.6f} is {rng:.0f} m from the origin "
                f"({origin.lat_deg:.6f}, {origin.lon_deg:.6f}), beyond guidance.max_range_m = {cfg.max_range_m:g} m")
        if prev_pos is not None:
            leg = math.hypot(n - prev_pos[1], e - prev_pos[2])
            if leg < cfg.min_leg_m:
                frm = "the launch point" if prev_pos[0] < 0 else f"item {prev_pos[0]}"
                refuse = cfg.short_leg_policy == "refuse"
                add(it.seq, "minimum leg", MissionResult.INVALID,
                    f"the leg from {frm} to this {name} is {leg:.1f} m, under the {cfg.min_leg_m:g} m the heading "
                    f"needs to settle between manoeuvres (guidance.min_leg_m; short_leg_policy = "
                    f"{cfg.short_leg_policy!r})", refuse=refuse)
        prev_pos = (it.seq, n, e)
    if cfg.fillet_turns and not any(i.refuse for i in issues):
        vc = cfg.plan_current_mps if current_ne_mps is None else math.hypot(*current_ne_mps)
        how = "in any direction" if current_ne_mps is None else "as identified"
        for sf in fillet_shortfalls(items, cfg, origin, home_ne, current_ne_mps):
            add(sf.seq, "fillet leg", MissionResult.INVALID,
                f"{sf.text()} at {cfg.heading_rate_limit_degps:g} deg/s and {cfg.turn_speed_mps:g} m/s in a "
                f"{vc:.2g} m/s current {how}: make it at least {sf.shortest_m:.0f} m (short_leg_policy = "
                f"{cfg.short_leg_policy!r})", refuse=cfg.short_leg_policy == "refuse")
    return issues


def plan_nodes(items: tuple[MissionItem, ...] | list[MissionItem], origin: Origin,
               home_ne: tuple[float, float] | None, cruise_speed_mps: float) -> list[PathNode]:
    """The plan as a chain of path nodes for the fillet check (``app.guidance.plan_check``): the launch point
    (when known), every positional item, the return to launch; each with the speed planned there."""
    nodes: list[PathNode] = []
    if home_ne is not None:
        nodes.append(PathNode(-1, home_ne[0], home_ne[1], False, cruise_speed_mps))
    speed = cruise_speed_mps
    for i, it in enumerate(items):
        if it.command == MissionCommand.DO_CHANGE_SPEED:
            if math.isfinite(it.params[1]) and it.params[1] > 0.0:
                speed = max(cruise_speed_mps, it.params[1])
            continue
        if it.command == MissionCommand.NAV_RETURN_TO_LAUNCH:
            if home_ne is None:
                break
            nodes.append(PathNode(it.seq, home_ne[0], home_ne[1], False, speed))
            continue
        if not item_has_position(it):  # a stop where the vehicle is: the chain ends before it
            if nodes:
                nodes[-1] = dc_replace(nodes[-1], through=False)
            continue
        if not (math.isfinite(it.lat_deg) and math.isfinite(it.lon_deg)):
            continue
        n, e = origin.to_ned(it.lat_deg, it.lon_deg)
        through = it.command == MissionCommand.NAV_WAYPOINT and it.hold_s == 0.0 and i < len(items) - 1
        nodes.append(PathNode(it.seq, n, e, through, speed))
    return nodes


def fillet_shortfalls(items: tuple[MissionItem, ...] | list[MissionItem], cfg: GuidanceConfig, origin: Origin,
                      home_ne: tuple[float, float] | None = None,
                      current_ne_mps: tuple[float, float] | None = None) -> list[LegShortfall]:
    """The legs too short for the fillets at their ends, each with the shortest leg that works (for
    MAV_MISSION_RESULT and a STATUSTEXT at upload, and the plan-file check before a dive). The current:
    ``current_ne_mps`` when identified, else ``cfg.plan_current_mps`` in any direction."""
    nodes = plan_nodes(items, origin, home_ne, cfg.turn_speed_mps)
    return leg_shortfalls(nodes, cfg.heading_rate_limit_degps, cfg.turn_radius_margin,
                          current_ne_mps=current_ne_mps, current_any_mps=cfg.plan_current_mps,
                          restart_straight_m=cfg.restart_straight_m, loops=cfg.loop_turns)


def fillet_loops(items: tuple[MissionItem, ...] | list[MissionItem], cfg: GuidanceConfig, origin: Origin,
                 home_ne: tuple[float, float] | None = None,
                 current_ne_mps: tuple[float, float] | None = None) -> list[LoopPlan]:
    """The crossings too short for their two fillets that the guidance flies as loops (``guidance.loop_turns``;
    ``app.guidance.plan_check.plan_loops``), for the plan-file check; the current as in ``fillet_shortfalls``."""
    if not cfg.loop_turns:
        return []
    return plan_loops(plan_nodes(items, origin, home_ne, cfg.turn_speed_mps), cfg.heading_rate_limit_degps,
                      cfg.turn_radius_margin, current_ne_mps=current_ne_mps, current_any_mps=cfg.plan_current_mps)


def validate_mission(items: tuple[MissionItem, ...] | list[MissionItem], cfg: GuidanceConfig, origin: Origin,
                     home_ne: tuple[float, float] | None = None, current_ne_mps: tuple[float, float] | None = None
                     ) -> tuple[tuple[MissionItem, ...], list[MissionIssue]]:
    """Check and project a mission: (items with NED filled, warnings). Raises the first refusal."""
    issues = find_issues(items, cfg, origin, home_ne, current_ne_mps)
    for iss in issues:
        if iss.refuse:
            raise iss.error()
    return project(items, origin), [i for i in issues if not i.refuse]


# --------------------------------------------------------------------------------------------------
# The state machine
# --------------------------------------------------------------------------------------------------


class MissionState(IntEnum):
    IDLE = 0
    ARMED = 1
    CURRENT_ID = 2
    RUNNING = 3
    COMPLETE = 4
    ABORT = 5


# the states as constants for the step (an enum member's attribute lookup costs a quarter of a microsecond)
_IDLE, _CURRENT_ID, _RUNNING, _COMPLETE, _ABORT = (MissionState.IDLE, MissionState.CURRENT_ID, MissionState.RUNNING,
                                                   MissionState.COMPLETE, MissionState.ABORT)


@dataclass(frozen=True, slots=True)
class Transition:
    t_s: float
    from_state: MissionState
    to_state: MissionState
    reason: str

    def __str__(self) -> str:
        return f"t={self.t_s:.2f} s {self.from_state.name} -> {self.to_state.name}: {self.reason}"


@dataclass(frozen=True, slots=True)
class ItemReport:
    """One item finished. For positional items ``closest_m`` is the closest approach to the point."""

    t_s: float
    seq: int
    command: int
    outcome: str  # "reached" (within the radius), "missed" (passed along-track), "done" (non-positional)
    closest_m: float = math.nan  # to the point aimed at: the waypoint, or its fillet's midpoint
    acceptance_radius_m: float = math.nan
    arc: Fillet | None = None  # the arc flown at the item's corner (fillet mode), logged for the per-leg figures
    loop: UTurn | None = None  # the loop flown to the item from the corner before (a crossing too short for fillets)

    @property
    def miss_m(self) -> float:
        """How far outside the acceptance radius the closest approach was (0 when reached; NaN: no point)."""
        if not (math.isfinite(self.closest_m) and math.isfinite(self.acceptance_radius_m)):
            return math.nan
        return max(0.0, self.closest_m - self.acceptance_radius_m)


def item_report_text(rep: ItemReport) -> str | None:
    """The STATUSTEXT for an item finished, worded as ArduPilot's ("Reached waypoint #N dist D m", "Passed
    waypoint #N dist D m", the distance the closest approach); None for items without a point. ArduPilot sends
    MISSION_ITEM_REACHED for a passed waypoint too (the item is complete and the mission goes on), so a ground
    station never waits for it: every report gets one, whatever its outcome."""
    if not math.isfinite(rep.closest_m):
        return None
    if rep.outcome == "missed":
        return (f"Passed waypoint #{rep.seq} dist {rep.closest_m:.1f} m: missed by {rep.miss_m:.1f} m "
                f"(acceptance radius {rep.acceptance_radius_m:g} m)")
    return f"Reached waypoint #{rep.seq} dist {rep.closest_m:.1f} m"


class CommandRefusedError(Exception):
    """An event the present state does not allow (e.g. start while IDLE); the message says why."""


class NavInput(Protocol):
    """What the mission needs of the navigation estimate (``NavEstimate`` and ``TruthSample`` have it)."""

    @property
    def north_m(self) -> float: ...
    @property
    def east_m(self) -> float: ...
    @property
    def down_m(self) -> float: ...
    @property
    def heading_rad(self) -> float: ...


class MissionOutput(NamedTuple):
    """What the mission asks of control at one step (immutable; a named tuple, not a frozen dataclass: one is
    built at every sample, in a third of the time)."""

    t_s: float
    state: MissionState
    reference: GuidanceReference
    override: ActuatorOverride | None  # open-loop channels (circle manoeuvre, abort, idle)
    current_seq: int  # item being flown (MISSION_CURRENT), -1 outside RUNNING
    transitions: tuple[Transition, ...] = ()  # new since the previous step (events included)
    reports: tuple[ItemReport, ...] = ()  # items finished at this step (MISSION_ITEM_REACHED)


Point = tuple[float, float]
_REACHED, _TRACKING = LegStatus.REACHED, LegStatus.TRACKING
_DO_CHANGE_SPEED = MissionCommand.DO_CHANGE_SPEED
_FINS_CENTRED_THRUSTER_OFF = ActuatorOverride(rudder_rad=0.0, stern_plane_rad=0.0, thruster_on=False)


@dataclass
class _Run:
    """Progress through the items while RUNNING."""

    index: int = 0
    phase: str = "start"  # "start" (first step), "transit" to the item's point, "stop" (thruster off)
    leg_start_ne: tuple[float, float] = (0.0, 0.0)
    leg_set: bool = False
    stop_end_s: float = 0.0
    stop_outcome: tuple[str, float, float] = ("done", math.nan, math.nan)
    speed_setpoint_rpm: float = math.nan
    launch_ne: tuple[float, float] = (0.0, 0.0)
    depth_target_m: float = 0.0
    entry_fillet: Fillet | None = None  # the arc of the corner the present leg starts at (its second half)
    path: FilletLeg | LoopLeg | None = None  # fillet mode: the present leg's path
    # fillet mode: the loop planned for the next leg (a crossing too short for its fillets, app.guidance.loop),
    # decided when the present leg began (no fillet at its end then), and the present leg's start for its rebuild
    loop_next: UTurn | None = None
    loop_prev_ne: tuple[float, float] = (0.0, 0.0)
    loop_index: int = 0
    closest_aim_m: float = math.inf  # fillet mode: closest approach to the exit arc's midpoint on this leg
    segment: str = ""  # fillet mode: the path segment at the previous step
    target_ne: tuple[float, float] | None = None  # the point of the leg being flown (set with the leg)
    # the present leg starts from rest (the launch, or the end of a stop): its exit arc begins no sooner than
    # guidance.restart_straight_m along it (0 by default: measured, the straight costs more than it gives on a
    # leg too short for its arc, config/hrc_auv.toml)
    from_rest: bool = True
    t_start_s: float = math.nan  # when RUNNING began
    surface_hold: bool = False  # the transit (mission.transit_s): at the surface until released or transit_max_s


@dataclass
class _CircleProgress:
    t_start_s: float = 0.0
    heading_last_rad: float = math.nan
    turned_rad: float = 0.0
    then_start: bool = False


class Mission:
    """The mission state machine of one vehicle."""

    def __init__(self, guidance: GuidanceConfig, mission: MissionConfig, control: ControlConfig,
                 origin: Origin) -> None:
        self.gcfg = guidance
        self.mcfg = mission
        self.ccfg = control
        self.origin = origin
        self.state = MissionState.IDLE
        self.items: tuple[MissionItem, ...] = ()
        self.warnings: list[MissionIssue] = []
        self.transitions: list[Transition] = []
        self.reports: list[ItemReport] = []
        self.los = LineOfSight.from_config(guidance)
        self.compensation = _compensation(guidance)
        self.flow: FlowEstimate | None = None
        self.fillets: dict[int, Fillet] = {}  # the arcs flown (fillet mode), by item seq
        self.loops: dict[int, UTurn] = {}  # the loops flown (fillet mode), by the seq of the item each ends at
        self._t_guidance_s = math.nan
        self.heading_ref = HeadingRateLimiter.from_config(guidance)
        self.depth_ref = DepthReference.from_config(guidance)
        self._run = _Run()
        self._circle = _CircleProgress()
        self._pending: list[Transition] = []
        self._new_reports: list[ItemReport] = []
        self._abort_override = ActuatorOverride(rudder_rad=0.0, stern_plane_rad=mission.abort_stern_plane_rad,
                                                thruster_on=False)
        self._stopped_override = ActuatorOverride(rudder_rad=0.0, thruster_on=False)
        self._last_nav = (0.0, 0.0, 0.0, 0.0)
        self._surfaced = False
        self._nav_bad_since_s = math.nan

    @property
    def launch_ne(self) -> tuple[float, float]:
        """Where the present (or last) mission's first leg began: the position steered on at its first step."""
        return self._run.launch_ne

    @classmethod
    def from_config(cls, cfg: Config) -> Mission:
        gps = cfg.sensors.gps
        return cls(cfg.guidance, cfg.mission, cfg.control, Origin(gps.origin_lat_deg, gps.origin_lon_deg))

    # ---------------------------------------------------------------- events

    def _go(self, t_s: float, to: MissionState, reason: str) -> Transition:
        tr = Transition(t_s, self.state, to, reason)
        self.state = to
        if to == MissionState.COMPLETE:
            self._surfaced = False
        self.transitions.append(tr)
        self._pending.append(tr)
        return tr

    def load(self, items: tuple[MissionItem, ...] | list[MissionItem], t_s: float = 0.0,
             home_ne: tuple[float, float] | None = None) -> list[MissionIssue]:
        """Validate and take a new mission (not while one is being flown). Returns the warnings."""
        if self.state in (MissionState.RUNNING, MissionState.CURRENT_ID):
            raise MissionError(-1, "mission in progress", MissionResult.DENIED,
                               f"cannot replace the mission while {self.state.name}: abort or wait for COMPLETE")
        f = self.flow
        current = ((f.current_north_mps, f.current_east_mps)
                   if f is not None and f.usable(self.gcfg.current_std_max_mps) else None)
        self.items, self.warnings = validate_mission(items, self.gcfg, self.origin, home_ne, current)
        return list(self.warnings)

    def clear(self) -> None:
        if self.state in (MissionState.RUNNING, MissionState.CURRENT_ID):
            raise MissionError(-1, "mission in progress", MissionResult.DENIED,
                               f"cannot clear the mission while {self.state.name}")
        self.items, self.warnings = (), []

    def arm(self, t_s: float, reason: str = "armed by command") -> Transition:
        if self.state not in (MissionState.IDLE, MissionState.COMPLETE, MissionState.ABORT):
            raise CommandRefusedError(f"arm refused: already {self.state.name}")
        return self._go(t_s, MissionState.ARMED, reason)

    def disarm(self, t_s: float, reason: str = "disarmed by command") -> Transition:
        if self.state == MissionState.IDLE:
            raise CommandRefusedError("disarm refused: already IDLE")
        return self._go(t_s, MissionState.IDLE, reason)

    def start(self, t_s: float, reason: str = "mission start command") -> Transition:
        """ARMED -> RUNNING from the first item. The first leg starts where the vehicle is at the next step."""
        if self.state != MissionState.ARMED:
            raise CommandRefusedError(f"mission start refused: the vehicle is {self.state.name}, not ARMED")
        if not self.items:
            raise CommandRefusedError("mission start refused: no mission loaded")
        self._run = _Run()
        self.fillets = {}
        self.loops = {}
        return self._go(t_s, MissionState.RUNNING, f"{reason}: {len(self.items)} items")

    def start_current_id(self, t_s: float, then_start: bool = False,
                         reason: str = "current identification command") -> Transition:
        """ARMED -> CURRENT_ID (the circle manoeuvre); afterwards ARMED, or RUNNING if ``then_start``."""
        if self.state != MissionState.ARMED:
            raise CommandRefusedError(f"current identification refused: the vehicle is {self.state.name}, not ARMED")
        if then_start and not self.items:
            raise CommandRefusedError("current identification then mission refused: no mission loaded")
        self._circle = _CircleProgress(t_start_s=t_s, then_start=then_start)
        m = self.mcfg
        how = (f"{m.current_id_turns:g} turns" if m.current_id_turns > 0 else f"{m.current_id_duration_s:g} s")
        return self._go(t_s, MissionState.CURRENT_ID,
                        f"{reason}: rudder {m.current_id_rudder_rad:.3f} rad at {m.current_id_rpm:g} rpm for {how}")

    def surface(self, t_s: float, reason: str) -> Transition | None:
        """End the mission early and come up (COMPLETE drives to the surface, then stops). Only while a
        mission or the circle manoeuvre is being flown; None otherwise."""
        if self.state not in (MissionState.RUNNING, MissionState.CURRENT_ID):
            return None
        return self._go(t_s, MissionState.COMPLETE, reason)

    def release_transit(self) -> None:
        """The transit's straight leg is flown (the vehicle tick counts it on the GPS rows, as the fit of A
        uses them): the items' depths from the next step on."""
        self._run.surface_hold = False

    @property
    def in_transit(self) -> bool:
        """RUNNING and still holding the surface for the transit."""
        return self.state == MissionState.RUNNING and self._run.surface_hold

    def configure(self, guidance: GuidanceConfig, mission: MissionConfig, control: ControlConfig) -> None:
        """New settings in flight (ground-station parameters): the leg being flown keeps its radius, the next
        legs, the references' rate limits and the failsafes take the new values at once."""
        self.gcfg, self.mcfg, self.ccfg = guidance, mission, control
        self.los.lookahead_m = guidance.lookahead_m
        self.los.acceptance_radius_m = guidance.acceptance_radius_m
        y_int = self.compensation.y_int_m
        self.compensation = _compensation(guidance)
        self.compensation.y_int_m = y_int
        self.heading_ref.set_rate(guidance.heading_rate_limit_degps)
        self.depth_ref.rate_mps = guidance.depth_rate_limit_mps
        self.depth_ref.max_depth_m = guidance.max_depth_m
        self._abort_override = ActuatorOverride(rudder_rad=0.0, stern_plane_rad=mission.abort_stern_plane_rad,
                                                thruster_on=False)

    def abort(self, t_s: float, reason: str) -> Transition | None:
        """Any failsafe: thruster off, planes to surface. Idempotent (None if already aborted)."""
        if self.state == MissionState.ABORT:
            return None
        return self._go(t_s, MissionState.ABORT, reason)

    # ---------------------------------------------------------------- the step

    def step(self, nav: NavInput, t_s: float, flow: FlowEstimate | None = None) -> MissionOutput:
        """One update at ``t_s`` on the navigation estimate (or the truth, when steering on truth); ``flow``
        the speed through the water and the current as estimated (None: unknown; the last one given stays)."""
        if flow is not None:
            self.flow = flow
        north, east, down, psi = float(nav.north_m), float(nav.east_m), float(nav.down_m), float(nav.heading_rad)
        if math.isfinite(north) and math.isfinite(east) and math.isfinite(down) and math.isfinite(psi):
            self._last_nav = (north, east, down, psi)
            self._nav_bad_since_s = math.nan
        else:
            # an unusable estimate: steer on the last good one for a while, then give up
            if not math.isfinite(self._nav_bad_since_s):
                self._nav_bad_since_s = t_s
            north, east, down, psi = self._last_nav
            lost_s = t_s - self._nav_bad_since_s
            if self.state in (MissionState.RUNNING, MissionState.CURRENT_ID) and lost_s >= self.mcfg.nav_loss_abort_s:
                self.abort(t_s, f"failsafe: navigation unusable (not finite) for {lost_s:.1f} s "
                                f"(mission.nav_loss_abort_s = {self.mcfg.nav_loss_abort_s:g} s)")
        state = self.state  # the members as module constants below: an enum's attribute costs a lookup each
        if state is not _ABORT and state is not _IDLE and down > self.gcfg.max_depth_m + 0.5:
            self.abort(t_s, f"failsafe: depth {down:.2f} m beyond guidance.max_depth_m = {self.gcfg.max_depth_m:g} m")

        state = self.state
        if state is _RUNNING:
            out = self._step_running(north, east, down, psi, t_s)
        elif state is _CURRENT_ID:
            out = self._step_circle(north, east, down, psi, t_s)
        elif state is _COMPLETE:
            out = self._step_complete(down, psi, t_s)
        else:
            out = self._hold(psi, down, t_s, abort=state is _ABORT)
        if not (self._pending or self._new_reports):
            return out
        pending, self._pending = tuple(self._pending), []
        reports, self._new_reports = tuple(self._new_reports), []
        return MissionOutput(t_s=out.t_s, state=out.state, reference=out.reference, override=out.override,
                             current_seq=out.current_seq, transitions=pending, reports=reports)

    def _hold(self, psi: float, down: float, t_s: float, abort: bool = False) -> MissionOutput:
        """Not steering: the references follow the vehicle, so closing the loop later is bumpless."""
        self.heading_ref.reset(psi, t_s)
        self.depth_ref.reset(down, t_s)
        ref = GuidanceReference(t_s=t_s, heading_ref_rad=ssa(psi), depth_ref_m=max(0.0, down), thruster_on=False)
        override = self._abort_override if abort else _FINS_CENTRED_THRUSTER_OFF
        return MissionOutput(t_s=t_s, state=self.state, reference=ref, override=override, current_seq=-1)

    def _step_circle(self, north: float, east: float, down: float, psi: float, t_s: float) -> MissionOutput:
        c, m = self._circle, self.mcfg
        if math.isfinite(c.heading_last_rad):
            c.turned_rad += ssa(psi - c.heading_last_rad)
        c.heading_last_rad = psi
        turns = abs(c.turned_rad) / (2.0 * math.pi)
        elapsed = t_s - c.t_start_s
        done = (m.current_id_turns > 0 and turns >= m.current_id_turns) or (
            m.current_id_turns <= 0 and elapsed >= m.current_id_duration_s)
        if done:
            reason = f"circle manoeuvre done: {turns:.2f} turns in {elapsed:.1f} s"
            if c.then_start:
                self._run = _Run()
                self.fillets = {}
                self.loops = {}
                self._go(t_s, MissionState.RUNNING, reason + "; mission start")
                return self._step_running(north, east, down, psi, t_s)
            self._go(t_s, MissionState.ARMED, reason)
            return self._hold(psi, down, t_s)
        self.heading_ref.reset(psi, t_s)
        if not math.isfinite(self.depth_ref.depth_m):
            self.depth_ref.reset(max(0.0, down), t_s)
        depth_ref, _ = self.depth_ref.update(self.depth_ref.depth_m, t_s)  # hold the depth it started at
        ref = GuidanceReference(t_s=t_s, heading_ref_rad=ssa(psi), depth_ref_m=depth_ref, thruster_on=True)
        ov = ActuatorOverride(rudder_rad=m.current_id_rudder_rad, thruster_on=True, thruster_rpm=m.current_id_rpm)
        return MissionOutput(t_s=t_s, state=self.state, reference=ref, override=ov, current_seq=-1)

    def _step_complete(self, down: float, psi: float, t_s: float) -> MissionOutput:
        if down <= self.mcfg.surface_depth_m:
            self._surfaced = True  # and stays so: a wave pushing it under does not restart the thruster
        if not self._surfaced:
            # neutrally buoyant: only the thruster and the planes bring it up
            if not self.heading_ref.initialised:
                self.heading_ref.reset(psi, t_s)
            heading, rate = self.heading_ref.update(self.heading_ref.heading_rad, t_s)
            depth_ref, _ = self.depth_ref.update(0.0, t_s)
            ref = GuidanceReference(t_s=t_s, heading_ref_rad=heading, depth_ref_m=depth_ref, thruster_on=True,
                                    heading_ref_rate_radps=rate, thruster_rpm_setpoint=self._run.speed_setpoint_rpm)
            return MissionOutput(t_s=t_s, state=self.state, reference=ref, override=None, current_seq=-1)
        return self._hold(psi, down, t_s)

    def _target_of(self, it: MissionItem) -> tuple[float, float] | None:
        if it.command == MissionCommand.NAV_RETURN_TO_LAUNCH:
            return self._run.launch_ne
        if item_has_position(it):
            return (it.north_m, it.east_m)
        return None  # a loiter "here"

    def _stop_length(self, it: MissionItem) -> float:
        if it.command == MissionCommand.NAV_LOITER_TIME:
            return it.hold_s if it.hold_s > 0.0 else self.mcfg.default_loiter_s
        if it.command == MissionCommand.NAV_WAYPOINT:
            return it.hold_s
        return 0.0

    def _finish_item(self, it: MissionItem, t_s: float, outcome: str, closest_m: float = math.nan,
                     radius_m: float = math.nan, arc: Fillet | None = None, loop: UTurn | None = None) -> None:
        rep = ItemReport(t_s, it.seq, it.command, outcome, closest_m, radius_m, arc, loop)
        self._new_reports.append(rep)
        self.reports.append(rep)
        r = self._run
        r.index += 1
        r.phase = "transit"
        r.leg_set = False

    def _step_running(self, north: float, east: float, down: float, psi: float, t_s: float) -> MissionOutput:
        r = self._run
        if r.phase == "start":  # the first leg starts where the vehicle is
            r.t_start_s = t_s
            r.surface_hold = self.mcfg.transit_s > 0.0
            r.launch_ne = r.leg_start_ne = (north, east)
            self.heading_ref.reset(psi, t_s)
            self.depth_ref.reset(max(0.0, down), t_s)
            r.phase = "transit"
        dist = math.nan
        # items that finish at this step hand over to the next one within the same step
        items = self.items
        while r.index < len(items):
            it = items[r.index]
            if it.command == _DO_CHANGE_SPEED:
                if it.params[1] > 0.0:
                    r.speed_setpoint_rpm = it.params[1] * self.ccfg.rpm_per_mps
                self._finish_item(it, t_s, "done")
                continue
            if r.phase == "stop":
                if t_s < r.stop_end_s:
                    return self._running_output(it, t_s, psi, thruster_on=False, dist=dist)
                self._finish_item(it, t_s, *r.stop_outcome)
                r.leg_start_ne = (north, east)  # it drifted while stopped: the next leg starts here
                r.entry_fillet = None
                r.from_rest = True
                continue
            target = r.target_ne if r.leg_set else self._target_of(it)  # fixed while its leg is flown
            if target is None:
                r.phase, r.stop_end_s = "stop", t_s + self._stop_length(it)
                r.stop_outcome = ("done", math.nan, math.nan)
                continue
            if not r.leg_set:
                self.los.set_leg(r.leg_start_ne, target, it.acceptance_radius_m if item_has_position(it) else 0.0)
                r.leg_set = True
                r.target_ne = target
                r.depth_target_m = 0.0 if it.command == MissionCommand.NAV_RETURN_TO_LAUNCH else it.depth_m
                self.compensation.reset()
                r.path = None
                if self.gcfg.fillet_turns:
                    loop = r.loop_next
                    if loop is not None and loop.end_ne == target and loop.start_ne == r.leg_start_ne:
                        # the loop decided a leg ago, its radius for the flow now (kept if it no longer builds)
                        r.loop_next = None
                        loop = self._uturn_after(r.loop_prev_ne, r.loop_index, force=True) or loop
                        self.loops[it.seq] = loop
                        r.path = LoopLeg(loop)
                    else:
                        r.loop_next = self._uturn_after(r.leg_start_ne, r.index)
                        r.loop_prev_ne, r.loop_index = r.leg_start_ne, r.index
                        # a loop next: the line is flown to its end, no fillet there
                        exit_fillet = self._exit_fillet(r.leg_start_ne, target) if r.loop_next is None else None
                        if exit_fillet is not None:
                            self.fillets[it.seq] = exit_fillet
                        r.path = FilletLeg(r.leg_start_ne, target, r.entry_fillet, exit_fillet)
                    r.closest_aim_m = math.inf
                    r.segment = ""
            los_heading, _s, cross_track, leg_length, dist, status = self.los.track(north, east)
            heading, corner_reached = self._guidance_heading(los_heading, cross_track, leg_length, north, east, t_s)
            if corner_reached:  # a fillet's midpoint line passed, or a loop's last arc ended (fillet mode)
                path = r.path
                assert path is not None and path.reach_on_path
                outcome = "reached" if r.closest_aim_m <= self.los.radius_m else "missed"
                r.leg_start_ne = target
                r.entry_fillet = path.exit  # a loop ends on the next leg's line: no arc to begin it
                r.from_rest = False
                self._finish_item(it, t_s, outcome, r.closest_aim_m, self.los.radius_m, path.exit,
                                  path.uturn if isinstance(path, LoopLeg) else None)
                continue
            if status is _TRACKING or (self.gcfg.fillet_turns and r.path is not None and r.path.reach_on_path):
                return self._running_output(it, t_s, heading, thruster_on=True, dist=dist)
            outcome = "reached" if status is _REACHED else "missed"
            r.leg_start_ne = target  # the next leg is the planned line from this point
            r.entry_fillet = None
            stop_s = self._stop_length(it)
            if stop_s > 0.0:
                r.phase, r.stop_end_s = "stop", t_s + stop_s
                r.stop_outcome = (outcome, self.los.closest_m, self.los.radius_m)
                continue
            r.from_rest = False  # reached or passed under way: the next leg starts at speed
            self._finish_item(it, t_s, outcome, self.los.closest_m, self.los.radius_m)
        last = self.items[-1].seq if self.items else -1
        self._go(t_s, MissionState.COMPLETE, f"last item {last} done")
        return self._step_complete(down, psi, t_s)

    def _guidance_heading(self, los_heading_rad: float, cross_track_m: float, leg_length_m: float, north: float,
                          east: float, t_s: float) -> tuple[float, bool]:
        """(heading target, the exit fillet's midpoint line passed), from the LOS law's heading, cross-track and
        leg length at this step. Waypoint mode without compensation: the plain LOS heading itself."""
        r, g = self._run, self.gcfg
        dt = t_s - self._t_guidance_s if math.isfinite(self._t_guidance_s) else 0.0
        self._t_guidance_s = t_s
        path = r.path
        if g.fillet_turns and path is not None:
            pp = path.locate(north, east)
            mid = path.exit_midpoint_ne  # the exit arc's, computed with the leg
            if mid is not None:
                r.closest_aim_m = min(r.closest_aim_m, math.hypot(north - mid[0], east - mid[1]))
            if pp.reached:
                return math.nan, True
            if pp.segment == "straight" and r.segment != "straight":
                self.compensation.reset()  # the integral LOS starts afresh on each straight
            r.segment = pp.segment
            course, y, integrate = pp.course_rad, pp.cross_track_m, pp.segment == "straight"
        else:
            if not (g.current_feedforward or g.integral_los) or leg_length_m < 1e-9:
                return los_heading_rad, False
            course, y, integrate = self.los.path_course_rad, cross_track_m, True
        return self.compensation.heading_rad(course, y, max(dt, 0.0), self.flow, integrate), False

    def _turn_speed_mps(self) -> float:
        u = self.gcfg.turn_speed_mps
        if math.isfinite(self._run.speed_setpoint_rpm):
            u = max(u, self._run.speed_setpoint_rpm / self.ccfg.rpm_per_mps)
        if self.flow is not None and math.isfinite(self.flow.speed_through_water_mps):
            u = max(u, self.flow.speed_through_water_mps)
        return u

    def _next_index(self, index: int) -> int:
        """The first item after ``index`` that is not a speed change (``len(items)`` if none)."""
        j = index + 1
        while j < len(self.items) and self.items[j].command == MissionCommand.DO_CHANGE_SPEED:
            j += 1
        return j

    def _next_point(self, index: int) -> tuple[float, float] | None:
        """The point after item ``index`` when the vehicle flies through it (a corner), else None."""
        it = self.items[index]
        if it.command != MissionCommand.NAV_WAYPOINT or it.hold_s > 0.0:
            return None
        j = self._next_index(index)
        if j >= len(self.items):
            return None
        nxt = self.items[j]
        if nxt.command == MissionCommand.NAV_RETURN_TO_LAUNCH:
            return self._run.launch_ne
        return (nxt.north_m, nxt.east_m) if item_has_position(nxt) else None

    def _radii(self) -> tuple[Callable[[Point, Point, Point], float], Callable[[float, float], float]]:
        """The turn radius for the present flow: at the corner of three points (its arc's courses), and over the
        courses from a course through a signed turn (a loop's). Without a usable current estimate,
        ``guidance.plan_current_mps`` in any direction (the downstream worst case, the same for every course)."""
        g = self.gcfg
        u = self._turn_speed_mps()
        flow = self.flow if self.flow is not None and self.flow.usable(g.current_std_max_mps) else None

        def over(course_from_rad: float, turn_rad: float) -> float:
            if flow is None:
                return turn_radius_m(u, g.heading_rate_limit_degps, current_north_mps=g.plan_current_mps,
                                     margin=g.turn_radius_margin)
            return turn_radius_m(u, g.heading_rate_limit_degps, current_north_mps=flow.current_north_mps,
                                 current_east_mps=flow.current_east_mps, course_from_rad=course_from_rad,
                                 turn_rad=turn_rad, margin=g.turn_radius_margin)

        def radius(a: Point, c: Point, b: Point) -> float:
            return over(math.atan2(c[1] - a[1], c[0] - a[0]), turn_of(a, c, b))

        return radius, over

    def _uturn_after(self, start_ne: Point, index: int, force: bool = False) -> UTurn | None:
        """The loop for the leg after item ``index``'s (from its point to the next point), when that leg is a
        crossing too short for the fillets at its two corners (``app.guidance.loop.plan_uturn``); else None.
        ``start_ne``: where the leg to item ``index`` began. ``force``: the loop already decided, built for the flow
        now even where the fillets would now fit."""
        if not (self.gcfg.loop_turns or force):
            return None
        a = self._target_of(self.items[index])
        b = self._next_point(index)
        if a is None or b is None:
            return None
        j = self._next_index(index)
        nxt = self._next_point(j) if j < len(self.items) else None
        if nxt is None:
            return None
        radius, over = self._radii()
        return plan_uturn(start_ne, a, b, nxt, radius(start_ne, a, b), radius(a, b, nxt), over, force=force)

    def _exit_fillet(self, start_ne: tuple[float, float], corner_ne: tuple[float, float]) -> Fillet | None:
        """The arc at the present item's point, for the present flow; its tangent within what the legs leave:
        the leg in less the entry arc's tangent (from rest: less ``guidance.restart_straight_m``, so the arc does
        not begin where the vehicle stopped), and its share of the leg out (by the next corner's need)."""
        nxt = self._next_point(self._run.index)
        if nxt is None:
            return None
        g, r = self.gcfg, self._run
        radius, _ = self._radii()

        def tangent(a: tuple[float, float], c: tuple[float, float], b: tuple[float, float]) -> float:
            delta = abs(turn_of(a, c, b))
            return radius(a, c, b) * math.tan(0.5 * min(delta, math.radians(179.0)))

        avail_in = math.dist(start_ne, corner_ne) - leg_start_m(
            r.entry_fillet.tangent_m if r.entry_fillet is not None else 0.0, from_rest=r.from_rest,
            restart_straight_m=g.restart_straight_m)
        leg_out = math.dist(corner_ne, nxt)
        avail_out = leg_out
        j = self._next_index(r.index)
        after = self._next_point(j) if j < len(self.items) else None
        if after is not None:
            t_here, t_next = tangent(start_ne, corner_ne, nxt), tangent(corner_ne, nxt, after)
            if t_here + t_next > leg_out:
                avail_out = leg_out * t_here / (t_here + t_next) if t_here + t_next > 0.0 else leg_out
        return make_fillet(start_ne, corner_ne, nxt, radius(start_ne, corner_ne, nxt),
                           max_tangent_m=max(0.0, min(avail_in, avail_out)))

    def _running_output(self, it: MissionItem, t_s: float, heading_target: float, *,
                        thruster_on: bool, dist: float) -> MissionOutput:
        r = self._run
        # Stopped, the reference holds still (rate 0) and the rudder is centred; it moves on from there at
        # the limited rate when the thruster restarts, so the reference never jumps while RUNNING.
        heading, rate = self.heading_ref.update(heading_target if thruster_on else self.heading_ref.heading_rad, t_s)
        # the transit (mission.transit_s): at the surface, with GPS, whatever the item's depth, until the vehicle
        # has had its straight leg (release_transit) or for transit_max_s at most
        if r.surface_hold and t_s >= r.t_start_s + self.mcfg.transit_max_s:
            r.surface_hold = False
        depth_target = 0.0 if r.surface_hold else r.depth_target_m
        depth_ref, _ = self.depth_ref.update(depth_target, t_s)
        # by position (t_s, heading_ref_rad, depth_ref_m, thruster_on, heading_ref_rate_radps, active_waypoint,
        # distance_to_waypoint_m, thruster_rpm_setpoint): keywords cost half as much again, at every sample
        ref = GuidanceReference(t_s, heading, depth_ref, thruster_on, rate, it.seq, dist, r.speed_setpoint_rpm)
        override = None if thruster_on else self._stopped_override
        return MissionOutput(t_s, self.state, ref, override, it.seq)


def _compensation(g: GuidanceConfig) -> CurrentCompensation:
    mode = {(False, False): "none", (True, False): "crab", (False, True): "ilos", (True, True): "crab+ilos"}[
        (g.current_feedforward, g.integral_los)]
    return CurrentCompensation(mode, g.lookahead_m, g.ilos_gain, g.ilos_limit_m,
                               g.current_std_max_mps, g.turn_speed_mps, g.ilos_band_m)


@dataclass
class MissionLog:
    """Collects a run's transitions and item reports from successive outputs (for tools and tests)."""

    transitions: list[Transition] = field(default_factory=list)
    reports: list[ItemReport] = field(default_factory=list)

    def add(self, out: MissionOutput) -> None:
        self.transitions.extend(out.transitions)
        self.reports.extend(out.reports)


def mission_summary(mission: Mission, log: MissionLog, warnings: list[MissionIssue] | tuple[MissionIssue, ...] = ()
                    ) -> dict[str, object]:
    """The mission's outcome, JSON-ready: the final state, every item finished (when, how, the closest
    approach), the items not reached, the transitions with their reasons (tools and reports read it)."""
    return {
        "final_state": mission.state.name,
        "warnings": [str(w) for w in warnings],
        "items": [{"seq": r.seq, "command": command_name(r.command), "outcome": r.outcome, "t_s": round(r.t_s, 2),
                   "closest_m": None if not math.isfinite(r.closest_m) else round(r.closest_m, 2),
                   "acceptance_radius_m": None if not math.isfinite(r.acceptance_radius_m)
                   else r.acceptance_radius_m} for r in log.reports],
        "not_reached": [it.seq for it in mission.items[len(log.reports):]],
        "transitions": [{"t_s": round(t.t_s, 2), "from": t.from_state.name, "to": t.to_state.name,
                         "reason": t.reason} for t in log.transitions],
    }
