"""Legs long enough for their fillets: the plan check that knows the turn radius.

A plan is a chain of path nodes (NED points in item order, the launch point first when known). A node flown
through (a waypoint without a stop, followed by another point) is a corner whose fillet begins its tangent
length ``T = R tan(|delta| / 2)`` before the corner and ends ``T`` after it (``app.guidance.fillet``). The leg
from node a to node b must hold both ends' tangents: ``L >= T_a + T_b``. A shorter leg is reported at the
item ending it, with the shortest leg that works (``shortest_m = T_a + T_b``); the guidance would then shrink
both fillets to share the leg, turning faster than the rate limit allows and overshooting the arc. A leg from
a node not flown through (a stop, the launch) starts from rest: it keeps ``restart_straight_m`` of straight
before its end's arc (``guidance.restart_straight_m``), so ``L >= restart_straight_m + T_b``.

The radius at each corner: ``turn_radius_m`` for the node's planned speed through the water and the current,
either a known vector (the arc's own courses) or a speed in an unknown direction (the downstream worst case).
Pure.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from app.guidance.fillet import course_rad, leg_start_m, tangent_length_m, turn_of, turn_radius_m


@dataclass(frozen=True, slots=True)
class PathNode:
    seq: int  # the item (-1: the launch point)
    north_m: float
    east_m: float
    through: bool  # flown through without a stop: a corner when it has nodes on both sides
    speed_mps: float  # speed through the water planned at this node


@dataclass(frozen=True, slots=True)
class CornerPlan:
    seq: int
    turn_rad: float
    radius_m: float
    tangent_m: float


@dataclass(frozen=True, slots=True)
class LegShortfall:
    """The leg ending at item ``seq`` is too short for the fillets at its ends."""

    seq: int
    from_seq: int  # -1: the launch point
    leg_m: float
    shortest_m: float  # the shortest leg that holds both fillets
    tangent_start_m: float  # the entry arc's tangent, or the straight kept after a stop
    tangent_end_m: float
    from_rest: bool = False  # the leg starts at a stop or the launch (tangent_start_m: the straight kept)

    def text(self) -> str:
        frm = "the launch point" if self.from_seq < 0 else f"item {self.from_seq}"
        start = (f"{self.tangent_start_m:.0f} m of straight from rest" if self.from_rest and self.tangent_start_m > 0.0
                 else f"{self.tangent_start_m:.0f} m after the turn at its start")
        return (f"the leg from {frm} is {self.leg_m:.0f} m, shorter than the {self.shortest_m:.0f} m its turns need "
                f"({start}, {self.tangent_end_m:.0f} m before the one at its end)")


def corner_plans(nodes: Sequence[PathNode], rate_limit_degps: float, margin: float, *,
                 current_ne_mps: tuple[float, float] | None = None, current_any_mps: float = 0.0
                 ) -> list[CornerPlan | None]:
    """Per node: its fillet's radius and tangent length, or None where it is not a corner."""
    out: list[CornerPlan | None] = []
    for i, nd in enumerate(nodes):
        if not (nd.through and 0 < i < len(nodes) - 1):
            out.append(None)
            continue
        a, c, b = nodes[i - 1], nd, nodes[i + 1]
        pa, pc, pb = (a.north_m, a.east_m), (c.north_m, c.east_m), (b.north_m, b.east_m)
        delta = turn_of(pa, pc, pb)
        if current_ne_mps is not None:
            r = turn_radius_m(nd.speed_mps, rate_limit_degps, current_north_mps=current_ne_mps[0],
                              current_east_mps=current_ne_mps[1], course_from_rad=course_rad(pa, pc),
                              turn_rad=delta, margin=margin)
        else:
            r = turn_radius_m(nd.speed_mps, rate_limit_degps, current_north_mps=current_any_mps, margin=margin)
        out.append(CornerPlan(nd.seq, delta, r, tangent_length_m(delta, r)))
    return out


def leg_shortfalls(nodes: Sequence[PathNode], rate_limit_degps: float, margin: float, *,
                   current_ne_mps: tuple[float, float] | None = None, current_any_mps: float = 0.0,
                   restart_straight_m: float = 0.0) -> list[LegShortfall]:
    """Every leg shorter than the tangents at its two ends, or than the straight from rest and the tangent at its
    end (module docstring), in item order."""
    plans = corner_plans(nodes, rate_limit_degps, margin, current_ne_mps=current_ne_mps,
                         current_any_mps=current_any_mps)
    out = []
    for i in range(1, len(nodes)):
        a, b = nodes[i - 1], nodes[i]
        tb = plans[i].tangent_m if plans[i] is not None else 0.0  # type: ignore[union-attr]
        from_rest = not a.through and tb > 0.0  # no arc at its start: a stop or the launch, then a turn
        t_entry = plans[i - 1].tangent_m if plans[i - 1] is not None else 0.0  # type: ignore[union-attr]
        ta = leg_start_m(t_entry, from_rest=from_rest, restart_straight_m=restart_straight_m)
        leg = math.hypot(b.north_m - a.north_m, b.east_m - a.east_m)
        if ta + tb > leg:
            out.append(LegShortfall(b.seq, a.seq, leg, ta + tb, ta, tb, from_rest))
    return out
