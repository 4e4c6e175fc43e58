"""A U-turn for a crossing too short for its two fillets: one flyable loop outside the pattern, at the full radius.

Two corners turning the same way with a short leg between them (a lawnmower's crossing) need ``T_a + T_b`` of
that leg for their fillets (``app.guidance.fillet``; 2 R at two 90 deg corners). A shorter crossing shrinks both
arcs, and the vehicle, held to the rate limit, cannot fly them: downstream it is carried out of the turn and does
not come back before the next line. Instead such a crossing is flown as a loop of the full radius ``R``:

- the leg into corner ``a`` is flown straight to ``a`` (no fillet there: the line is flown to its end);
- from ``a`` on the leg in's course, an arc of ``R`` turning the other way (out, away from the turn), an arc of
  ``R`` the way of the turn (back, through more than 180 deg), and an arc of ``R`` the other way again, which
  ends at ``b`` on the leg out's course: tangent throughout (each arc meets the next at the midpoint of their
  centres, 2 R apart);
- the leg out of ``b`` is flown straight from ``b``.

That is the Dubins path of the CCC family (for a right U-turn L R L), the shortest of radius ``R`` between the
two poses when they are closer than the circles of the CSC words allow. Its centres: ``c1`` at ``R`` from ``a``
to the side away from the turn, ``c3`` likewise from ``b``, ``c2`` at ``2 R`` from both (of its two places the one
giving the shorter loop: beyond the corners, outside the pattern). It exists while ``|c1 c3| <= 4 R``; the outer
arcs are kept within 90 deg (a loop that would need more is not planned: the check then warns as before).

Reached: corner ``a`` as a waypoint (the line is flown through it: within the acceptance radius, or its square
line passed); corner ``b`` when the loop's last arc ends (the line through its centre and ``b`` passed),
"reached" when the vehicle came within the acceptance radius of ``b``. Both points are on the path flown.

The arcs are kept as ``Fillet``s (each under 180 deg: the middle arc in two halves), so the log's arc lines and
the per-leg figures take them as they take fillets. ``offset_from_plan_m`` is the loop's largest distance from the
planned polyline: what the loop needs, against which the plan's largest distance is read. Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from app.guidance.fillet import Fillet, PathPoint, _ArcFrame, _on_arc, course_rad, turn_of

MAX_OUTER_RAD = 0.5 * math.pi  # the arcs out and onto: a loop that needs more is not planned
_TWO_PI = 2.0 * math.pi
Point = tuple[float, float]


@dataclass(frozen=True, slots=True)
class UTurn:
    """The loop from corner ``start_ne`` (``a``) to corner ``end_ne`` (``b``). ``direction`` is the corners' turn
    (+1 right); the arcs in order: out (turning ``-direction``), back (two halves, ``direction``), onto the next
    leg (``-direction``)."""

    start_ne: Point
    end_ne: Point
    course_in_rad: float  # the leg into a's
    course_out_rad: float  # the leg out of b's
    radius_m: float
    direction: float
    arcs: tuple[Fillet, ...]
    length_m: float
    offset_from_plan_m: float  # the largest distance of the loop from the planned polyline (prev-a-b-next)


def _unit(course: float) -> Point:
    return (math.cos(course), math.sin(course))


def _bearing(c: Point, p: Point) -> float:
    return math.atan2(p[1] - c[1], p[0] - c[0])


def _arc(center: Point, radius_m: float, start: Point, course_from: float, sign: float, sweep: float) -> Fillet:
    """An arc of ``sweep`` (rad, under pi) turning ``sign`` from ``start`` on ``course_from``, as a ``Fillet``: its
    corner where the tangents at its two ends meet."""
    b0 = _bearing(center, start)
    b1 = b0 + sign * sweep
    end = (center[0] + radius_m * math.cos(b1), center[1] + radius_m * math.sin(b1))
    tangent = radius_m * math.tan(0.5 * sweep)
    u = _unit(course_from)
    corner = (start[0] + tangent * u[0], start[1] + tangent * u[1])
    course_to = math.atan2(math.sin(course_from + sign * sweep), math.cos(course_from + sign * sweep))
    return Fillet(corner_ne=corner, center_ne=center, radius_m=radius_m, turn_rad=sign * sweep, tangent_m=tangent,
                  in_ne=start, out_ne=end, course_in_rad=course_from, course_out_rad=course_to)


def _segment_distance(p: Point, a: Point, b: Point) -> float:
    dn, de = b[0] - a[0], b[1] - a[1]
    l2 = dn * dn + de * de
    s = 0.0 if l2 < 1e-12 else min(1.0, max(0.0, ((p[0] - a[0]) * dn + (p[1] - a[1]) * de) / l2))
    return math.hypot(p[0] - (a[0] + s * dn), p[1] - (a[1] + s * de))


def _offset_from(arcs: Sequence[Fillet], polyline: Sequence[Point], step_rad: float = math.radians(1.0)) -> float:
    """The largest distance of the arcs from the polyline, sampled every ``step_rad`` of each arc (at most 1 cm
    short of the true largest for a radius under 600 m: R (1 - cos(step / 2)))."""
    worst = 0.0
    for f in arcs:
        b0 = _bearing(f.center_ne, f.in_ne)
        n = max(1, math.ceil(abs(f.turn_rad) / step_rad))
        for k in range(n + 1):
            b = b0 + f.turn_rad * k / n
            p = (f.center_ne[0] + f.radius_m * math.cos(b), f.center_ne[1] + f.radius_m * math.sin(b))
            worst = max(worst, min(_segment_distance(p, polyline[i], polyline[i + 1])
                                   for i in range(len(polyline) - 1)))
    return worst


def make_uturn(prev_ne: Point, a_ne: Point, b_ne: Point, next_ne: Point, radius_m: float) -> UTurn | None:
    """The loop of ``radius_m`` from ``a_ne`` (on the course prev -> a) to ``b_ne`` (on the course b -> next), or
    None: the corners turn opposite ways (or not at all), the CCC path does not exist at this radius, or its arcs
    out or onto would turn more than ``MAX_OUTER_RAD``."""
    ta, tb = turn_of(prev_ne, a_ne, b_ne), turn_of(a_ne, b_ne, next_ne)
    if ta == 0.0 or tb == 0.0 or (ta > 0.0) != (tb > 0.0) or not radius_m > 0.0:
        return None
    d = 1.0 if ta > 0.0 else -1.0
    r = radius_m
    chi_in, chi_out = course_rad(prev_ne, a_ne), course_rad(b_ne, next_ne)
    ua, ub = _unit(chi_in - d * 0.5 * math.pi), _unit(chi_out - d * 0.5 * math.pi)  # to the side away from the turn
    c1 = (a_ne[0] + r * ua[0], a_ne[1] + r * ua[1])
    c3 = (b_ne[0] + r * ub[0], b_ne[1] + r * ub[1])
    dist = math.dist(c1, c3)
    if not (1e-9 < dist <= 4.0 * r):
        return None
    h = math.sqrt(max(0.0, 4.0 * r * r - 0.25 * dist * dist))
    mid = (0.5 * (c1[0] + c3[0]), 0.5 * (c1[1] + c3[1]))
    perp = (-(c3[1] - c1[1]) / dist, (c3[0] - c1[0]) / dist)
    best: tuple[float, float, float, Point] | None = None
    for side in (1.0, -1.0):
        c2 = (mid[0] + side * h * perp[0], mid[1] + side * h * perp[1])
        t1 = (0.5 * (c1[0] + c2[0]), 0.5 * (c1[1] + c2[1]))
        t2 = (0.5 * (c2[0] + c3[0]), 0.5 * (c2[1] + c3[1]))
        s1 = (-d * (_bearing(c1, t1) - _bearing(c1, a_ne))) % _TWO_PI
        s2 = (d * (_bearing(c2, t2) - _bearing(c2, t1))) % _TWO_PI
        s3 = (-d * (_bearing(c3, b_ne) - _bearing(c3, t2))) % _TWO_PI
        if best is None or s1 + s2 + s3 < sum(best[:3]):
            best = (s1, s2, s3, c2)
    assert best is not None
    s1, s2, s3, c2 = best
    if s1 > MAX_OUTER_RAD or s3 > MAX_OUTER_RAD:
        return None
    arc1 = _arc(c1, r, a_ne, chi_in, -d, s1)
    arc2a = _arc(c2, r, arc1.out_ne, arc1.course_out_rad, d, 0.5 * s2)
    arc2b = _arc(c2, r, arc2a.out_ne, arc2a.course_out_rad, d, 0.5 * s2)
    arc3 = _arc(c3, r, arc2b.out_ne, arc2b.course_out_rad, -d, s3)
    arcs = (arc1, arc2a, arc2b, arc3)
    return UTurn(start_ne=a_ne, end_ne=b_ne, course_in_rad=chi_in, course_out_rad=chi_out, radius_m=r,
                 direction=d, arcs=arcs, length_m=r * (s1 + s2 + s3),
                 offset_from_plan_m=_offset_from(arcs, (prev_ne, a_ne, b_ne, next_ne)))


def loop_courses(u: UTurn) -> tuple[float, float]:
    """(first course, signed turn) spanning every course the loop flies: the middle arc's (it holds the outer
    arcs' courses too), for the radius the flow needs over them (``fillet.turn_radius_m``)."""
    return u.arcs[1].course_in_rad, u.arcs[1].turn_rad + u.arcs[2].turn_rad


