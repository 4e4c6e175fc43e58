"""Fillet turns: each corner of a plan flown as a circular arc tangent to both legs, begun before the corner.

Geometry on NED positions (m), courses in rad clockwise from north. At a corner ``c`` between the leg in
(course ``chi_in``) and the leg out (``chi_out``), the turn is ``delta = ssa(chi_out - chi_in)`` (positive:
to the right, clockwise). An arc of radius ``R`` tangent to both legs touches them at the tangent length
``T = R tan(|delta| / 2)`` before and after the corner; its centre lies on the bisector, ``R / cos(delta/2)``
from the corner. The arc's midpoint is the point of the path nearest the corner, ``R (1/cos(delta/2) - 1)``
from it and ``R (1 - cos(delta/2))`` from either leg's line (0.29 R at a 90 deg corner).

Turn radius from the heading-rate limit ``omega`` and the flow (``turn_radius_m``): to hold a circle fixed
over the ground while the water moves with the current ``c``, the heading must turn at

    psi_dot = (W + c_par)^2 / (R W),   W = sqrt(U^2 - c_perp^2)

on the course ``chi`` (``U`` the speed through the water, ``c_par`` and ``c_perp`` the current along and
across the course). The radius is the smallest for which that stays within ``omega`` over every course the
arc flies, times a margin (headroom for the cross-track loop). With no current: ``U / omega``; the worst
course is straight downstream, ``(U + |c|)^2 / (U omega)``.

Reached: a corner flown as a fillet is reached when the vehicle passes the line through the arc's centre and
its midpoint (the bisector); the mission then goes on to the next leg, whose path begins with the second half
of the same arc. ``FilletLeg`` is one leg's path: [the second half of the entry arc] + the straight part +
[the first half of the exit arc], followed by line-of-sight steering (``psi = chi_path - atan(y / Delta)``, y
the cross-track offset from the path, positive to its right). Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, NamedTuple

from drivers.vocab.messages import ssa

MIN_TURN_RAD = math.radians(1.0)  # a corner turning less than this is flown straight through (no arc)
MAX_TURN_RAD = math.radians(179.0)  # a reversal has no tangent arc (T grows without bound): capped here
COURSE_STEP_RAD = math.radians(2.0)  # the courses of an arc are sampled this finely for the radius
_TWO_PI = 2.0 * math.pi  # ssa's, inlined in the per-sample arc geometry


@dataclass(frozen=True, slots=True)
class Fillet:
    """The arc at one corner. ``turn_rad`` signed (positive: right, clockwise seen from above)."""

    corner_ne: tuple[float, float]
    center_ne: tuple[float, float]
    radius_m: float
    turn_rad: float
    tangent_m: float  # distance from the corner to either tangent point
    in_ne: tuple[float, float]  # tangent point on the leg in (the arc begins)
    out_ne: tuple[float, float]  # tangent point on the leg out (the arc ends)
    course_in_rad: float
    course_out_rad: float

    @property
    def direction(self) -> float:
        """+1 for a right (clockwise) turn, -1 for a left one."""
        return 1.0 if self.turn_rad >= 0.0 else -1.0

    @property
    def midpoint_ne(self) -> tuple[float, float]:
        """The arc's midpoint: where the corner counts as reached."""
        bis = self.course_in_rad + 0.5 * self.turn_rad - self.direction * 0.5 * math.pi  # centre -> midpoint
        return (self.center_ne[0] + self.radius_m * math.cos(bis), self.center_ne[1] + self.radius_m * math.sin(bis))

    @property
    def course_mid_rad(self) -> float:
        return ssa(self.course_in_rad + 0.5 * self.turn_rad)

    @property
    def offset_from_legs_m(self) -> float:
        """The arc's largest distance from the planned polyline (at its midpoint)."""
        return self.radius_m * (1.0 - math.cos(0.5 * self.turn_rad))


def course_rad(a_ne: tuple[float, float], b_ne: tuple[float, float]) -> float:
    return math.atan2(b_ne[1] - a_ne[1], b_ne[0] - a_ne[0])


def turn_of(prev_ne: tuple[float, float], corner_ne: tuple[float, float], next_ne: tuple[float, float]) -> float:
    """Signed turn at ``corner_ne`` (rad, positive right); 0 for a degenerate leg."""
    if math.dist(prev_ne, corner_ne) < 1e-6 or math.dist(corner_ne, next_ne) < 1e-6:
        return 0.0
    return ssa(course_rad(corner_ne, next_ne) - course_rad(prev_ne, corner_ne))


