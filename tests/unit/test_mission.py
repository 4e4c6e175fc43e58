"""The mission: validation naming the item and the rule, and the state machine's transitions with reasons."""

from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass

import pytest

from app.config import load_config
from app.config import replace as cfg_replace
from app.mission import (
    CommandRefusedError,
    Mission,
    MissionError,
    MissionLog,
    MissionResult,
    MissionState,
    find_issues,
    validate_mission,
)
from app.mission_files import change_speed, loiter_time, return_to_launch, waypoint
from drivers.vocab.geo import Origin
from drivers.vocab.messages import MissionCommand, MissionItem, ssa

CFG = load_config()
ORIGIN = Origin(CFG.sensors.gps.origin_lat_deg, CFG.sensors.gps.origin_lon_deg)


def at(seq: int, north_m: float, east_m: float, depth_m: float = 0.0, **kw: float) -> MissionItem:
    lat, lon = ORIGIN.to_geodetic(north_m, east_m)
    return waypoint(seq, lat, lon, depth_m, **kw)


def stop_at(seq: int, north_m: float, east_m: float, stop_s: float) -> MissionItem:
    lat, lon = ORIGIN.to_geodetic(north_m, east_m)
    return loiter_time(seq, lat, lon, stop_s)


def test_result_codes_are_mavlinks() -> None:
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common

    for code in MissionResult:
        assert getattr(common, f"MAV_MISSION_{code.name}") == code.value
    for cmd in MissionCommand:
        assert getattr(common, f"MAV_CMD_{cmd.name}") == cmd.value


# ---------------------------------------------------------------- validation


def _refusal(items: list[MissionItem], cfg=CFG.guidance) -> MissionError:
    with pytest.raises(MissionError) as ei:
        validate_mission(items, cfg, ORIGIN)
    return ei.value


def test_a_valid_mission_is_projected_on_the_origin() -> None:
    items, warnings = validate_mission([at(0, 0, 0), at(1, 500, 0), at(2, 500, 500, depth_m=5.0)], CFG.guidance,
                                       ORIGIN)
    assert warnings == []
    assert items[1].north_m == pytest.approx(500.0, abs=0.01) and items[2].east_m == pytest.approx(500.0, abs=0.01)


def test_a_short_leg_is_warned_about_or_refused_per_policy() -> None:
    items = [at(0, 0, 0), at(1, 500, 0), at(2, 560, 0)]
    # policy warn: accepted with a warning naming item 2 and the rule
    _, warnings = validate_mission(items, CFG.guidance, ORIGIN)
    assert len(warnings) == 1
    w = warnings[0]
    assert w.item_seq == 2 and w.rule == "minimum leg" and "60.0 m" in w.message and "item 1" in w.message
    # policy refuse: MAV_MISSION_INVALID naming the item
    strict = cfg_replace(CFG, {"guidance": {"short_leg_policy": "refuse"}}).guidance
    e = _refusal(items, strict)
    assert (e.item_seq, e.rule, e.code) == (2, "minimum leg", MissionResult.INVALID)
    assert "item 2" in str(e) and "100 m" in str(e)


def test_each_rule_names_the_item_and_its_code() -> None:
    far = _refusal([at(0, 0, 0), at(1, 6000, 0)])
    assert (far.item_seq, far.rule, far.code) == (1, "range", MissionResult.INVALID_PARAM5_X)
    assert "max_range_m" in far.message
    deep = _refusal([at(0, 0, 0), at(1, 500, 0, depth_m=12.0)])
    assert (deep.item_seq, deep.rule, deep.code) == (1, "depth", MissionResult.INVALID_PARAM7)
    bad_cmd = MissionItem(seq=1, command=21, lat_deg=ORIGIN.lat_deg, lon_deg=ORIGIN.lon_deg)
    unsup = _refusal([at(0, 0, 0), bad_cmd])
    assert (unsup.item_seq, unsup.rule, unsup.code) == (1, "unsupported command", MissionResult.UNSUPPORTED)
    assert "NAV_WAYPOINT (16)" in unsup.message
    lat = _refusal([at(0, 0, 0), waypoint(1, 95.0, ORIGIN.lon_deg)])
    assert (lat.item_seq, lat.rule, lat.code) == (1, "latitude", MissionResult.INVALID_PARAM5_X)
    lon = _refusal([at(0, 0, 0), waypoint(1, ORIGIN.lat_deg, 200.0)])
    assert (lon.rule, lon.code) == ("longitude", MissionResult.INVALID_PARAM6_Y)
    seq = _refusal([at(0, 0, 0), at(5, 500, 0)])
    assert (seq.item_seq, seq.rule, seq.code) == (5, "sequence", MissionResult.INVALID_SEQUENCE)
    speed = _refusal([at(0, 0, 0), change_speed(1, 0.0)])
    assert (speed.item_seq, speed.rule, speed.code) == (1, "speed", MissionResult.INVALID_PARAM2)
    hold = _refusal([at(0, 0, 0), at(1, 500, 0, hold_s=-1.0)])
    assert (hold.rule, hold.code) == ("hold time", MissionResult.INVALID_PARAM1)