def plan_uturn(prev_ne: Point, a_ne: Point, b_ne: Point, next_ne: Point, radius_a_m: float, radius_b_m: float,
               radius_over: Callable[[float, float], float], *, force: bool = False) -> UTurn | None:
    """The loop for the crossing a -> b when its two fillets do not fit on it (``T_a + T_b`` > the leg, the arcs of
    ``radius_a_m`` and ``radius_b_m``), else None (the fillets fly it). Its radius: the larger of the corners',
    then what the flow needs over the loop's own courses (``radius_over(course_from, turn)``), grown until the loop
    built with it covers its need (the courses widen with the radius; at most 4 rounds, each taking the larger).
    ``force``: the loop whether or not the fillets would fit (one decided before, rebuilt for the flow now)."""
    ta, tb = turn_of(prev_ne, a_ne, b_ne), turn_of(a_ne, b_ne, next_ne)
    if ta == 0.0 or tb == 0.0 or (ta > 0.0) != (tb > 0.0):
        return None
    need = radius_a_m * math.tan(0.5 * min(abs(ta), math.radians(179.0))) + radius_b_m * math.tan(
        0.5 * min(abs(tb), math.radians(179.0)))
    if need <= math.dist(a_ne, b_ne) and not force:
        return None
    r = max(radius_a_m, radius_b_m)
    u = make_uturn(prev_ne, a_ne, b_ne, next_ne, r)
    for _ in range(4):
        if u is None:
            return None
        r_need = radius_over(*loop_courses(u))
        if r_need <= u.radius_m + 1e-6:
            break
        u = make_uturn(prev_ne, a_ne, b_ne, next_ne, r_need)
    return u