def tangent_length_m(turn_rad: float, radius_m: float) -> float:
    """Distance from the corner to the tangent points of an arc of ``radius_m`` (0 below ``MIN_TURN_RAD``)."""
    a = abs(turn_rad)
    if a < MIN_TURN_RAD:
        return 0.0
    return radius_m * math.tan(0.5 * min(a, MAX_TURN_RAD))


def _heading_rate_need(course: float, speed_mps: float, current_north_mps: float,
                       current_east_mps: float) -> float:
    """(W + c_par)^2 / W on ``course``: the heading rate times R a ground circle needs there (m/s)."""
    c_par = current_north_mps * math.cos(course) + current_east_mps * math.sin(course)
    c_perp = -current_north_mps * math.sin(course) + current_east_mps * math.cos(course)
    w2 = speed_mps * speed_mps - c_perp * c_perp
    if w2 <= 1e-6:
        return math.inf  # the current across the course is as fast as the vehicle: no circle holds
    w = math.sqrt(w2)
    return (w + c_par) ** 2 / w


def turn_radius_m(speed_through_water_mps: float, rate_limit_degps: float, *, current_north_mps: float = 0.0,
                  current_east_mps: float = 0.0, course_from_rad: float | None = None, turn_rad: float = 0.0,
                  margin: float = 1.0) -> float:
    """Radius of the ground circle the heading-rate limit allows (module docstring), times ``margin``.

    With ``course_from_rad`` the arc's courses are ``course_from_rad`` to ``course_from_rad + turn_rad`` only;
    without, every course (the current's direction unknown relative to the arc: the downstream worst case).
    """
    if not (speed_through_water_mps > 0.0 and rate_limit_degps > 0.0):
        raise ValueError(f"turn radius needs a positive speed and rate: {speed_through_water_mps} m/s, "
                         f"{rate_limit_degps} deg/s")
    omega = math.radians(rate_limit_degps)
    vc = math.hypot(current_north_mps, current_east_mps)
    if course_from_rad is None or vc == 0.0:
        if vc >= speed_through_water_mps:
            return math.inf
        need = (speed_through_water_mps + vc) ** 2 / speed_through_water_mps
    else:
        n = max(1, math.ceil(abs(turn_rad) / COURSE_STEP_RAD))
        need = max(_heading_rate_need(course_from_rad + turn_rad * k / n, speed_through_water_mps,
                                      current_north_mps, current_east_mps) for k in range(n + 1))
    return margin * need / omega


def leg_start_m(entry_tangent_m: float = 0.0, *, from_rest: bool = False, restart_straight_m: float = 0.0) -> float:
    """How much of a leg its start takes before the arc at its end may begin: the entry arc's tangent, or, for a
    leg flown from rest (after a stop, or the launch; no entry arc), the straight ``restart_straight_m`` kept so
    the arc does not begin where the vehicle stopped (it gathers way and takes the line first)."""
    if entry_tangent_m > 0.0:
        return entry_tangent_m
    return restart_straight_m if from_rest else 0.0


def make_fillet(prev_ne: tuple[float, float], corner_ne: tuple[float, float], next_ne: tuple[float, float],
                radius_m: float, max_tangent_m: float = math.inf) -> Fillet | None:
    """The arc at ``corner_ne``; its tangent length capped at ``max_tangent_m`` (the radius shrinks to fit).
    None when the corner turns less than ``MIN_TURN_RAD`` (flown straight through) or a leg is degenerate."""
    delta = turn_of(prev_ne, corner_ne, next_ne)
    if abs(delta) < MIN_TURN_RAD or not (radius_m > 0.0):
        return None
    half = 0.5 * min(abs(delta), MAX_TURN_RAD)
    tangent = radius_m * math.tan(half)
    if tangent > max_tangent_m:
        tangent = max(max_tangent_m, 0.0)
        radius_m = tangent / math.tan(half)
    if radius_m < 1e-3:
        return None
    chi_in, chi_out = course_rad(prev_ne, corner_ne), course_rad(corner_ne, next_ne)
    d = 1.0 if delta > 0.0 else -1.0
    in_ne = (corner_ne[0] - tangent * math.cos(chi_in), corner_ne[1] - tangent * math.sin(chi_in))
    out_ne = (corner_ne[0] + tangent * math.cos(chi_out), corner_ne[1] + tangent * math.sin(chi_out))
    side = chi_in + d * 0.5 * math.pi  # from the arc's start toward the centre
    center = (in_ne[0] + radius_m * math.cos(side), in_ne[1] + radius_m * math.sin(side))
    return Fillet(corner_ne=corner_ne, center_ne=center, radius_m=radius_m, turn_rad=d * 2.0 * half,
                  tangent_m=tangent, in_ne=in_ne, out_ne=out_ne, course_in_rad=chi_in, course_out_rad=chi_out)


