"""The paper's experiments as seeded, in-process scenarios (the table: docs/campaigns.md).

A ``Scenario`` is data: initial state, environment, an open-loop actuator schedule or a mission, the
filter's initial values and when GPS may be used. ``sim/harness.py`` flies it. Later capabilities add
to the same format (waypoints, depth, initial filter values, GPS availability are already fields).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from app.config import CONFIG_DIR, Config, profile_path, read_toml
from app.config import replace as config_replace
from app.mission import MissionError, MissionResult, fillet_loops, project, validate_mission
from app.vehicle_model import steady_surge_speed_mps
from drivers.vocab.geo import Origin
from drivers.vocab.messages import MissionItem
from sim.nldm import Nldm, X


@dataclass(frozen=True)
class InitialState:
    north_m: float = 0.0
    east_m: float = 0.0
    depth_m: float = 0.0
    heading_deg: float = 0.0
    u_mps: float = 1.9
    rpm: float = 500.0


@dataclass(frozen=True)
class NavInit:
    """What the estimators are told at the start (they are never told the truth after that)."""

    current_speed_mps: float | None = None  # None: the scenario's true mean speed
    current_dir_deg: float | None = None  # None: the scenario's true direction (identified beforehand)
    # the std the filters start the current speed with: None for a guess (the config's p0); a number for a
    # current identified before the mission (the circle manoeuvre's standard error)
    current_speed_std_mps: float | None = None
    position_error_m: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class Schedule:
    """Open-loop actuator schedule: piecewise-constant segments (t_start_s, rudder_rad, rpm)."""

    segments: tuple[tuple[float, float, float], ...]

    def at(self, t_s: float) -> tuple[float, float]:
        """The segment in force at ``t_s``: the one before the first that starts after it (none yet: zeros)."""
        i = bisect_right(self._start_max, t_s)
        return self._values[i - 1] if i else (0.0, 0.0)

    @cached_property
    def _start_max(self) -> tuple[float, ...]:
        # the running maximum of the starts: its first entry after t is the first start after t, sorted or not
        out: list[float] = []
        for t0, _, _ in self.segments:
            out.append(max(t0, out[-1]) if out else t0)
        return tuple(out)

    @cached_property
    def _values(self) -> tuple[tuple[float, float], ...]:
        return tuple((d, n) for _, d, n in self.segments)

    def arrays(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        starts = np.array([s[0] for s in self.segments])
        idx = np.clip(np.searchsorted(starts, t_s, side="right") - 1, 0, len(starts) - 1)
        rud = np.array([s[1] for s in self.segments])[idx]
        rpm = np.array([s[2] for s in self.segments])[idx]
        before = t_s < starts[0]
        rud[before] = 0.0
        rpm[before] = 0.0
        return rud, rpm


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration_s: float
    initial: InitialState = InitialState()
    current_speed_mps: float = 0.2
    current_dir_deg: float = 100.0
    sea_state: int = 2
    schedule: Schedule | None = None  # open loop; None: a mission flies it (waypoints)
    depth_m: float = 0.0  # depth the planes hold (open loop) or the mission's default depth
    waypoints: tuple[MissionItem, ...] = ()
    nav_init: NavInit = NavInit()
    # GPS may be used only inside these (t_start_s, t_end_s) windows; None: whenever at the surface
    gps_windows: tuple[tuple[float, float], ...] | None = None
    paper: str = ""
    extra: dict[str, float] = field(default_factory=dict)
    # config profiles (config/profiles) the mission is flown with, over the run's config: the paper's scenarios
    # fly the paper's guidance (PAPER_GUIDANCE); a user's plan (plan_scenario) flies the app's own
    profiles: tuple[str, ...] = ()

    def with_overrides(self, *, duration_s: float | None = None, current_speed_mps: float | None = None,
                       current_dir_deg: float | None = None, rpm: float | None = None,
                       rudder_deg: float | None = None) -> Scenario:
        """The same scenario with the command-line overrides of ``hrc-auv simulate`` applied."""
        sc = self
        if duration_s is not None:
            sc = replace(sc, duration_s=duration_s)
        if current_speed_mps is not None:
            sc = replace(sc, current_speed_mps=current_speed_mps)
        if current_dir_deg is not None:
            sc = replace(sc, current_dir_deg=current_dir_deg)
        if (rpm is not None or rudder_deg is not None) and sc.schedule is not None:
            segs = tuple(
                (t0, math.radians(rudder_deg) if rudder_deg is not None else d, rpm if rpm is not None else n)
                for t0, d, n in sc.schedule.segments
            )
            sc = replace(sc, schedule=Schedule(segs))
        if rpm is not None:
            sc = replace(sc, initial=replace(sc.initial, rpm=rpm))
        return sc

    def gps_allowed(self, t_s: float) -> bool:
        if self.gps_windows is None:
            return True
        return any(a <= t_s <= b for a, b in self.gps_windows)


# The guidance the paper flew (plain LOS, corners turned at the waypoint, no current in the law), as a config
# profile declared once in config/profiles/paper.toml: S1..S5 reproduce the paper's figures and keep it, while the
# app's defaults (and a user's plan flown with --mission) fly fillets and compensate the current. Measured on S2
# (seed 1, steering on the MA-INS): with the app's guidance the mission ends at 1428 s instead of 2410 s, the
# vehicle flies 2687 m instead of 4356 m, and the MA-INS's RMS error moves from 2.54 to 1.82 m: the paper's
# Table 6 and Fig. 16-21 would no longer be the paper's flight.
PAPER_GUIDANCE = "paper"


def mission_config(cfg: Config, scenario: Scenario) -> Config:
    """``cfg`` with the scenario's profiles layered over it: the config its mission is flown with."""
    for name in scenario.profiles:
        cfg = config_replace(cfg, read_toml(profile_path(name)))
    return cfg


