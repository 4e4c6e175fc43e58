"""Guidance: the heading-reference rate limiter, the depth reference and line-of-sight waypoint steering."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.config import GuidanceConfig
from app.guidance import (
    HARD_LIMIT_DEGPS,
    DepthReference,
    HeadingRateLimiter,
    LegStatus,
    LineOfSight,
    los_heading,
)
from drivers.vocab.messages import ssa

angles = st.floats(min_value=-4 * math.pi, max_value=4 * math.pi, allow_nan=False)
steps = st.floats(min_value=1e-3, max_value=2.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(rate=st.floats(min_value=0.05, max_value=10.0), start=angles,
       moves=st.lists(st.tuples(angles, steps), min_size=1, max_size=60))
def test_rate_limiter_never_exceeds_its_limit(rate: float, start: float, moves: list[tuple[float, float]]) -> None:
    # GIVEN any limit (even one above the hard 4 deg/s) and any sequence of targets and time steps
    lim = HeadingRateLimiter(rate)
    allowed = math.radians(min(rate, HARD_LIMIT_DEGPS))
    lim.reset(start, 0.0)
    t, prev = 0.0, lim.heading_rad
    for target, dt in moves:
        t += dt
        ref, r = lim.update(target, t)
        # THEN the reference moves at most rate * dt (the short way round) and stays wrapped
        assert abs(ssa(ref - prev)) <= allowed * dt + 1e-12
        assert abs(r) <= allowed + 1e-9
        assert -math.pi <= ref < math.pi
        prev = ref


def test_hard_limit_applies_whatever_the_configuration_says() -> None:
    lim = HeadingRateLimiter(30.0)
    assert lim.rate_radps == pytest.approx(math.radians(4.0))
    lim.reset(0.0, 0.0)
    ref, rate = lim.update(math.radians(90.0), 1.0)
    assert math.degrees(ref) == pytest.approx(4.0)
    assert math.degrees(rate) == pytest.approx(4.0)


def test_rate_limiter_wraps_across_pi_the_short_way() -> None:
    # GIVEN the reference at 179 deg and a target at -179 deg (2 deg away across +-180)
    lim = HeadingRateLimiter(0.8)
    lim.reset(math.radians(179.0), 0.0)
    ref, rate = lim.update(math.radians(-179.0), 1.0)
    # THEN it turns 0.8 deg to starboard through 180, not 358 deg the long way
    assert math.degrees(ssa(ref - math.radians(179.0))) == pytest.approx(0.8)
    assert rate > 0
    ref, _ = lim.update(math.radians(-179.0), 2.0)
    ref, _ = lim.update(math.radians(-179.0), 3.0)
    assert math.degrees(ref) == pytest.approx(-179.0)  # arrived after 2.5 s, and stays without overshoot
    ref, rate = lim.update(math.radians(-179.0), 4.0)
    assert math.degrees(ref) == pytest.approx(-179.0) and rate == 0.0


def test_rate_limiter_ramps_a_90_degree_turn_in_112_5_s() -> None:
    lim = HeadingRateLimiter(0.8)
    lim.reset(0.0, 0.0)
    t = 0.0
    while t < 200.0:
        t = round(t + 0.01, 10)
        ref, _ = lim.update(math.pi / 2, t)
        if abs(ref - math.pi / 2) < 1e-12:
            break
    assert t == pytest.approx(90.0 / 0.8, abs=0.011)


def test_rate_limiter_start_and_time_that_does_not_advance() -> None:
    lim = HeadingRateLimiter(0.8)
    ref, rate = lim.update(1.0, 5.0)  # never reset: starts at the target
    assert ref == pytest.approx(1.0) and rate == 0.0
    ref2, _ = lim.update(-1.0, 5.0)  # same t: no movement
    assert ref2 == ref
    ref3, _ = lim.update(-1.0, 4.0)  # time going backwards: no movement either
    assert ref3 == ref
    with pytest.raises(ValueError, match="positive"):
        HeadingRateLimiter(0.0)
    with pytest.raises(ValueError, match="not finite"):
        lim.update(math.nan, 6.0)


def test_depth_reference_rate_and_range() -> None:
    # GIVEN a 0.2 m/s depth reference rated to 10 m
    z = DepthReference(0.2, 10.0)
    z.reset(0.0, 0.0)
    d, rate = z.update(5.0, 1.0)
    assert d == pytest.approx(0.2) and rate == pytest.approx(0.2)
    t = 1.0
    for _ in range(100):
        t += 1.0
        d, _ = z.update(50.0, t)  # WHEN asked for 50 m THEN it stops at the rating
    assert d == pytest.approx(10.0)
    z.reset(-3.0, 0.0)  # above the surface is the surface
    assert z.depth_m == 0.0
    zc = DepthReference.from_config(GuidanceConfig())
    assert zc.rate_mps == GuidanceConfig().depth_rate_limit_mps


# ---------------------------------------------------------------- line of sight


def test_los_on_the_line_heads_along_the_leg_and_off_it_turns_back() -> None:
    # leg due east from (0, 0) to (0, 100)
    psi, s, y, length = los_heading(0, 0, 0, 100, 0.0, 40.0, 20.0)
    assert math.degrees(psi) == pytest.approx(90.0) and s == pytest.approx(40.0) and y == pytest.approx(0.0)
    assert length == pytest.approx(100.0)
    # 20 m south of the leg = to the right of an eastward track: steer left (toward north of east)
    psi, _, y, _ = los_heading(0, 0, 0, 100, -20.0, 40.0, 20.0)
    assert y == pytest.approx(20.0)
    assert math.degrees(psi) == pytest.approx(90.0 - 45.0)
    # far off the leg: nearly square to it
    psi, _, _, _ = los_heading(0, 0, 0, 100, 2000.0, 40.0, 20.0)
    assert math.degrees(psi) == pytest.approx(90.0 + 89.43, abs=0.01)


def test_los_heading_wraps_for_a_leg_due_south() -> None:
    off = math.degrees(math.atan2(5.0, 20.0))
    psi, _, y, _ = los_heading(0, 0, -100, 0, -10.0, -5.0, 20.0)  # west of a southbound leg: right of it
    assert y == pytest.approx(5.0)
    assert math.degrees(psi) == pytest.approx(180.0 - off)  # steer left, toward the east
    psi, _, y, _ = los_heading(0, 0, -100, 0, -10.0, 5.0, 20.0)  # east of it: steer right, past 180
    assert y == pytest.approx(-5.0)
    assert -math.pi <= psi < math.pi
    assert math.degrees(psi) == pytest.approx(180.0 + off - 360.0)


def _fly(los: LineOfSight, start: tuple[float, float], heading0: float, speed: float = 1.9, dt: float = 0.5,
         turn_rate_degps: float = 4.0, t_max: float = 2000.0):
    """A unicycle that turns toward the LOS heading at a bounded rate, until the leg ends."""
    n, e = start
    psi = heading0
    t = 0.0
    out = los.update(n, e, t)
    while out.status == LegStatus.TRACKING and t < t_max:
        d = ssa(out.heading_rad - psi)
        step = math.radians(turn_rate_degps) * dt
        psi = ssa(psi + max(-step, min(step, d)))
        n += speed * math.cos(psi) * dt
        e += speed * math.sin(psi) * dt
        t += dt
        out = los.update(n, e, t)
    return out


def test_los_steers_to_the_waypoint_and_reaches_it() -> None:
    # GIVEN a leg 500 m north and a vehicle starting 60 m east of it, heading east (away)
    los = LineOfSight(lookahead_m=40.0, acceptance_radius_m=10.0)
    los.set_leg((0.0, 0.0), (500.0, 0.0))
    out = _fly(los, (0.0, 60.0), math.pi / 2)
    # THEN it converges on the leg and enters the acceptance radius
    assert out.status == LegStatus.REACHED
    assert out.distance_m <= 10.0
    assert abs(out.cross_track_m) < 10.0


def test_los_reports_a_passed_waypoint_as_missed_by_its_closest_approach() -> None:
    # GIVEN a vehicle that cannot turn (rate 0) running parallel to the leg 25 m off it
    los = LineOfSight(lookahead_m=40.0, acceptance_radius_m=10.0)
    los.set_leg((0.0, 0.0), (300.0, 0.0))
    out = _fly(los, (0.0, 25.0), 0.0, turn_rate_degps=0.0)
    # THEN the waypoint is passed when the along-track distance exceeds the leg, missed by 25 m
    assert out.status == LegStatus.PASSED
    assert out.along_track_m >= out.leg_length_m
    assert out.closest_m == pytest.approx(25.0, abs=1.0)


def test_los_per_item_radius_and_errors() -> None:
    los = LineOfSight.from_config(GuidanceConfig())
    with pytest.raises(RuntimeError, match="set_leg"):
        los.update(0.0, 0.0, 0.0)
    los.set_leg((0.0, 0.0), (100.0, 0.0), acceptance_radius_m=30.0)
    assert los.update(75.0, 0.0, 0.0).status == LegStatus.REACHED
    with pytest.raises(ValueError, match="finite"):
        los.set_leg((0.0, math.nan), (100.0, 0.0))
    with pytest.raises(ValueError, match="lookahead"):
        LineOfSight(0.0, 10.0)
