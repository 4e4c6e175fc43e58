"""The fault specs of the SITL (sim/faults.py), the line-noise model, and the AHRS timeline's defences against
what the faults do to it (drivers/xbus.py SampleTimeUnwrapper): a clock that jumps or wraps, a reboot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.xbus import SAMPLE_TIME_FINE_HZ, SampleTimeUnwrapper
from sim.faults import (
    KINDS,
    PACE_AFTER_S,
    PACE_BEFORE_S,
    SAMPLE_TIME_WRAP_S,
    FaultError,
    FaultPlan,
    corrupt_bytes,
    parse_fault,
    parse_faults,
)

DT = 0.01
PERIOD = round(SAMPLE_TIME_FINE_HZ * DT)  # 100 ticks at 100 Hz


def test_specs_parse_with_their_defaults() -> None:
    f = parse_fault("mti-unplug@60+5")
    assert (f.kind, f.t_s, f.duration_s, f.end_s) == ("mti-unplug", 60.0, 5.0, 65.0)
    assert parse_fault("mti-unplug@60").duration_s is None  # stays away
    assert parse_fault("mti-reboot@10").duration_s == KINDS["mti-reboot"].default_duration_s
    g = parse_fault("mti-garbage@30+60:0.01")
    assert g.arg == 0.01 and g.text == "mti-garbage@30+60:0.01"
    assert parse_fault("gps-garbage@1+2").arg == KINDS["gps-garbage"].arg_default
    assert math.isnan(parse_fault("clock-jump@90").arg)  # to the wrap
    assert parse_fault("clock-jump@90:-5").arg == -5.0


@pytest.mark.parametrize(("spec", "says"), [
    ("bogus@1", "unknown kind"),
    ("mti-unplug", "expected KIND@T"),
    ("mti-unplug@-1", "must be >= 0"),
    ("mti-unplug@1+0", "must be > 0"),
    ("mti-garbage@1", "needs a duration"),
    ("mti-garbage@1+5:0.9", "outside [0, 0.5]"),
    ("mti-unplug@1+5:3", "takes no :ARG"),
    ("gps-loss@1e", "not a number"),
])
def test_bad_specs_are_refused_with_what_is_allowed(spec: str, says: str) -> None:
    with pytest.raises(FaultError) as e:
        parse_fault(spec)
    assert says in str(e.value) and spec in str(e.value)


def test_overlapping_windows_of_one_kind_are_refused_others_may_overlap() -> None:
    with pytest.raises(FaultError, match="overlap"):
        parse_faults(["gps-loss@10+20", "gps-loss@25+5"])
    fs = parse_faults(["gps-loss@10+20", "mti-unplug@15+3", "gps-loss@30+1"])
    assert [f.t_s for f in fs] == [10.0, 15.0, 30.0]


def test_plan_events_in_order_and_pacing_windows() -> None:
    plan = FaultPlan(parse_faults(["mti-unplug@3+0.5", "mti-garbage@3.5+1", "clock-jump@4"]), DT)
    assert plan.next_k == 300 - round(PACE_BEFORE_S / DT)  # the pacing begins before the unplug
    seen = []
    paced = []
    for k in range(0, 900):
        if k >= plan.next_k:
            seen += [(k, e.fault.kind, e.begin) for e in plan.events_at(k)]
        paced.append(plan.paced(k))
    assert seen == [(300, "mti-unplug", True), (350, "mti-unplug", False), (350, "mti-garbage", True),
                    (400, "clock-jump", True), (400, "clock-jump", False), (450, "mti-garbage", False)]
    # the unplug is paced over its window, PACE_BEFORE_S before and PACE_AFTER_S after it; the garbage and the
    # jump are not
    k_begin, k_end = 300 - round(PACE_BEFORE_S / DT), 350 + round(PACE_AFTER_S / DT)
    assert not any(paced[:k_begin]) and all(paced[k_begin:k_end]) and not any(paced[k_end:])
    assert math.isinf(plan.next_k)


def test_line_noise_corrupts_at_its_rate_and_never_leaves_a_byte_unchanged_when_it_says_so() -> None:
    rng = np.random.default_rng(1)
    data = bytes(range(256)) * 40
    out, n = corrupt_bytes(data, 0.01, rng)
    diff = sum(a != b for a, b in zip(data, out, strict=True))
    assert diff == n and 60 < n < 150  # 102.4 expected
    assert corrupt_bytes(data, 0.0, rng) == (data, 0)


def _feed(u: SampleTimeUnwrapper, raws: list[int], counters: list[int]) -> list[float]:
    return [u.unwrap(r, c) for r, c in zip(raws, counters, strict=True)]


def test_a_wrap_is_seamless_and_a_gap_borne_out_by_the_counter_is_kept() -> None:
    u = SampleTimeUnwrapper(period_ticks=PERIOD)
    start = (1 << 32) - 3 * PERIOD
    raws = [(start + k * PERIOD) & 0xFFFFFFFF for k in range(6)] + [(start + 40 * PERIOD) & 0xFFFFFFFF]
    counters = [(65534 + k) & 0xFFFF for k in range(6)] + [(65534 + 40) & 0xFFFF]  # the counter wraps too
    t = _feed(u, raws, counters)
    steps = np.diff(t)
    assert np.allclose(steps[:5], DT) and steps[5] == pytest.approx(35 * DT)
    assert (u.wraps, u.jumps, u.backward_jumps) == (1, 0, 0)


def test_a_clock_jump_the_counter_does_not_bear_out_moves_the_timeline_by_the_counter() -> None:
    u = SampleTimeUnwrapper(period_ticks=PERIOD)
    raws = [1000 + k * PERIOD for k in range(5)]
    jumped = [r + 123_456_789 for r in (1000 + k * PERIOD for k in range(5, 10))]  # forward jump
    back = [r - 500_000 for r in (1000 + k * PERIOD for k in range(10, 15))]  # and back, below the start
    t = _feed(u, raws + jumped + back, list(range(15)))
    assert np.allclose(np.diff(t), DT)  # the timeline neither leaps nor runs backwards
    assert u.jumps == 2 and u.backward_jumps == 0


def test_after_a_reboot_the_driver_s_measure_of_the_outage_places_the_next_sample() -> None:
    u = SampleTimeUnwrapper(period_ticks=PERIOD)
    t = _feed(u, [50_000 + k * PERIOD for k in range(5)], [7 + k for k in range(5)])
    u.resync(2.347)  # the driver saw the device go for 2.347 s (its wall clock)
    after = _feed(u, [k * PERIOD for k in range(3)], [k for k in range(3)])  # clock and counter from 0
    assert after[0] - t[-1] == pytest.approx(2.35)  # rounded to the period
    assert np.allclose(np.diff(after), DT) and u.resyncs == 1 and u.jumps == 0


def test_after_a_reconfiguration_the_device_s_own_clock_is_kept_when_it_agrees() -> None:
    """In Config state the MTi's clock runs but it counts no messages: the counter cannot vouch for the step,
    the driver's measure of the outage can."""
    u = SampleTimeUnwrapper(period_ticks=PERIOD)
    t = _feed(u, [k * PERIOD for k in range(5)], list(range(5)))
    u.resync(0.8)
    t2 = u.unwrap(4 * PERIOD + 75 * PERIOD, 5)  # 0.75 s of clock, 1 message counted
    assert t2 - t[-1] == pytest.approx(0.75) and u.resyncs == 0


def test_without_a_counter_the_old_rules_hold() -> None:
    u = SampleTimeUnwrapper()
    assert u.unwrap(1000) == 0.1 and u.unwrap(900) == 0.1 and u.backward_jumps == 1
    assert SAMPLE_TIME_WRAP_S == (1 << 32) / SAMPLE_TIME_FINE_HZ