def steady_turn_rate_radps(plant: Nldm, rudder_rad: float, rpm: float, settle_s: float = 120.0,
                           dt_s: float = 0.01) -> float:
    """Steady yaw rate of the plant at a constant rudder and shaft speed, in still water."""
    x0 = plant.initial_state(u_mps=steady_surge_speed_mps(plant.hydro, rpm), rpm=rpm)
    n = int(settle_s / dt_s)
    cmds = np.tile([rudder_rad, 0.0, rpm], (n, 1))
    z = np.zeros((n, 3))
    xs = plant.run(x0, cmds, z, z, dt_s)
    return float(xs[-1, X.R])


def rudder_for_turn_rate(plant: Nldm, rate_radps: float, rpm: float) -> float:
    """Invert the steady turn: the rudder that gives ``rate_radps`` (secant iterations on the plant)."""
    d0, d1 = 0.02, 0.15
    r0 = steady_turn_rate_radps(plant, d0, rpm) - rate_radps
    r1 = steady_turn_rate_radps(plant, d1, rpm) - rate_radps
    for _ in range(8):
        if abs(r1 - r0) < 1e-12:
            break
        d2 = d1 - r1 * (d1 - d0) / (r1 - r0)
        d0, r0 = d1, r1
        d1 = float(np.clip(d2, -0.5, 0.5))
        r1 = steady_turn_rate_radps(plant, d1, rpm) - rate_radps
        if abs(r1) < 1e-6:
            break
    return d1


def straight(cfg: Config) -> Scenario:
    rpm = cfg.vehicle.propeller.rpm_24v
    return Scenario(
        name="straight", description="constant rpm, zero rudder, still water", duration_s=300.0,
        initial=InitialState(rpm=rpm), current_speed_mps=0.0, current_dir_deg=0.0, sea_state=0,
        schedule=Schedule(((0.0, 0.0, rpm),)),
    )


