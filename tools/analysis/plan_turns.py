"""A plan file checked for the turns the vehicle can fly, before a dive: the legs too short for their fillets.

The same check as at upload (``app.mission.fillet_shortfalls``): each corner flown through needs its
fillet's tangent length at both sides, from the heading-rate limit, the planned speed and the current (the
identified one when given, else ``guidance.plan_current_mps`` in any direction); the plan's home, when it has
one, is the launch point. A crossing too short for its two fillets that the guidance flies as a loop
(``guidance.loop_turns``, ``app.guidance.loop``) is listed with the loop's radius, length and reach, not as
short. A library: returns the corners, the loops and the short legs, prints nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from app.config import Config
from app.guidance.plan_check import CornerPlan, LegShortfall, LoopPlan, corner_plans
from app.mission import fillet_loops, fillet_shortfalls, plan_nodes
from app.mission_files import read_mission
from drivers.vocab.geo import Origin
from tools.errors import InputError


class PlanTurnsInputError(InputError):
    """A plan file that cannot be read or checked."""


@dataclass(frozen=True, slots=True)
class PlanTurns:
    corners: list[CornerPlan]
    short_legs: list[LegShortfall]
    loops: list[LoopPlan] = field(default_factory=list)

    def lines(self) -> list[str]:
        """One line per corner (radius, tangent), per crossing flown as a loop, and per short leg (the shortest
        that works)."""
        out = [f"item {c.seq}: turn {math.degrees(c.turn_rad):+.0f} deg, fillet radius {c.radius_m:.0f} m, "
               f"tangent {c.tangent_m:.0f} m" for c in self.corners]
        out += [f"item {lp.seq}: {lp.text()}" for lp in self.loops]
        out += [f"item {s.seq}: {s.text()}: make it at least {s.shortest_m:.0f} m" for s in self.short_legs]
        return out


def check_plan_file(path: str | Path, cfg: Config, current_ne_mps: tuple[float, float] | None = None) -> PlanTurns:
    """The corners of the plan at ``path`` and its legs too short for them (module docstring)."""
    try:
        plan = read_mission(path)
    except (OSError, ValueError) as e:
        raise PlanTurnsInputError(f"plan {path}: {e}") from None
    gps = cfg.sensors.gps
    origin = Origin(gps.origin_lat_deg, gps.origin_lon_deg)
    home = origin.to_ned(plan.home_lat_deg, plan.home_lon_deg) if plan.has_home else None
    g = cfg.guidance
    nodes = plan_nodes(plan.items, origin, home, g.turn_speed_mps)
    corners = [c for c in corner_plans(nodes, g.heading_rate_limit_degps, g.turn_radius_margin,
                                       current_ne_mps=current_ne_mps, current_any_mps=g.plan_current_mps)
               if c is not None and abs(c.turn_rad) > 0.0]
    return PlanTurns(corners, fillet_shortfalls(plan.items, g, origin, home, current_ne_mps),
                     fillet_loops(plan.items, g, origin, home, current_ne_mps))