def test_find_issues_lists_every_problem_in_order() -> None:
    issues = find_issues([at(0, 0, 0), at(1, 50, 0), at(2, 7000, 0, depth_m=11.0)], CFG.guidance, ORIGIN)
    assert [(i.item_seq, i.rule) for i in issues] == [(1, "minimum leg"), (2, "depth"), (2, "range")]
    assert [i.refuse for i in issues] == [False, True, True]


def test_legs_are_measured_between_manoeuvres_not_across_non_positional_items() -> None:
    # a speed change between two waypoints 80 m apart does not hide the short leg
    _, warnings = validate_mission([at(0, 0, 0), change_speed(1, 1.5), at(2, 80, 0)], CFG.guidance, ORIGIN)
    assert [(w.item_seq, w.rule) for w in warnings] == [(2, "minimum leg")]


# ---------------------------------------------------------------- the state machine


@dataclass
class Unicycle:
    """A vehicle that follows the heading reference exactly: enough to exercise the mission logic."""

    north_m: float = 0.0
    east_m: float = 0.0
    down_m: float = 0.0
    heading_rad: float = 0.0
    speed_mps: float = 1.9

    def move(self, heading_rad: float, thruster_on: bool, dt: float) -> None:
        self.heading_rad = heading_rad
        v = self.speed_mps if thruster_on else 0.0
        self.north_m += v * math.cos(heading_rad) * dt
        self.east_m += v * math.sin(heading_rad) * dt


def fly(mission: Mission, vehicle: Unicycle, t0: float, t_max: float, dt: float = 0.1,
        until: tuple[MissionState, ...] = (MissionState.COMPLETE, MissionState.ABORT, MissionState.ARMED)):
    log = MissionLog()
    outs = []
    t = t0
    while t < t_max:
        out = mission.step(vehicle, t)
        log.add(out)
        outs.append(out)
        if out.state in until and t > t0:
            break
        on = out.reference.thruster_on if out.override is None or out.override.thruster_on is None \
            else out.override.thruster_on
        vehicle.move(out.reference.heading_ref_rad, on, dt)
        t += dt
    return log, outs


def _mission(cfg=CFG) -> Mission:
    return Mission.from_config(cfg)


def test_idle_armed_running_complete_with_reasons() -> None:
    m = _mission()
    # legs long enough for a 90 deg turn at 0.8 deg/s (radius 136 m at 1.9 m/s) to settle on the next leg
    m.load([at(0, 0, 0), at(1, 300, 0), at(2, 300, 800)])
    assert m.state == MissionState.IDLE
    with pytest.raises(CommandRefusedError, match="not ARMED"):
        m.start(0.0)
    m.arm(0.0)
    out = m.step(Unicycle(), 0.0)
    assert out.override is not None and out.override.thruster_on is False  # armed: thruster off
    m.start(1.0)
    log, outs = fly(m, Unicycle(), 1.0, 2000.0)
    states = [(tr.from_state, tr.to_state) for tr in m.transitions]
    assert states == [(MissionState.IDLE, MissionState.ARMED), (MissionState.ARMED, MissionState.RUNNING),
                      (MissionState.RUNNING, MissionState.COMPLETE)]
    assert all(tr.reason for tr in m.transitions)
    assert "last item 2" in m.transitions[-1].reason
    assert [(r.seq, r.outcome) for r in log.reports] == [(0, "reached"), (1, "reached"), (2, "reached")]
    assert all(r.closest_m <= r.acceptance_radius_m for r in log.reports)
    # the heading reference never turned faster than 0.8 deg/s while RUNNING
    running = [o for o in outs if o.state == MissionState.RUNNING]
    for a, b in itertools.pairwise(running):
        assert abs(ssa(b.reference.heading_ref_rad - a.reference.heading_ref_rad)) <= math.radians(0.8) * 0.1 + 1e-9
    final = outs[-1]
    assert final.state == MissionState.COMPLETE and final.override is not None
    assert final.override.thruster_on is False


def test_abort_stops_the_thruster_and_raises_the_planes() -> None:
    m = _mission()
    m.load([at(0, 0, 0), at(1, 500, 0)])
    m.arm(0.0)
    m.start(0.0)
    v = Unicycle()
    fly(m, v, 0.0, 20.0, until=())
    tr = m.abort(20.0, "failsafe: navigation lost for 2.0 s")
    assert tr is not None and tr.from_state == MissionState.RUNNING and tr.to_state == MissionState.ABORT
    out = m.step(v, 20.1)
    assert out.state == MissionState.ABORT and out.transitions == (tr,)
    assert out.override is not None and out.override.thruster_on is False
    assert out.override.stern_plane_rad == CFG.mission.abort_stern_plane_rad < 0.0
    assert m.abort(21.0, "again") is None  # idempotent
    m.disarm(30.0)
    assert m.state == MissionState.IDLE


