"""Reference shaping: the heading-reference rate limiter (0.8 deg/s, hard 4 deg/s) and the depth reference.

The paper limits the heading command to 0.8 deg/s "for soft operation", well under the 4 deg/s the
vehicle can turn, so that the VDNM's operating point stays valid. The limiter moves the reference
toward its target along the shorter way round the circle, by at most ``rate * dt`` per update, and
wraps across +-pi. Whatever the configuration says, the rate never exceeds ``HARD_LIMIT_DEGPS``.

The depth reference moves toward the commanded depth at ``depth_rate_limit_mps`` and is clipped to
``[0, max_depth_m]`` (the hull's rating). Pure: ``update(target, t_s) -> (reference, rate)``.
"""

from __future__ import annotations

import math

from app.config import GuidanceConfig
from drivers.vocab.messages import ssa

HARD_LIMIT_DEGPS = 4.0  # the vehicle's maximum rate of turn (paper): no configuration may exceed it
HARD_LIMIT_RADPS = math.radians(HARD_LIMIT_DEGPS)
_TWO_PI = 2.0 * math.pi


class HeadingRateLimiter:
    """Rate-limited heading reference; angles in rad clockwise from north, output in [-pi, pi)."""

    def __init__(self, rate_limit_degps: float) -> None:
        self.set_rate(rate_limit_degps)
        self.heading_rad = math.nan
        self.rate_out_radps = 0.0
        self.t_last_s = math.nan

    @classmethod
    def from_config(cls, cfg: GuidanceConfig) -> HeadingRateLimiter:
        return cls(cfg.heading_rate_limit_degps)

    def set_rate(self, rate_limit_degps: float) -> None:
        """A new rate limit (capped at the hard limit whatever is asked); the reference goes on from where it is."""
        if not (math.isfinite(rate_limit_degps) and rate_limit_degps > 0.0):
            raise ValueError(f"heading rate limit must be a positive number of deg/s, got {rate_limit_degps}")
        self.rate_radps = min(math.radians(rate_limit_degps), HARD_LIMIT_RADPS)

    @property
    def initialised(self) -> bool:
        return math.isfinite(self.heading_rad)

    def reset(self, heading_rad: float, t_s: float) -> None:
        """Start the reference at ``heading_rad`` (the vehicle's present heading) at time ``t_s``."""
        self.heading_rad = ssa(heading_rad)
        self.t_last_s = t_s
        self.rate_out_radps = 0.0

    def update(self, target_rad: float, t_s: float) -> tuple[float, float]:
        """Move toward ``target_rad``; returns (reference rad, its rate rad/s over this update).

        Not yet reset: the reference starts at the target (nothing to limit against). A ``t_s`` not
        after the previous one leaves the reference where it is.
        """
        if not math.isfinite(target_rad):
            raise ValueError(f"heading target not finite: {target_rad}")
        heading = self.heading_rad
        if not math.isfinite(heading):  # not initialised
            self.reset(target_rad, t_s)
            return self.heading_rad, 0.0
        dt = t_s - self.t_last_s
        if not dt > 0.0:
            return heading, self.rate_out_radps
        step_max = self.rate_radps * dt
        delta = (target_rad - heading + math.pi) % _TWO_PI - math.pi  # ssa, inlined: this runs at every sample
        step = delta if abs(delta) <= step_max else math.copysign(step_max, delta)
        self.heading_rad = (heading + step + math.pi) % _TWO_PI - math.pi
        self.rate_out_radps = step / dt
        self.t_last_s = t_s
        return self.heading_rad, self.rate_out_radps


class DepthReference:
    """Rate-limited depth reference in m, positive down, kept within [0, max_depth_m]."""

    def __init__(self, rate_limit_mps: float, max_depth_m: float) -> None:
        if not (math.isfinite(rate_limit_mps) and rate_limit_mps > 0.0):
            raise ValueError(f"depth rate limit must be a positive number of m/s, got {rate_limit_mps}")
        self.rate_mps = rate_limit_mps
        self.max_depth_m = max_depth_m
        self.depth_m = math.nan
        self.rate_out_mps = 0.0
        self.t_last_s = math.nan

    @classmethod
    def from_config(cls, cfg: GuidanceConfig) -> DepthReference:
        return cls(cfg.depth_rate_limit_mps, cfg.max_depth_m)

    def _clip(self, depth_m: float) -> float:
        return min(max(depth_m, 0.0), self.max_depth_m)

    def reset(self, depth_m: float, t_s: float) -> None:
        self.depth_m = self._clip(depth_m)
        self.t_last_s = t_s
        self.rate_out_mps = 0.0

    def update(self, target_m: float, t_s: float) -> tuple[float, float]:
        """Move toward ``target_m`` (clipped to the allowed range); returns (reference m, rate m/s)."""
        if not math.isfinite(target_m):
            raise ValueError(f"depth target not finite: {target_m}")
        target = min(max(target_m, 0.0), self.max_depth_m)  # _clip, inlined: this runs at every sample
        if not math.isfinite(self.depth_m):
            self.reset(target, t_s)
            return self.depth_m, 0.0
        dt = t_s - self.t_last_s
        if not dt > 0.0:
            return self.depth_m, self.rate_out_mps
        step_max = self.rate_mps * dt
        delta = target - self.depth_m
        step = delta if abs(delta) <= step_max else math.copysign(step_max, delta)
        self.depth_m = self._clip(self.depth_m + step)
        self.rate_out_mps = step / dt
        self.t_last_s = t_s
        return self.depth_m, self.rate_out_mps