def s1_turns_4km(cfg: Config, plant: Nldm | None = None) -> Scenario:
    """S1: 4 km of successive +-90 deg turns at 0.8 deg/s, 500 rpm, V_c 0.2 m/s to 100 deg, sea state 2.

    The rudder angle of a 0.8 deg/s steady turn is found on the plant itself (secant on the steady
    turn), so the open-loop schedule turns 90 deg per turn up to the transient of entering the turn.
    Legs: 250 m straight, then a 90 deg turn, alternating starboard and port.
    """
    plant = plant or Nldm.from_config(cfg.vehicle)
    rpm = cfg.vehicle.propeller.rpm_24v
    rate = math.radians(0.8)
    delta = rudder_for_turn_rate(plant, rate, rpm)
    u0 = 1.9
    straight_s = 250.0 / u0
    turn_s = math.radians(90.0) / rate
    segs: list[tuple[float, float, float]] = []
    t, sign, dist = 0.0, 1.0, 0.0  # dist: through the water, m
    while dist + 250.0 + u0 * turn_s < 4000.0:
        segs.append((t, 0.0, rpm))
        t += straight_s
        segs.append((t, sign * delta, rpm))
        t += turn_s
        dist += 250.0 + u0 * turn_s
        sign = -sign
    segs.append((t, 0.0, rpm))
    duration = t + (4000.0 - dist) / u0  # the last straight leg makes up the 4 km
    return Scenario(
        name="S1", description="turns-4km: successive +-90 deg turns at 0.8 deg/s (open-loop rudder)",
        duration_s=duration, initial=InitialState(rpm=rpm), current_speed_mps=0.2, current_dir_deg=100.0,
        sea_state=2, schedule=Schedule(tuple(segs)), nav_init=NavInit(current_speed_std_mps=0.02),
        paper="Fig. 13-15: VDNM vs NLDM open loop",
        extra={"turn_rudder_rad": delta},
        profiles=(PAPER_GUIDANCE,),
    )


def s3_circle(cfg: Config) -> Scenario:
    """S3: the current-identification circle: 500 rpm, rudder 0.45 rad, V_c 0.2 m/s to 30 deg."""
    rpm = cfg.mission.current_id_rpm
    rud = cfg.mission.current_id_rudder_rad
    return Scenario(
        name="S3", description="circle: constant rudder for several turns, the circles slide with the current",
        duration_s=cfg.mission.current_id_duration_s, initial=InitialState(rpm=rpm), current_speed_mps=0.2,
        current_dir_deg=30.0, sea_state=2, schedule=Schedule(((0.0, 0.0, rpm), (20.0, rud, rpm))),
        paper="Fig. 7-8, Table 3", profiles=(PAPER_GUIDANCE,),
    )


def s4_vc_init(cfg: Config, plant: Nldm | None = None) -> Scenario:
    """S4: S1's manoeuvres with the filter's current speed started at 0.1 m/s against a true 0.2."""
    base = s1_turns_4km(cfg, plant)
    return replace(base, name="S4", description="vc-init: the filter's V_c starts at 0.1 m/s, truth 0.2",
                   nav_init=NavInit(current_speed_mps=0.1), paper="Fig. 11-12: mean 0.2053 at the end")


A_TO_E_PLAN = "a_to_e.plan"  # in config/missions
# The current of S1, S2 and S5 is identified before the mission (the paper's circle): the filters start from it with
# the identification's uncertainty; the paper's Table 3 bounds that error at 10 % of the true speed.
IDENTIFIED_CURRENT = NavInit(current_speed_std_mps=0.02)


def mission_items(name_or_path: str, depth_m: float | None = None) -> tuple[MissionItem, ...]:
    """A mission file's items (``config/missions/NAME`` or a path); ``depth_m`` re-depths every item
    after the first (the first is the start, at the surface)."""
    from app.mission_files import read_mission  # pymavlink tables: not at import (scenario --help)

    path = Path(name_or_path)
    if not path.exists():
        path = CONFIG_DIR / "missions" / name_or_path
    items = read_mission(path).items
    if depth_m is not None:
        items = tuple(it if i == 0 else replace(it, depth_m=depth_m) for i, it in enumerate(items))
    return items