def test_depth_failsafe_aborts() -> None:
    m = _mission()
    m.load([at(0, 0, 0, depth_m=5.0), at(1, 500, 0, depth_m=5.0)])
    m.arm(0.0)
    m.start(0.0)
    out = m.step(Unicycle(down_m=11.0), 0.0)
    assert out.state == MissionState.ABORT
    assert "depth 11.00 m" in out.transitions[-1].reason


def test_a_loiter_item_is_a_full_stop_of_the_stated_length() -> None:
    m = _mission()
    m.load([at(0, 0, 0), stop_at(1, 300, 0, 45.0), at(2, 600, 0)])
    m.arm(0.0)
    m.start(0.0)
    log, outs = fly(m, Unicycle(), 0.0, 2000.0)
    stopped = [o.t_s for o in outs if o.state == MissionState.RUNNING and not o.reference.thruster_on]
    assert stopped, "the stop never happened"
    assert max(stopped) - min(stopped) == pytest.approx(45.0, abs=0.2)
    assert all(o.current_seq == 1 for o in outs if o.state == MissionState.RUNNING and not o.reference.thruster_on)
    assert [(r.seq, r.outcome) for r in log.reports] == [(0, "reached"), (1, "reached"), (2, "reached")]
    assert m.state == MissionState.COMPLETE


def test_a_missed_waypoint_is_passed_and_reported_by_how_much() -> None:
    # GIVEN a vehicle that cannot turn, heading north along a leg offset 25 m from the waypoint
    m = _mission()
    m.load([at(0, 200, 25)])
    m.arm(0.0)
    m.start(0.0)
    v = Unicycle()
    t = 0.0
    while m.state == MissionState.RUNNING and t < 300.0:
        out = m.step(v, t)
        v.move(0.0, True, 0.1)  # ignores the reference
        t += 0.1
    assert m.state == MissionState.COMPLETE
    rep = m.reports[-1]
    assert rep.outcome == "missed" and rep.closest_m == pytest.approx(25.0, abs=0.5)
    assert out is not None


def test_speed_change_and_return_to_launch() -> None:
    # corners turned at the points (the paper's guidance): the 158 deg turn at item 2 toward home has 617 m for the
    # 940 m tangent its fillet wants, so a fillet there is flown wide and missed (the corners' law is
    # test_fillet_guidance's); this test is the speed change and the return
    cfg = cfg_replace(CFG, {"control": {"thruster_mode": "rpm_setpoint"}, "guidance": {"fillet_turns": False}})
    m = _mission(cfg)
    m.load([at(0, 300, 0), change_speed(1, 1.0), at(2, 300, 800), return_to_launch(3)])
    m.arm(0.0)
    m.start(0.0)
    v = Unicycle(north_m=-20.0)
    log, outs = fly(m, v, 0.0, 3000.0)
    assert [(r.seq, r.outcome) for r in log.reports] == [(0, "reached"), (1, "done"), (2, "reached"), (3, "reached")]
    after = [o for o in outs if o.current_seq == 2]
    assert after[0].reference.thruster_rpm_setpoint == pytest.approx(1.0 * cfg.control.rpm_per_mps)
    assert math.hypot(v.north_m + 20.0, v.east_m) <= cfg.guidance.acceptance_radius_m + 0.5  # back at launch


def test_current_identification_then_armed_or_running() -> None:
    m = _mission()
    m.load([at(0, 0, 0), at(1, 300, 0)])
    m.arm(0.0)
    tr = m.start_current_id(0.0)
    dur_s = CFG.mission.current_id_duration_s
    assert tr.to_state == MissionState.CURRENT_ID and "0.450 rad" in tr.reason and f"{dur_s:g} s" in tr.reason
    v = Unicycle()
    out = m.step(v, 0.0)
    assert out.override is not None and out.override.rudder_rad == CFG.mission.current_id_rudder_rad
    assert out.override.thruster_rpm == CFG.mission.current_id_rpm
    # the unicycle does not turn; the manoeuvre ends by its duration
    t = 0.0
    while m.state == MissionState.CURRENT_ID:
        t += 1.0
        m.step(v, t)
    assert m.state == MissionState.ARMED and t == pytest.approx(dur_s)
    assert "circle manoeuvre done" in m.transitions[-1].reason
    # by turns, and straight on into the mission
    cfg = cfg_replace(CFG, {"mission": {"current_id_turns": 2.0}})
    m2 = _mission(cfg)
    m2.load([at(0, 0, 0), at(1, 300, 0)])
    m2.arm(0.0)
    m2.start_current_id(0.0, then_start=True)
    v2 = Unicycle()
    t = 0.0
    while m2.state == MissionState.CURRENT_ID and t < 1000.0:
        t += 0.5
        v2.heading_rad = ssa(v2.heading_rad + math.radians(4.0) * 0.5)  # 4 deg/s turn
        m2.step(v2, t)
    assert m2.state == MissionState.RUNNING
    assert t == pytest.approx(2 * 360.0 / 4.0, abs=1.0)
    assert "2.0" in m2.transitions[-1].reason and "turns" in m2.transitions[-1].reason


