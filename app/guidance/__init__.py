"""Guidance: line-of-sight waypoint steering and reference shaping (pure)."""

from app.guidance.los import LegStatus, LineOfSight, LosOutput, los_heading
from app.guidance.rate_limiter import HARD_LIMIT_DEGPS, HARD_LIMIT_RADPS, DepthReference, HeadingRateLimiter

__all__ = [
    "HARD_LIMIT_DEGPS",
    "HARD_LIMIT_RADPS",
    "DepthReference",
    "HeadingRateLimiter",
    "LegStatus",
    "LineOfSight",
    "LosOutput",
    "los_heading",
]