def s2_a_to_e(cfg: Config) -> Scenario:
    """S2: A-B-C-D-E (``config/missions/a_to_e.plan``): 900 m legs, 3.6 km, 150 deg turns at B and C and
    a 60 s full stop (thruster off) halfway between B and C, at the surface, V_c 0.2 m/s to 100 deg, sea
    state 2. Flown in closed loop: a mission controller is required (``sim.harness.MissionController``)."""
    rpm = cfg.control.thruster_rpm
    return Scenario(
        name="S2", description="a-to-e: A-B-C-D-E waypoints, hard turns at B and C, a full stop between B and C",
        duration_s=2700.0, initial=InitialState(rpm=rpm), current_speed_mps=0.2, current_dir_deg=100.0,
        sea_state=2, waypoints=mission_items(A_TO_E_PLAN), nav_init=IDENTIFIED_CURRENT, paper="Fig. 16-21, Table 6",
        profiles=(PAPER_GUIDANCE,),
    )


def s5_submerged(cfg: Config) -> Scenario:
    """S5: S2 at 5 m depth after A; the GPS (antenna under water below 0.3 m) fixes only at the start and
    after the vehicle surfaces at the end (COMPLETE drives up to the surface)."""
    base = s2_a_to_e(cfg)
    return replace(base, name="S5", description="submerged: S2 at 5 m depth, GPS only at the start and the end",
                   depth_m=5.0, waypoints=mission_items(A_TO_E_PLAN, depth_m=5.0), duration_s=2800.0,
                   paper="beyond the paper")


# the run's time added beyond the transit itself: the turn onto its leg (about 200 s after the circle, measured on
# S5 seeds 1 and 3: the heading-rate limit's 0.8 deg/s and plain LOS's overshoot onto the line), with margin
TRANSIT_TURN_S = 300.0


def with_transit(sc: Scenario, transit_s: float, cfg: Config) -> Scenario:
    """``sc`` (a mission) flown as a dive is flown: a straight surface transit of ``transit_s`` at cruise speed
    (``nav.u0_mps``) before the plan's first point, on the first leg's course, so the dive after it is the plan's
    own (S5: A-B-C-D-E at 5 m). The start (and the circle, when one is flown) moves back along the first leg by
    ``u0 transit_s``; the run is ``transit_s + TRANSIT_TURN_S`` longer. The mission holds the surface for it
    (``mission.transit_s``, set by the caller from the same value: straight leg, the turn onto it not counted) and
    the vehicle learns A at its end; after a circle the turn onto the leg takes about 200 s with the paper's
    guidance, so the vehicle passes A at the surface and dives that much later on the first leg."""
    origin = Origin(cfg.sensors.gps.origin_lat_deg, cfg.sensors.gps.origin_lon_deg)
    pts = [(it.north_m, it.east_m) for it in project(sc.waypoints, origin) if math.isfinite(it.north_m)]
    if sc.schedule is not None or len(pts) < 2:
        raise ValueError(f"scenario {sc.name}: a transit needs a mission of at least two points")
    (n0, e0), nxt = pts[0], next((q for q in pts[1:] if math.dist(q, pts[0]) > 1.0), None)
    if nxt is None:
        raise ValueError(f"scenario {sc.name}: its points do not leave the first one")
    course = math.atan2(nxt[1] - e0, nxt[0] - n0)
    back = cfg.nav.u0_mps * transit_s
    start = replace(sc.initial, north_m=n0 - back * math.cos(course), east_m=e0 - back * math.sin(course),
                    heading_deg=math.degrees(course))
    return replace(sc, initial=start, duration_s=sc.duration_s + transit_s + TRANSIT_TURN_S,
                   description=f"{sc.description}; a {transit_s:g} s surface transit before the dive")