def test_refusals_while_flying() -> None:
    m = _mission()
    with pytest.raises(CommandRefusedError, match="no mission"):
        m.arm(0.0)
        m.start(0.0)
    m.load([at(0, 0, 0), at(1, 300, 0)])
    m.start(0.0)
    with pytest.raises(MissionError) as ei:
        m.load([at(0, 0, 0)])
    assert ei.value.code == MissionResult.DENIED
    with pytest.raises(CommandRefusedError):
        m.arm(1.0)


def test_an_unusable_estimate_is_bridged_then_aborts() -> None:
    m = _mission()
    m.load([at(0, 0, 0), at(1, 500, 0)])
    m.arm(0.0)
    m.start(0.0)
    v = Unicycle()
    fly(m, v, 0.0, 10.0, until=())
    bad = Unicycle(north_m=math.nan, east_m=math.nan)
    # GIVEN the estimate turns NaN, THEN the mission steers on the last good one for 5 s ...
    out = m.step(bad, 10.0)
    assert out.state == MissionState.RUNNING and math.isfinite(out.reference.heading_ref_rad)
    out = m.step(bad, 14.9)
    assert out.state == MissionState.RUNNING
    # ... and then aborts, saying why
    out = m.step(bad, 15.0)
    assert out.state == MissionState.ABORT
    assert "navigation unusable" in out.transitions[-1].reason


def test_complete_at_depth_drives_up_then_stops_for_good() -> None:
    m = _mission()
    m.load([at(0, 0, 0, depth_m=5.0), at(1, 300, 0, depth_m=5.0)])
    m.arm(0.0)
    m.start(0.0)
    v = Unicycle(down_m=5.0)
    fly(m, v, 0.0, 1000.0)
    assert m.state == MissionState.COMPLETE
    # GIVEN the mission ends 5 m deep: THEN the thruster stays on and the depth reference goes to 0
    out = m.step(Unicycle(north_m=v.north_m, down_m=5.0), 1000.0)
    assert out.override is None and out.reference.thruster_on
    out = m.step(Unicycle(north_m=v.north_m, down_m=4.0), 1010.0)
    assert out.reference.depth_ref_m < 5.0
    # once at the surface the thruster goes off, and a wave pushing it under does not restart it
    out = m.step(Unicycle(north_m=v.north_m, down_m=0.3), 1040.0)
    assert out.override is not None and out.override.thruster_on is False
    out = m.step(Unicycle(north_m=v.north_m, down_m=0.7), 1041.0)
    assert out.override is not None and out.override.thruster_on is False


def test_the_transit_holds_the_surface_until_released_or_for_transit_max_s_at_most() -> None:
    # GIVEN a dive (items at 5 m after the start) with a transit before it
    cfg = cfg_replace(CFG, {"mission": {"transit_s": 300.0, "transit_max_s": 100.0}})
    items = [at(0, 0, 0), at(1, 2000, 0, depth_m=5.0)]
    for release_at_s in (40.0, None):
        m = _mission(cfg)
        m.load(items)
        m.arm(0.0)
        m.start(0.0)
        v = Unicycle()
        depths = []
        t = 0.0
        while t < 150.0:
            if release_at_s is not None and abs(t - release_at_s) < 1e-6:
                assert m.in_transit
                m.release_transit()  # the vehicle tick: its straight leg flown
            out = m.step(v, t)
            depths.append((t, out.reference.depth_ref_m))
            v.move(out.reference.heading_ref_rad, True, 0.5)
            t = round(t + 0.5, 6)
        end = release_at_s if release_at_s is not None else 100.0
        # THEN the depth reference stays at the surface through the transit, whatever the leg's depth ...
        assert all(d == 0.0 for tt, d in depths if tt < end)
        # ... and goes down from its end (released by the tick, or at transit_max_s after the start)
        assert all(d > 0.0 for tt, d in depths if tt > end + 1.0)
        assert not m.in_transit
    # and without a transit the dive starts at once
    m = _mission()
    m.load(items)
    m.arm(0.0)
    m.start(0.0)
    v = Unicycle()
    m.step(v, 0.0)
    assert not m.in_transit and m.step(v, 5.0).reference.depth_ref_m > 0.0