_NUM = r"(-?[\d.]+)"
_ARC_TEXT = re.compile(rf"^mission: item (\d+) (loop )?arc R {_NUM} m corner {_NUM},{_NUM} in {_NUM},{_NUM} "
                       rf"out {_NUM},{_NUM}$")


def arc_text(seq: int, arc: Fillet, *, loop: bool = False) -> str:
    """The log's line for the arc flown at item ``seq``'s corner (the recorder writes it after the item's outcome):
    its radius and its corner, tangent point in and tangent point out (north, east m on the mission's tangent
    plane), to the centimetre. ``parse_arc_text`` reads it back; the corner's legs through the tangent points with
    the radius give the same arc again (``tools.analysis.legs.logged_arcs``). ``loop``: one arc of the loop flown
    to item ``seq`` (``app.guidance.loop``; one line per arc, in order, its corner where the arc's end tangents
    meet), ``mission: item N loop arc R ...``."""
    (cn, ce), (i_n, i_e), (o_n, o_e) = arc.corner_ne, arc.in_ne, arc.out_ne
    kind = "loop arc" if loop else "arc"
    return (f"mission: item {seq} {kind} R {arc.radius_m:.2f} m corner {cn:.2f},{ce:.2f} in {i_n:.2f},{i_e:.2f} "
            f"out {o_n:.2f},{o_e:.2f}")


def parse_arc_text(text: str) -> tuple[int, dict[str, Any]] | None:
    """``arc_text``'s line back: (seq, {radius_m, corner_ne, in_ne, out_ne}, and ``loop: True`` for a loop's
    arc); None for any other text."""
    m = _ARC_TEXT.match(text)
    if m is None:
        return None
    v = [float(x) for x in m.groups()[2:]]
    out: dict[str, Any] = {"radius_m": v[0], "corner_ne": v[1:3], "in_ne": v[3:5], "out_ne": v[5:7]}
    if m.group(2):
        out["loop"] = True
    return int(m.group(1)), out


class PathPoint(NamedTuple):
    """The path's local geometry at the vehicle: course and cross-track offset, the segment on. A named tuple:
    one is built at every sample, in a third of a frozen dataclass's time."""

    course_rad: float  # path course at the vehicle's projection
    cross_track_m: float  # positive: right of the path
    along_track_m: float  # along the straight part from its start (arcs: NaN)
    segment: str  # "entry_arc", "straight", "exit_arc"
    reached: bool  # the exit arc's midpoint line passed (only with an exit fillet)
    straight_end_passed: bool  # past the end of the straight part (no exit fillet: the waypoint's square line)


class _ArcFrame(NamedTuple):
    """An arc's constants for ``FilletLeg.locate``, computed once per leg. On the arc, with ``r`` the vehicle's
    offset from the centre: the path course ``ssa(atan2(r_e, r_n) + direction pi/2)``, the cross-track offset
    ``direction (R - |r|)``; the segment ends past the line through the centre square to a course ``chi`` of
    the arc (``r . (cos chi, sin chi) >= 0``): the arc's end for the entry arc, its midpoint for the exit arc."""

    center_n: float
    center_e: float
    radius_m: float
    direction: float  # +1 right, -1 left (``Fillet.direction``)
    quarter_rad: float  # ``direction * 0.5 * pi``: from the radius to the path course
    cos_line: float  # cos and sin of the course ``chi`` square to the line that ends the segment
    sin_line: float

    @classmethod
    def of(cls, f: Fillet, line_course_rad: float) -> _ArcFrame:
        d = f.direction
        return cls(f.center_ne[0], f.center_ne[1], f.radius_m, d, d * 0.5 * math.pi, math.cos(line_course_rad),
                   math.sin(line_course_rad))


