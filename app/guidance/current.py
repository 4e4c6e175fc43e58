"""The current in the guidance: crab-angle feed-forward and integral LOS, with the fallback to plain LOS.

Plain LOS (``psi = chi_path - atan(y / Delta)``) steers the heading as if the water were still. In a current
with a component ``c_perp`` across the path (positive: toward the path's right) the vehicle settles where the
LOS angle's sideways speed cancels the current: ``y_ss = Delta tan(asin(c_perp / U))``, 4 m at 0.2 m/s across,
1.9 m/s and 40 m of lookahead, on the side the current pushes it to.

- Crab feed-forward: read the LOS angle as the course wanted over the ground, ``chi_d``, and head where the
  water's velocity plus the current's points along it: ``psi = chi_d - asin(c_perp(chi_d) / U)``. Needs the
  estimated current; exact when the estimate is.
- Integral LOS (Borhaug, Pavlov and Pettersen 2008, "Integral LOS control for path following of underactuated
  marine surface vessels in the presence of constant ocean currents", CDC):
  ``psi = chi_path - atan((y + sigma y_int) / Delta)``, ``dy_int/dt = Delta y / ((y + sigma y_int)^2 + Delta^2)``.
  Needs no estimate; removes any constant offset (the current, and the estimate's own error) at the pace of
  ``sigma``. Anti-windup: its state is reset at each straight, clamped, and integrates only on straights and
  while the offset is within a band (``guidance.ilos_band_m``), so the approach to a line after a turn does not
  wind it; the band must hold the plain-LOS offset for ILOS alone to start (4 m at 0.2 m/s across).

``CurrentCompensation`` combines them as configured (``guidance.current_feedforward``, ``integral_los``). The
crab term falls back to nothing (plain LOS) while the flow estimate is absent, not identified, or its speed std
exceeds ``guidance.current_std_max_mps``. Pure: ``heading(chi_path, y, dt, flow)``; no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

from drivers.vocab.messages import NavState, ssa

if TYPE_CHECKING:
    from drivers.vocab.messages import NavEstimate


_VC = int(NavState.VC)  # an enum member's lookup at every sample costs more than the rest of the line
_TWO_PI = 2.0 * math.pi  # ssa's, inlined in the law at every sample


class FlowEstimate(NamedTuple):
    """What the guidance knows of the water: the speed through it and the current (NED, where it flows to).
    Immutable; a named tuple (one is built at every sample, in a third of a frozen dataclass's time)."""

    speed_through_water_mps: float = math.nan  # NaN: unknown (the cruise speed is used)
    current_north_mps: float = 0.0
    current_east_mps: float = 0.0
    current_std_mps: float = math.nan  # 1-sigma of the current speed; NaN: unknown
    identified: bool = False  # the current has been identified (the circle manoeuvre, or a known prior)

    @property
    def current_speed_mps(self) -> float:
        return math.hypot(self.current_north_mps, self.current_east_mps)

    def usable(self, std_max_mps: float) -> bool:
        """The current may be used in guidance: identified, finite, and its std known and within the bound."""
        return (self.identified and math.isfinite(self.current_north_mps) and math.isfinite(self.current_east_mps)
                and math.isfinite(self.current_std_mps) and self.current_std_mps <= std_max_mps)


def flow_from_estimate(est: NavEstimate, identified: bool = True) -> FlowEstimate:
    """A navigation estimate's flow: ``u_mps``, the current vector, the std of ``V_c`` from its covariance
    (NaN when the estimate carries no covariance, so the crab term stays off)."""
    std = math.nan
    cov = est.covariance
    if cov is not None and cov.shape[0] > _VC:
        var = cov.item(_VC, _VC)  # a Python float, as float(cov[VC, VC]), without the numpy scalar
        std = math.sqrt(var) if var >= 0.0 else math.nan
    vc, beta = float(est.current_speed_mps), float(est.current_dir_rad)
    if not (math.isfinite(vc) and math.isfinite(beta)):
        return FlowEstimate(speed_through_water_mps=float(est.u_mps))
    return FlowEstimate(speed_through_water_mps=float(est.u_mps), current_north_mps=vc * math.cos(beta),
                        current_east_mps=vc * math.sin(beta), current_std_mps=std, identified=identified)


def crab_heading_rad(course_rad: float, speed_through_water_mps: float, current_north_mps: float,
                     current_east_mps: float) -> float:
    """The heading whose water velocity plus the current points along ``course_rad`` (the crab angle off it).
    A current across as fast as the vehicle: the largest crab (90 deg into it)."""
    c_perp = -current_north_mps * math.sin(course_rad) + current_east_mps * math.cos(course_rad)
    ratio = max(-1.0, min(1.0, c_perp / speed_through_water_mps))
    return ssa(course_rad - math.asin(ratio))


@dataclass(frozen=True, slots=True)
class CompensationStep:
    heading_rad: float
    crab_rad: float  # heading minus the LOS course (0 without the crab term)
    y_int_m: float  # the integral LOS state
    mode: str  # "plain", "crab", "ilos", "crab+ilos": what was applied at this step


class CurrentCompensation:
    """The LOS law with the configured current compensation, for one leg at a time (``reset`` at each).

    Its settings are fixed at construction (the mission builds a new one when they change in flight), so what
    the mode selects is decided once here, not at every sample."""

    def __init__(self, mode: str, lookahead_m: float, ilos_gain: float, ilos_limit_m: float,
                 std_max_mps: float, cruise_speed_mps: float, ilos_band_m: float = math.inf) -> None:
        if mode not in ("none", "crab", "ilos", "crab+ilos"):
            raise ValueError(f"current compensation {mode!r}: none, crab, ilos or crab+ilos")
        self.mode = mode
        self.lookahead_m = lookahead_m
        self.ilos_gain = ilos_gain
        self.ilos_limit_m = ilos_limit_m
        self.std_max_mps = std_max_mps
        self.cruise_speed_mps = cruise_speed_mps
        self.ilos_band_m = ilos_band_m
        self.y_int_m = 0.0
        self._use_ilos = mode in ("ilos", "crab+ilos")
        self._use_crab = mode in ("crab", "crab+ilos")
        self._band_m = min(lookahead_m, ilos_band_m)  # ILOS integrates within this offset of the line
        self._delta2 = lookahead_m * lookahead_m

    def reset(self) -> None:
        self.y_int_m = 0.0

    def heading(self, path_course_rad: float, cross_track_m: float, dt_s: float,
                flow: FlowEstimate | None, integrate: bool = True) -> CompensationStep:
        """The heading target for path course ``path_course_rad`` and cross-track ``cross_track_m`` (right +);
        ``integrate`` False holds the integral state (on an arc). With what was applied (``CompensationStep``)."""
        heading, course, crab = self._law(path_course_rad, cross_track_m, dt_s, flow, integrate)
        mode = ("crab+ilos" if crab else "ilos") if self._use_ilos else ("crab" if crab else "plain")
        return CompensationStep(heading_rad=heading, crab_rad=ssa(heading - course), y_int_m=self.y_int_m,
                                mode=mode)

    def heading_rad(self, path_course_rad: float, cross_track_m: float, dt_s: float,
                    flow: FlowEstimate | None, integrate: bool = True) -> float:
        """``heading``'s heading target alone, for the mission's step at every sample (no object built)."""
        return self._law(path_course_rad, cross_track_m, dt_s, flow, integrate)[0]

    def _law(self, path_course_rad: float, cross_track_m: float, dt_s: float, flow: FlowEstimate | None,
             integrate: bool) -> tuple[float, float, bool]:
        """(heading target, the LOS course before the crab term, whether the crab term was applied)."""
        delta = self.lookahead_m
        y_eff = cross_track_m
        if self._use_ilos:
            if integrate and dt_s > 0.0 and math.isfinite(cross_track_m) and abs(cross_track_m) <= self._band_m:
                y_cur = cross_track_m + self.ilos_gain * self.y_int_m
                self.y_int_m += dt_s * delta * cross_track_m / (y_cur * y_cur + self._delta2)
                self.y_int_m = max(-self.ilos_limit_m, min(self.ilos_limit_m, self.y_int_m))
            y_eff = cross_track_m + self.ilos_gain * self.y_int_m
        course = (path_course_rad - math.atan2(y_eff, delta) + math.pi) % _TWO_PI - math.pi  # ssa
        if self._use_crab and flow is not None and flow.usable(self.std_max_mps):
            u = flow.speed_through_water_mps
            u = u if math.isfinite(u) and u > 0.5 * self.cruise_speed_mps else self.cruise_speed_mps
            return crab_heading_rad(course, u, flow.current_north_mps, flow.current_east_mps), course, True
        return course, course, False
