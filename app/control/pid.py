"""A discrete PID with derivative on the measured rate, saturation, output slew limit and anti-windup.

    u = kp e + I + kd e_rate + kf ref_rate,     I += ki e dt   (only while integrating is allowed)
    y = slew(clip(u, -u_max, u_max), rate_max dt)

``e_rate`` is supplied by the caller as ``ref_rate - measured_rate`` (for heading: ``r_ref - r`` with
``r`` the gyro's yaw rate), never a finite difference of ``e``: no derivative kick on reference steps
and no amplified quantisation noise. Anti-windup is conditional integration ("clamping"): the integral
is frozen while the output is held at its saturation or slew limit and the error pushes further into
that limit, and it is clamped to +-``integrator_limit`` in every case. With ``integral_band`` > 0 it also
integrates only while ``|e|`` is within the band: a large reference step is the proportional term's
job, and integrating its transient would only buy overshoot and a slow tail. The integral integrates
``ki e`` (not ``e``), so a gain change never bumps the output.

Pure: time comes in as ``t_s`` on the navigation timeline; no wall clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from app.config import PidConfig

# A gap longer than this (a dropped sensor, a paused replay) integrates as if it were this long.
MAX_INTEGRATION_STEP_S = 0.5


@dataclass(frozen=True, slots=True)
class PidTerms:
    """One update's parts, for logs and tests: ``output`` is what goes to the actuator."""

    p: float
    i: float
    d: float
    ff: float
    unsaturated: float
    output: float
    saturated: bool  # held at the position limit
    slew_limited: bool  # held by the rate limit
    integrating: bool


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class Pid:
    """One PID channel. ``update`` is the only thing that advances its state."""

    def __init__(self, cfg: PidConfig) -> None:
        self.integral = 0.0
        self.output = 0.0
        self.configure(cfg)
        self.t_last_s = math.nan
        self._terms: tuple[float, float, float, float, float, float, bool, bool, bool] | None = None

    def configure(self, cfg: PidConfig) -> None:
        """Take new gains and limits (a parameter change in flight); the integral and the output carry on,
        clipped to the new limits, so the actuator does not jump."""
        self.cfg = cfg
        # the gains as plain floats: update() runs at every AHRS sample
        self._kp, self._ki, self._kd, self._kf = cfg.kp, cfg.ki, cfg.kd, cfg.feedforward
        self._u_max, self._i_max = cfg.output_limit, cfg.integrator_limit
        self._rate, self._band = cfg.output_rate_limit, cfg.integral_band
        self.integral = _clip(self.integral, -self._i_max, self._i_max)
        self.output = _clip(self.output, -self._u_max, self._u_max)

    @property
    def last(self) -> PidTerms | None:
        """The last update's parts (None before the first update after a reset)."""
        if self._terms is None:
            return None
        p, i, d, ff, u, y, saturated, slew_limited, integrating = self._terms
        return PidTerms(p=p, i=i, d=d, ff=ff, unsaturated=u, output=y, saturated=saturated,
                        slew_limited=slew_limited, integrating=integrating)

    def reset(self, output: float = 0.0, integral: float = 0.0, t_s: float = math.nan) -> None:
        """Start over, e.g. when closed-loop control resumes: the slew limit starts from ``output``.

        With ``t_s`` (the time ``output`` was last applied) the next update slews from there at once;
        without it the next update only sets the time base.
        """
        self.integral = _clip(integral, -self._i_max, self._i_max)
        self.output = _clip(output, -self._u_max, self._u_max)
        self.t_last_s = t_s
        self._terms = None

    def update(self, error: float, error_rate: float, t_s: float, ref_rate: float = 0.0) -> float:
        """Advance to ``t_s`` and return the actuator output.

        ``error``: reference minus measurement; ``error_rate``: reference rate minus measured rate;
        ``ref_rate``: the reference's own rate, multiplied by ``feedforward``. A first call, or a call
        with ``t_s`` not after the previous one, has dt = 0: it does not integrate, and a slew-limited
        output stays where it was (at the value given to ``reset``).
        """
        if not (math.isfinite(error) and math.isfinite(error_rate) and math.isfinite(t_s)):
            raise ValueError(f"PID input not finite: error={error}, error_rate={error_rate}, t_s={t_s}")
        t_last = self.t_last_s
        if t_last != t_last:  # NaN: the first update sets the time base
            dt = 0.0
            self.t_last_s = t_s
        else:
            dt = t_s - t_last
            if dt > 0.0:
                self.t_last_s = t_s
            else:
                dt = 0.0

        p = self._kp * error
        d = self._kd * error_rate
        ff = self._kf * ref_rate if math.isfinite(ref_rate) else 0.0

        # Tentative integration; kept only if it does not wind further into a limit (below).
        dt_i = dt if dt < MAX_INTEGRATION_STEP_S else MAX_INTEGRATION_STEP_S
        i_new = _clip(self.integral + self._ki * error * dt_i, -self._i_max, self._i_max)
        u, y, out = self._shape(p + i_new + d + ff, dt)
        # Error of the same sign as the unmet demand means integrating would only wind up.
        pushing = (u - out) * error > 0.0
        in_band = self._band <= 0.0 or abs(error) <= self._band
        integrating = self._ki > 0.0 and dt_i > 0.0 and in_band and not (out != u and pushing)
        if integrating:
            self.integral = i_new
        else:
            u, y, out = self._shape(p + self.integral + d + ff, dt)
        self.output = out
        self._terms = (p, self.integral, d, ff, u, out, y != u, out != y, integrating)
        return out

    def _shape(self, u: float, dt: float) -> tuple[float, float, float]:
        """(demand, demand clipped to the position limit, clipped and slew-limited from the last output)."""
        u_max = self._u_max
        y = -u_max if u < -u_max else u_max if u > u_max else u
        if self._rate <= 0.0:
            return u, y, y
        step = self._rate * dt
        lo, hi = self.output - step, self.output + step
        return u, y, lo if y < lo else hi if y > hi else y
