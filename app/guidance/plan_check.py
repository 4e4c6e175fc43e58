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

With ``loops``, a crossing too short for the fillets at its two corners, both turning the same way, is flown as
one loop of the full radius outside the pattern (``app.guidance.loop``): no shortfall for it, and no fillet at
either corner, so the legs beside it need no tangent there (``plan_loops``, in item order, never two in a row:
a loop's end corner does not start the next). A crossing even the loop cannot fly (corners turning opposite
ways, or a loop that would turn out more than 90 deg) is still a shortfall. Pure.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from app.guidance.fillet import course_rad, leg_start_m, tangent_length_m, turn_of, turn_radius_m
from app.guidance.loop import UTurn, plan_uturn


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


@dataclass(frozen=True, slots=True)
class LoopPlan:
    """The crossing from item ``from_seq`` to item ``seq`` flown as a loop (``uturn``): its two fillets would need
    ``fillets_m`` of its ``leg_m``."""

    seq: int
    from_seq: int
    leg_m: float
    fillets_m: float
    uturn: UTurn

    def text(self) -> str:
        u = self.uturn
        return (f"the leg from item {self.from_seq} is {self.leg_m:.0f} m, shorter than the {self.fillets_m:.0f} m "
                f"its two fillets need: flown as a loop of radius {u.radius_m:.0f} m outside it ({u.length_m:.0f} m "
                f"long, out to {u.offset_from_plan_m:.0f} m from the plan)")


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


def _radius_over(speed_mps: float, rate_limit_degps: float, margin: float,
                 current_ne_mps: tuple[float, float] | None, current_any_mps: float) -> Callable[[float, float], float]:
    def over(course_from_rad: float, turn_rad: float) -> float:
        if current_ne_mps is None:
            return turn_radius_m(speed_mps, rate_limit_degps, current_north_mps=current_any_mps, margin=margin)
        return turn_radius_m(speed_mps, rate_limit_degps, current_north_mps=current_ne_mps[0],
                             current_east_mps=current_ne_mps[1], course_from_rad=course_from_rad, turn_rad=turn_rad,
                             margin=margin)
    return over


def plan_loops(nodes: Sequence[PathNode], rate_limit_degps: float, margin: float, *,
               current_ne_mps: tuple[float, float] | None = None, current_any_mps: float = 0.0) -> list[LoopPlan]:
    """The crossings flown as loops (module docstring), in item order; each loop's radius for its courses in the
    current (known) or the downstream worst case (a speed in any direction)."""
    plans = corner_plans(nodes, rate_limit_degps, margin, current_ne_mps=current_ne_mps,
                         current_any_mps=current_any_mps)
    out: list[LoopPlan] = []
    last_end = -1
    for i in range(1, len(nodes) - 2):
        pa, pb = plans[i], plans[i + 1]
        if pa is None or pb is None or i == last_end:
            continue
        p = [(nd.north_m, nd.east_m) for nd in nodes[i - 1:i + 3]]
        over = _radius_over(nodes[i].speed_mps, rate_limit_degps, margin, current_ne_mps, current_any_mps)
        u = plan_uturn(p[0], p[1], p[2], p[3], pa.radius_m, pb.radius_m, over)
        if u is not None:
            out.append(LoopPlan(nodes[i + 1].seq, nodes[i].seq, math.dist(p[1], p[2]), pa.tangent_m + pb.tangent_m,
                                u))
            last_end = i + 1
    return out


def leg_shortfalls(nodes: Sequence[PathNode], rate_limit_degps: float, margin: float, *,
                   current_ne_mps: tuple[float, float] | None = None, current_any_mps: float = 0.0,
                   restart_straight_m: float = 0.0, loops: bool = False) -> list[LegShortfall]:
    """Every leg shorter than the tangents at its two ends, or than the straight from rest and the tangent at its
    end (module docstring), in item order. With ``loops``, the crossings ``plan_loops`` flies as loops are not
    shortfalls, and their corners need no tangent on the legs beside them."""
    plans: list[CornerPlan | None] = corner_plans(nodes, rate_limit_degps, margin, current_ne_mps=current_ne_mps,
                                                  current_any_mps=current_any_mps)
    looped: set[int] = set()  # the index of each loop's end node
    if loops:
        ends = {lp.seq for lp in plan_loops(nodes, rate_limit_degps, margin, current_ne_mps=current_ne_mps,
                                             current_any_mps=current_any_mps)}
        for i, nd in enumerate(nodes):
            if i > 0 and nd.seq in ends:
                looped.add(i)
                plans[i - 1] = plans[i] = None  # no fillet at either corner: the loop begins and ends on the legs
    out = []
    for i in range(1, len(nodes)):
        if i in looped:
            continue
        a, b = nodes[i - 1], nodes[i]
        tb = plans[i].tangent_m if plans[i] is not None else 0.0  # type: ignore[union-attr]
        from_rest = not a.through and tb > 0.0  # no arc at its start: a stop or the launch, then a turn
        t_entry = plans[i - 1].tangent_m if plans[i - 1] is not None else 0.0  # type: ignore[union-attr]
        ta = leg_start_m(t_entry, from_rest=from_rest, restart_straight_m=restart_straight_m)
        leg = math.hypot(b.north_m - a.north_m, b.east_m - a.east_m)
        if ta + tb > leg:
            out.append(LegShortfall(b.seq, a.seq, leg, ta + tb, ta, tb, from_rest))
    return out
