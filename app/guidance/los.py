"""Line-of-sight waypoint guidance on NED positions, with acceptance-radius and along-track switching.

For the leg from ``p0 = (n0, e0)`` to the waypoint ``p1`` (path angle ``alpha = atan2(e1-e0, n1-n0)``):

    along-track  s = (n - n0) cos(alpha) + (e - e0) sin(alpha)
    cross-track  y = -(n - n0) sin(alpha) + (e - e0) cos(alpha)      (positive: right of the leg)
    psi_los = alpha - atan(y / Delta)                                  (Fossen, Handbook eq. 12.78)

with the lookahead ``Delta``: the vehicle heads for the point ``Delta`` ahead of its projection on
the leg. The waypoint is *reached* when the vehicle comes within the acceptance radius; it is
*passed* (and reported missed by its closest approach) when the along-track distance exceeds the leg
length, that is when the vehicle crosses the line through the waypoint square to the leg, so a
waypoint that was not hit never holds the vehicle circling back for it.
Pure: ``LineOfSight.update(north_m, east_m, t_s) -> LosOutput``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from app.config import GuidanceConfig


class LegStatus(Enum):
    TRACKING = "tracking"
    REACHED = "reached"  # within the acceptance radius
    PASSED = "passed"  # along-track beyond the waypoint without entering the radius: missed


_REACHED, _PASSED, _TRACKING = LegStatus.REACHED, LegStatus.PASSED, LegStatus.TRACKING
_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True, slots=True)
class LosOutput:
    t_s: float
    heading_rad: float  # the LOS heading, before the rate limiter
    along_track_m: float
    cross_track_m: float  # positive: the vehicle is to the right of the leg
    leg_length_m: float
    distance_m: float  # to the waypoint
    closest_m: float  # closest approach to the waypoint so far on this leg
    status: LegStatus


def los_heading(n0: float, e0: float, n1: float, e1: float, north_m: float, east_m: float,
                lookahead_m: float) -> tuple[float, float, float, float]:
    """(LOS heading rad, along-track m, cross-track m, leg length m) for the leg p0 -> p1.

    A degenerate leg (p0 == p1) steers straight at the waypoint.
    """
    dn, de = n1 - n0, e1 - e0
    length = math.hypot(dn, de)
    if length < 1e-9:
        return math.atan2(e1 - east_m, n1 - north_m), 0.0, 0.0, 0.0
    alpha = math.atan2(de, dn)
    ca, sa = math.cos(alpha), math.sin(alpha)
    rn, re = north_m - n0, east_m - e0
    s = rn * ca + re * sa
    y = -rn * sa + re * ca
    psi = alpha - math.atan2(y, lookahead_m)
    return (psi + math.pi) % (2.0 * math.pi) - math.pi, s, y, length


class LineOfSight:
    """One leg at a time: ``set_leg`` from a start point to a waypoint, then ``update`` per sample."""

    def __init__(self, lookahead_m: float, acceptance_radius_m: float) -> None:
        if not lookahead_m > 0.0:
            raise ValueError(f"LOS lookahead must be positive, got {lookahead_m} m")
        if not acceptance_radius_m > 0.0:
            raise ValueError(f"acceptance radius must be positive, got {acceptance_radius_m} m")
        self.lookahead_m = lookahead_m
        self.acceptance_radius_m = acceptance_radius_m
        self.leg: tuple[float, float, float, float] | None = None
        self.radius_m = acceptance_radius_m
        self.closest_m = math.inf
        # the leg's geometry, computed once at ``set_leg`` (the same expressions as ``los_heading``'s)
        self._alpha = self._cos_a = self._sin_a = self._length = 0.0

    @classmethod
    def from_config(cls, cfg: GuidanceConfig) -> LineOfSight:
        return cls(cfg.lookahead_m, cfg.acceptance_radius_m)

    def set_leg(self, start_ne: tuple[float, float], waypoint_ne: tuple[float, float],
                acceptance_radius_m: float = 0.0) -> None:
        """Track from ``start_ne`` to ``waypoint_ne``; a radius of 0 uses the configured one."""
        for v in (*start_ne, *waypoint_ne):
            if not math.isfinite(v):
                raise ValueError(f"leg ends must be finite NED positions: {start_ne} -> {waypoint_ne}")
        self.leg = (start_ne[0], start_ne[1], waypoint_ne[0], waypoint_ne[1])
        self.radius_m = acceptance_radius_m if acceptance_radius_m > 0.0 else self.acceptance_radius_m
        self.closest_m = math.inf
        dn, de = waypoint_ne[0] - start_ne[0], waypoint_ne[1] - start_ne[1]
        self._length = math.hypot(dn, de)
        self._alpha = math.atan2(de, dn)
        self._cos_a, self._sin_a = math.cos(self._alpha), math.sin(self._alpha)

    @property
    def path_course_rad(self) -> float:
        """The leg's course, ``atan2(e1 - e0, n1 - n0)``, computed once at ``set_leg`` (0 before any leg)."""
        return self._alpha

    def update(self, north_m: float, east_m: float, t_s: float) -> LosOutput:
        psi, s, y, length, dist, status = self.track(north_m, east_m)
        return LosOutput(t_s=t_s, heading_rad=psi, along_track_m=s, cross_track_m=y, leg_length_m=length,
                         distance_m=dist, closest_m=self.closest_m, status=status)

    def track(self, north_m: float, east_m: float) -> tuple[float, float, float, float, float, LegStatus]:
        """``update`` as plain values, for the mission's step at every sample: (LOS heading, along-track,
        cross-track, leg length, distance to the waypoint, status); ``closest_m`` is kept as in ``update``."""
        leg = self.leg
        if leg is None:
            raise RuntimeError("LineOfSight.update before set_leg: no leg to track")
        n0, e0, n1, e1 = leg
        length = self._length
        if length < 1e-9:  # a degenerate leg steers straight at the waypoint (los_heading's)
            psi, s, y = math.atan2(e1 - east_m, n1 - north_m), 0.0, 0.0  # not wrapped, as there
            length = 0.0
        else:
            ca, sa = self._cos_a, self._sin_a
            rn, re = north_m - n0, east_m - e0
            s = rn * ca + re * sa
            y = -rn * sa + re * ca
            psi = (self._alpha - math.atan2(y, self.lookahead_m) + math.pi) % _TWO_PI - math.pi
        dist = math.hypot(n1 - north_m, e1 - east_m)
        if dist < self.closest_m:
            self.closest_m = dist
        if dist <= self.radius_m:
            status = _REACHED
        elif s >= length:
            status = _PASSED
        else:
            status = _TRACKING
        return psi, s, y, length, dist, status