SCENARIOS: dict[str, Callable[..., Scenario]] = {
    "straight": straight,
    "S2": s2_a_to_e,
    "a-to-e": s2_a_to_e,
    "S5": s5_submerged,
    "submerged": s5_submerged,
    "S1": s1_turns_4km,
    "turns-4km": s1_turns_4km,
    "S3": s3_circle,
    "circle": s3_circle,
    "S4": s4_vc_init,
    "vc-init": s4_vc_init,
}


def run_option_error(cfg: Config, *, seed: int | None, duration_s: float | None, current_speed_mps: float | None,
                     current_dir_deg: float | None, max_duration_s: float) -> str | None:
    """What is wrong with a run's seed, duration and current options, naming the option and its range (the
    in-process ``simulate`` and the SITL refuse the same values the same way); None when all are good."""
    if seed is not None and seed < 0:
        return f"--seed {seed}: must be 0 or more"
    if duration_s is not None and not (0.0 < duration_s <= max_duration_s):
        return f"--duration-s {duration_s}: allowed (0, {max_duration_s:g}] s"
    vmax = cfg.environment.current.max_speed_mps
    if current_speed_mps is not None and not (0.0 <= current_speed_mps <= vmax):
        return (f"--current-speed-mps {current_speed_mps}: allowed [0, {vmax:g}] m/s "
                "(environment.current.max_speed_mps, the vehicle's design limit)")
    if current_dir_deg is not None and not (-360.0 <= current_dir_deg <= 360.0):
        return f"--current-dir-deg {current_dir_deg}: allowed [-360, 360] deg"
    return None


def get_scenario(name: str, cfg: Config) -> Scenario:
    key = name if name in SCENARIOS else name.upper()
    if key not in SCENARIOS:
        raise KeyError(f"unknown scenario {name!r}; known: {', '.join(sorted(set(SCENARIOS)))}")
    return SCENARIOS[key](cfg)


def plan_scenario(base: Scenario, path: str | Path, cfg: Config) -> Scenario:
    """``base``'s environment flying the plan at ``path``: it starts at the plan's home (else its first item),
    heading down the first leg, and lasts the planned path at cruise speed with margin, plus the stops; a
    crossing the guidance flies as a loop (``app.mission.fillet_loops``: the planning current's radius) counts
    the loop's length instead of the crossing's (the lawnmower's five: 888 m each for 300 m).
    The one rule for ``hrc-auv simulate --mission`` and the SITL's ``--mission``, so both fly the same run.
    A user's plan flies the app's guidance: the base's profiles (the paper's guidance of S1..S5) are dropped.
    ``MissionError`` (a ValueError) names a refused plan or item."""
    from app.mission_files import read_mission  # (as in mission_items)

    plan = read_mission(path)
    origin = Origin(cfg.sensors.gps.origin_lat_deg, cfg.sensors.gps.origin_lon_deg)
    items, _ = validate_mission(plan.items, cfg.guidance, origin)
    pts = [(it.north_m, it.east_m) for it in items if math.isfinite(it.north_m)]
    if not pts:
        raise MissionError(-1, "waypoints", MissionResult.ERROR, "no waypoint to fly")
    start = origin.to_ned(plan.home_lat_deg, plan.home_lon_deg) if plan.has_home else pts[0]
    nxt = next((q for q in pts if math.dist(q, start) > 1.0), pts[0])
    heading = math.degrees(math.atan2(nxt[1] - start[1], nxt[0] - start[0]))
    length = sum(math.dist(a, b) for a, b in zip([start, *pts], pts, strict=False))
    if cfg.guidance.fillet_turns:
        length += sum(lp.uturn.length_m - lp.leg_m for lp in fillet_loops(plan.items, cfg.guidance, origin, start))
    duration = 1.4 * length / cfg.nav.u0_mps + sum(it.hold_s for it in items) + 300.0
    name = Path(path).name
    return replace(base, name=f"mission:{name}", description=f"{name} flown in {base.name}'s environment",
                   waypoints=plan.items, schedule=None, duration_s=duration, profiles=(),
                   initial=InitialState(north_m=start[0], east_m=start[1], heading_deg=heading,
                                        rpm=cfg.control.thruster_rpm))