class LoopLeg:
    """The leg to ``b`` flown as the loop (``UTurn``): its arcs in order, each ending past the line through its
    centre square to its end course; the leg ends (``PathPoint.reached``) when the last one does. The same face as
    ``FilletLeg`` for the mission (``locate``, ``exit_midpoint_ne``: here the point aimed at, ``b``); each arc's
    constants computed once, here."""

    exit = None  # no fillet at its end: the loop ends on the next leg's line, at b
    reach_on_path = True  # the leg ends when the loop's last arc does

    def __init__(self, uturn: UTurn) -> None:
        self.uturn = uturn
        self.start_ne, self.waypoint_ne = uturn.start_ne, uturn.end_ne
        self._frames = tuple(_ArcFrame.of(f, f.course_out_rad) for f in uturn.arcs)
        self._k = 0
        self.segment = "loop_arc"
        self.exit_midpoint_ne: Point | None = uturn.end_ne

    def locate(self, north_m: float, east_m: float) -> PathPoint:
        frames, k = self._frames, self._k
        last = len(frames) - 1
        while True:
            a = frames[k]
            passed = (north_m - a.center_n) * a.cos_line + (east_m - a.center_e) * a.sin_line >= 0.0
            if passed and k < last:
                k += 1
                self._k = k
                continue
            return _on_arc(a, north_m, east_m, "loop_arc", passed)