class FilletLeg:
    """One mission leg as a path: the entry arc's second half (if the leg starts at a filleted corner), the
    straight from its end (or ``start_ne``) to the exit arc's start (or the waypoint), the exit arc's first half
    (if the waypoint is a filleted corner). The segment only moves forward.

    Everything of the leg's geometry that does not depend on the vehicle's position (the straight's course, its
    unit vector and length, each arc's centre and turn direction, the course of the line that ends each arc,
    the exit arc's midpoint) is computed here, once per leg, by the expressions ``locate`` evaluated at every
    sample before; ``locate`` computes only what the position changes, and its results are the same bit for bit
    (``tests/unit/test_fillet_guidance.py`` flies a mission through both)."""

    def __init__(self, start_ne: tuple[float, float], waypoint_ne: tuple[float, float],
                 entry: Fillet | None = None, exit: Fillet | None = None) -> None:
        self.start_ne = start_ne
        self.waypoint_ne = waypoint_ne
        self.entry = entry
        self.exit = exit
        self.line_from_ne = entry.out_ne if entry is not None else start_ne
        self.line_to_ne = exit.in_ne if exit is not None else waypoint_ne
        self.segment = "entry_arc" if entry is not None else "straight"
        self.reach_on_path = exit is not None  # the leg ends at its exit arc's midpoint line, not at the waypoint
        n0, e0 = self.line_from_ne
        n1, e1 = self.line_to_ne
        self._n0, self._e0 = n0, e0
        self._length = length = math.hypot(n1 - n0, e1 - e0)
        # a straight of no length (the arcs meet): its course is the exit arc's, or the bearing to the waypoint,
        # which moves with the vehicle (NaN here: computed per sample)
        self._alpha = math.atan2(e1 - e0, n1 - n0) if length > 1e-9 else (
            exit.course_in_rad if exit is not None else math.nan)
        self._cos_a, self._sin_a = math.cos(self._alpha), math.sin(self._alpha)
        self._entry = _ArcFrame.of(entry, entry.course_out_rad) if entry is not None else None
        self._exit = _ArcFrame.of(exit, exit.course_mid_rad) if exit is not None else None
        self.exit_midpoint_ne: tuple[float, float] | None = exit.midpoint_ne if exit is not None else None

    @property
    def line_length_m(self) -> float:
        return math.dist(self.line_from_ne, self.line_to_ne)

    def locate(self, north_m: float, east_m: float) -> PathPoint:
        """Advance the segment as its end lines are passed, and give the geometry on the present one."""
        segment = self.segment
        if segment == "entry_arc":
            a = self._entry
            assert a is not None
            if (north_m - a.center_n) * a.cos_line + (east_m - a.center_e) * a.sin_line >= 0.0:  # its end passed
                self.segment = segment = "straight"
            else:
                return _on_arc(a, north_m, east_m, "entry_arc", False)
        if segment == "straight":
            length = self._length
            alpha, ca, sa = self._alpha, self._cos_a, self._sin_a
            if alpha != alpha:  # NaN: a straight of no length to the waypoint, the bearing to it from here
                alpha = course_rad((north_m, east_m), self.waypoint_ne)
                ca, sa = math.cos(alpha), math.sin(alpha)
            rn, re = north_m - self._n0, east_m - self._e0
            s = rn * ca + re * sa
            if self._exit is None or not s >= length:
                y = -rn * sa + re * ca
                return PathPoint(alpha, y, s, "straight", False, s >= length)
            self.segment = "exit_arc"
        a = self._exit
        assert a is not None
        reached = (north_m - a.center_n) * a.cos_line + (east_m - a.center_e) * a.sin_line >= 0.0  # midpoint line
        return _on_arc(a, north_m, east_m, "exit_arc", reached)


def _on_arc(a: _ArcFrame, north_m: float, east_m: float, segment: str, reached: bool) -> PathPoint:
    """The path point on an arc (``_ArcFrame``): the course at the projection, the cross-track offset (right +)."""
    rn, re = north_m - a.center_n, east_m - a.center_e
    rho = math.hypot(rn, re)
    phi = math.atan2(re, rn)
    return PathPoint((phi + a.quarter_rad + math.pi) % _TWO_PI - math.pi, a.direction * (a.radius_m - rho),
                     math.nan, segment, reached, segment == "exit_arc")
