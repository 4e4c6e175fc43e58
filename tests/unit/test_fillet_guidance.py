"""Fillet turns, the plan check that knows the turn radius, the current in the LOS law, missed-item reports.

The closed-loop checks fly a kinematic vehicle: it heads exactly where the mission's rate-limited heading
reference says and moves at its speed through the water plus the current (no hull dynamics), so what they
test is the guidance's geometry and sequencing, not the autopilot."""

from __future__ import annotations

import dataclasses
import math
import struct
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import pytest

from app.config import CONFIG_DIR, Config, load_config, profile_path, read_toml, replace
from app.guidance.current import CurrentCompensation, FlowEstimate, crab_heading_rad
from app.guidance.fillet import Fillet, FilletLeg, PathPoint, leg_start_m, make_fillet, tangent_length_m, turn_radius_m
from app.guidance.plan_check import PathNode, leg_shortfalls
from app.mission import (
    ItemReport,
    Mission,
    MissionError,
    MissionResult,
    fillet_shortfalls,
    find_issues,
    item_report_text,
)
from app.mission_files import (
    MissionPlan,
    change_speed,
    loiter_time,
    read_mission,
    return_to_launch,
    waypoint,
    write_mission,
)
from drivers.vocab.geo import Origin
from drivers.vocab.messages import GuidanceReference, MissionCommand, MissionItem, ssa
from sim.scenarios import PAPER_GUIDANCE
from tests.support.kinematic import U_MPS, kinematic_flight

OMEGA = math.radians(0.8)
U = 1.9
ORIGIN = Origin(23.15, -82.36)
LAWNMOWER = CONFIG_DIR / "missions" / "lawnmower.plan"


def test_fillet_geometry_at_a_right_angle() -> None:
    # GIVEN a 90 deg right turn at (100, 0): north, then east
    f = make_fillet((0.0, 0.0), (100.0, 0.0), (100.0, 100.0), 40.0)
    assert f is not None
    # THEN the arc is tangent to both legs R before and after the corner, its centre R from each leg
    assert f.turn_rad == pytest.approx(math.pi / 2)
    assert f.tangent_m == pytest.approx(40.0)
    assert f.in_ne == pytest.approx((60.0, 0.0))
    assert f.out_ne == pytest.approx((100.0, 40.0))
    assert f.center_ne == pytest.approx((60.0, 40.0))
    assert math.dist(f.midpoint_ne, f.center_ne) == pytest.approx(40.0)
    assert math.dist(f.midpoint_ne, f.corner_ne) == pytest.approx(40.0 * (math.sqrt(2.0) - 1.0))
    assert f.offset_from_legs_m == pytest.approx(40.0 * (1.0 - math.cos(math.pi / 4)))
    # AND a left turn mirrors it
    g = make_fillet((0.0, 0.0), (100.0, 0.0), (100.0, -100.0), 40.0)
    assert g is not None and g.turn_rad == pytest.approx(-math.pi / 2) and g.center_ne == pytest.approx((60.0, -40.0))


def test_fillet_capped_by_the_leg_shrinks_its_radius() -> None:
    f = make_fillet((0.0, 0.0), (100.0, 0.0), (100.0, 100.0), 80.0, max_tangent_m=50.0)
    assert f is not None and f.tangent_m == pytest.approx(50.0) and f.radius_m == pytest.approx(50.0)
    assert make_fillet((0.0, 0.0), (100.0, 0.0), (200.0, 0.1), 80.0) is None  # straight through: no arc


def test_turn_radius_from_the_rate_limit_and_the_current() -> None:
    assert turn_radius_m(U, 0.8) == pytest.approx(U / OMEGA)  # 136 m in still water
    assert turn_radius_m(U, 0.8, current_north_mps=0.2) == pytest.approx((U + 0.2) ** 2 / (U * OMEGA))
    # an arc flown only upstream needs less than the downstream worst case
    up = turn_radius_m(U, 0.8, current_north_mps=0.2, course_from_rad=math.pi - 0.3, turn_rad=0.6)
    assert up < U / OMEGA


@pytest.mark.parametrize("beta_deg", [0.0, 60.0, 135.0, 250.0])
def test_a_ground_circle_of_that_radius_keeps_the_heading_rate_within_the_limit(beta_deg: float) -> None:
    # GIVEN a 0.3 m/s current and the radius for it (no margin)
    cn, ce = 0.3 * math.cos(math.radians(beta_deg)), 0.3 * math.sin(math.radians(beta_deg))
    r = turn_radius_m(U, 0.8, current_north_mps=cn, current_east_mps=ce)
    # WHEN a circle of that radius is flown over the ground (heading: crab onto each course)
    n = 3600
    courses = [2.0 * math.pi * k / n for k in range(n + 1)]
    heads = [crab_heading_rad(c, U, cn, ce) for c in courses]
    rates = []
    for k in range(n):
        c = courses[k]
        vg = math.sqrt(U * U - (-cn * math.sin(c) + ce * math.cos(c)) ** 2) + cn * math.cos(c) + ce * math.sin(c)
        dt = r * (courses[k + 1] - c) / vg
        rates.append(ssa(heads[k + 1] - heads[k]) / dt)
    # THEN the heading never turns faster than the 0.8 deg/s limit, and reaches it (the radius is the least)
    assert max(rates) <= OMEGA * 1.001
    assert max(rates) >= OMEGA * 0.99


def test_crab_heading_makes_good_the_course() -> None:
    chi = math.radians(30.0)
    psi = crab_heading_rad(chi, U, 0.1, -0.25)
    vn, ve = U * math.cos(psi) + 0.1, U * math.sin(psi) - 0.25
    assert math.atan2(ve, vn) == pytest.approx(chi, abs=1e-12)


def test_the_crab_term_falls_back_to_plain_los() -> None:
    comp = CurrentCompensation("crab", 40.0, 0.3, 50.0, 0.05, U)
    known = FlowEstimate(U, 0.0, 0.2, 0.02, identified=True)
    assert comp.heading(0.0, 0.0, 0.1, known).mode == "crab"
    for flow in (None, FlowEstimate(U, 0.0, 0.2, 0.2, identified=True), FlowEstimate(U, 0.0, 0.2, 0.02),
                 FlowEstimate(U, 0.0, 0.2, math.nan, identified=True)):
        step = comp.heading(0.0, 0.0, 0.1, flow)
        assert step.mode == "plain" and step.heading_rad == 0.0


def _fly_line(mode: str, flow: FlowEstimate | None, current_e: float = 0.2, t_end_s: float = 2000.0) -> float:
    """Kinematic: a north line, current to the east; the heading follows the target at 0.8 deg/s at most."""
    comp = CurrentCompensation(mode, 40.0, 0.3, 50.0, 0.05, U)
    n, e, psi, dt = 0.0, 0.0, 0.0, 0.5
    for _ in range(int(t_end_s / dt)):
        target = comp.heading(0.0, e, dt, flow).heading_rad
        psi += max(-OMEGA * dt, min(OMEGA * dt, ssa(target - psi)))
        n += dt * U * math.cos(psi)
        e += dt * (U * math.sin(psi) + current_e)
    return e


def test_plain_los_settles_off_the_line_and_the_compensations_remove_it() -> None:
    y_plain = _fly_line("none", None)
    assert y_plain == pytest.approx(40.0 * math.tan(math.asin(0.2 / U)), rel=0.02)  # 4.2 m downstream
    flow = FlowEstimate(U, 0.0, 0.2, 0.02, identified=True)
    assert abs(_fly_line("crab", flow)) < 0.05
    assert abs(_fly_line("ilos", None)) < 0.05
    assert abs(_fly_line("crab+ilos", flow)) < 0.05
    # a wrong estimate (half the current): the crab term alone leaves half, ILOS beside it removes it
    half = FlowEstimate(U, 0.0, 0.1, 0.02, identified=True)
    assert _fly_line("crab", half) == pytest.approx(0.5 * y_plain, rel=0.1)
    assert abs(_fly_line("crab+ilos", half)) < 0.05


def test_the_integral_los_winds_only_near_the_line_and_on_straights() -> None:
    comp = CurrentCompensation("ilos", 40.0, 0.5, 50.0, 0.05, U, ilos_band_m=5.0)
    comp.heading(0.0, 20.0, 1.0, None)  # approaching the line after a turn: outside the band
    assert comp.y_int_m == 0.0
    comp.heading(0.0, 3.0, 1.0, None, integrate=False)  # on an arc
    assert comp.y_int_m == 0.0
    comp.heading(0.0, 3.0, 1.0, None)
    assert comp.y_int_m == pytest.approx(40.0 * 3.0 / (3.0**2 + 40.0**2))
    for _ in range(10000):
        comp.heading(0.0, 3.0, 1.0, None)
    assert comp.y_int_m == 50.0  # clamped


def test_fillet_leg_segments_and_the_reached_line() -> None:
    f = make_fillet((0.0, 0.0), (500.0, 0.0), (500.0, 500.0), 100.0)
    assert f is not None
    leg = FilletLeg((0.0, 0.0), (500.0, 0.0), None, f)
    assert leg.locate(200.0, 3.0).segment == "straight"
    assert leg.locate(200.0, 3.0).cross_track_m == pytest.approx(3.0)
    p = leg.locate(401.0, 0.0)
    assert p.segment == "exit_arc" and not p.reached
    mid = f.midpoint_ne
    assert not leg.locate(mid[0] - 1.0, mid[1] - 1.0).reached
    assert leg.locate(mid[0] + 0.5, mid[1] + 1.0).reached
    # the next leg starts on the same arc's second half, then the straight from its end
    nxt = FilletLeg((500.0, 0.0), (500.0, 500.0), f, None)
    assert nxt.locate(mid[0] + 0.5, mid[1] + 1.0).segment == "entry_arc"
    assert nxt.locate(500.0, 101.0).segment == "straight"


def _kinematic_flight(cfg: Config, plan: Path | str, current_ne: tuple[float, float], flow: FlowEstimate | None,
                      t_end_s: float = 6000.0) -> tuple[Mission, list[tuple[float, float, float]]]:
    """The mission flown by the kinematic vehicle (module docstring); the track (t, north, east)."""
    assert U == U_MPS  # the tests' speed is the kinematic vehicle's
    return kinematic_flight(cfg, plan, current_ne, flow, t_end_s)


def test_the_lawnmower_flown_with_fillets_keeps_to_its_arcs_and_reaches_every_corner() -> None:
    # GIVEN fillet mode with crab + ILOS, a 0.2 m/s current to the east, known to the guidance, the crossings'
    # fillets shrunk to share them (no loops: guidance.loop_turns off)
    cfg = replace(Config(), {"guidance": {"fillet_turns": True, "current_feedforward": True, "integral_los": True,
                                          "loop_turns": False}})
    flow = FlowEstimate(U, 0.0, 0.2, 0.02, identified=True)
    m, track = _kinematic_flight(cfg, LAWNMOWER, (0.0, 0.2), flow)
    # THEN every item is reported, in order
    assert [r.seq for r in m.reports] == list(range(12))
    assert sorted(m.fillets) == list(range(1, 11))
    # AND the 300 m crossing legs are shared by their two 90 deg fillets (150 m each, not the 183 m wanted)
    assert all(m.fillets[k].tangent_m == pytest.approx(150.0, rel=1e-6) for k in range(1, 11))
    # AND the corners turning out of the downstream course, where the shrunk arc asks more than the rate limit
    # gives, are passed outside their midpoint; every other corner is reached at it
    need = turn_radius_m(U, 0.8, current_east_mps=0.2)
    assert need > 150.0
    by_seq = {r.seq: r for r in m.reports}
    assert [k for k in range(1, 11) if by_seq[k].outcome == "missed"] == [2, 4, 6, 8, 10]
    assert all(by_seq[k].closest_m < 1.5 for k in (1, 3, 5, 7, 9))
    assert all(by_seq[k].closest_m < 20.0 for k in (2, 4, 6, 8, 10))
    from tools.analysis.legs import distance_to_path_m, fillet_path

    path = fillet_path([(it.north_m, it.east_m) for it in m.items], m.fillets)
    far = max(distance_to_path_m(path, n, e) for _, n, e in track[200:])
    assert far < 20.0


def test_corners_across_a_speed_change_and_before_the_return_home_stops_excepted(tmp_path: Path) -> None:
    # GIVEN a box: 0 -> 1 (speed change) -> 2 (a 30 s hold) -> 3 -> home
    geo = [ORIGIN.to_geodetic(n, e) for n, e in ((0.0, 0.0), (800.0, 0.0), (800.0, 800.0), (0.0, 800.0))]
    items = (waypoint(0, *geo[0]), waypoint(1, *geo[1]), change_speed(2, 1.9), waypoint(3, *geo[2], hold_s=30.0),
             waypoint(4, *geo[3]), return_to_launch(5))
    plan = tmp_path / "box.plan"
    write_mission(plan, MissionPlan(items, 23.15, -82.36))
    cfg = replace(Config(), {"guidance": {"fillet_turns": True, "plan_current_mps": 0.0}})
    m, _ = _kinematic_flight(cfg, plan, (0.0, 0.0), None)
    # THEN the corners flown through have arcs (item 1 across the speed change, item 4 before home); the hold not
    assert sorted(m.fillets) == [1, 4]
    assert m.fillets[4].course_out_rad == pytest.approx(-math.pi / 2)  # toward the launch point, due west
    assert [r.seq for r in m.reports] == list(range(6))
    assert [r.outcome for r in m.reports] == ["reached", "reached", "done", "reached", "reached", "reached"]
    assert m.state.name == "COMPLETE"


def test_the_app_flies_fillets_and_the_current_by_default_the_paper_profile_the_old_law() -> None:
    # the app's defaults: fillets, crab feed-forward and integral LOS (a user's plan), in the file and the model
    for g in (Config().guidance, load_config().guidance):
        assert g.fillet_turns and g.current_feedforward and g.integral_los
    # the paper's guidance (S1..S5): plain LOS, a corner reached within the acceptance radius of the point itself
    paper = replace(Config(), read_toml(profile_path(PAPER_GUIDANCE)))
    assert not (paper.guidance.fillet_turns or paper.guidance.current_feedforward or paper.guidance.integral_los)
    m, _ = _kinematic_flight(paper, LAWNMOWER, (0.0, 0.0), None)
    assert m.fillets == {}
    assert [r.seq for r in m.reports] == list(range(12))


def _stop_then_corner() -> tuple[MissionItem, ...]:
    """S2's leg from its full stop to C, alone: 0 -> a 60 s stop at 450 m -> C at 900 m -> a 150 deg turn."""
    d = math.radians(150.0)
    pts = ((0.0, 0.0), (450.0, 0.0), (900.0, 0.0), (900.0 + 900.0 * math.cos(d), 900.0 * math.sin(d)))
    geo = [ORIGIN.to_geodetic(n, e) for n, e in pts]
    return (waypoint(0, *geo[0]), loiter_time(1, *geo[1], 60.0), waypoint(2, *geo[2]), waypoint(3, *geo[3]))


def test_a_leg_after_a_stop_keeps_its_straight_before_the_arc() -> None:
    # GIVEN the app's guidance with 50 m of straight from rest (the default is 0: docs/path-following.md), S2's
    # stop-to-C leg (450 m, then 150 deg: the arc wants 680 m of tangent)
    cfg = replace(Config(), {"guidance": {"restart_straight_m": 50.0}})
    m = Mission(cfg.guidance, cfg.mission, cfg.control, ORIGIN)
    m.load(_stop_then_corner())
    m.arm(0.0)
    m.start(0.0)

    @dataclass
    class Nav:
        north_m: float
        east_m: float
        down_m: float
        heading_rad: float

    # WHEN a kinematic vehicle flies it, standing still while the thruster is off
    nav, dt, restart = Nav(0.0, 0.0, 0.0, 0.0), 0.5, None
    for k in range(8000):
        out = m.step(nav, k * dt, None)
        if any(r.seq == 1 for r in out.reports):
            restart = (nav.north_m, nav.east_m)  # the stop ended here: the next leg starts from rest
        if out.state.name != "RUNNING":
            break
        nav.heading_rad = psi = out.reference.heading_ref_rad
        u = U if out.reference.thruster_on else 0.0
        nav.north_m += dt * u * math.cos(psi)
        nav.east_m += dt * u * math.sin(psi)
    assert restart is not None and m.state.name == "COMPLETE"
    # THEN C's arc begins guidance.restart_straight_m along the leg from where the vehicle stopped, not at once
    # (without the straight it began at the stop, its whole tangent taken from a leg flown from rest)
    f = m.fillets[2]
    leg_m = math.dist(restart, f.corner_ne)
    assert f.tangent_m == pytest.approx(leg_m - 50.0, abs=1e-6)
    assert math.dist(restart, f.in_ne) == pytest.approx(50.0, abs=1e-6)
    # AND the rule is the guidance's (app.guidance.fillet.leg_start_m): from rest the straight, after a corner
    # the entry arc's tangent, under way through a point nothing
    assert leg_start_m(0.0, from_rest=True, restart_straight_m=50.0) == 50.0
    assert leg_start_m(120.0, from_rest=True, restart_straight_m=50.0) == 120.0
    assert leg_start_m(0.0, from_rest=False, restart_straight_m=50.0) == 0.0
    # AND the plan check asks for that straight plus the tangent, and says which is which
    short = {s.seq: s for s in fillet_shortfalls(_stop_then_corner(), cfg.guidance, ORIGIN)}
    t = tangent_length_m(math.radians(150.0), turn_radius_m(U, 0.8, current_north_mps=0.2, margin=1.1))
    assert short[2].from_rest and short[2].shortest_m == pytest.approx(50.0 + t)
    assert "50 m of straight from rest" in short[2].text()


def test_the_plan_check_names_the_short_legs_and_the_shortest_that_works() -> None:
    # (the crossings' fillets shrunk to share them: no loops)
    cfg = replace(Config(), {"guidance": {"fillet_turns": True, "loop_turns": False}}).guidance
    items = read_mission(LAWNMOWER).items
    short = fillet_shortfalls(items, cfg, ORIGIN)
    # the five 300 m crossings; each needs two tangents of (U + 0.2)^2 / (U omega) * 1.1 at 90 deg
    t = tangent_length_m(math.pi / 2, turn_radius_m(U, 0.8, current_north_mps=0.2, margin=1.1))
    assert [s.seq for s in short] == [2, 4, 6, 8, 10]
    assert all(s.shortest_m == pytest.approx(2.0 * t) and s.leg_m == pytest.approx(300.0, abs=0.01)
               for s in short)
    # still water and no margin: 2 x 136 m fit in 300 m
    calm = cfg.model_copy(update={"plan_current_mps": 0.0, "turn_radius_margin": 1.0})
    assert fillet_shortfalls(items, calm, ORIGIN) == []
    # warned about (the default policy), refused with MAV_MISSION_INVALID when so configured
    issues = [i for i in find_issues(items, cfg, ORIGIN) if i.rule == "fillet leg"]
    assert [i.item_seq for i in issues] == [2, 4, 6, 8, 10] and not any(i.refuse for i in issues)
    assert f"at least {2.0 * t:.0f} m" in issues[0].message
    refuse = cfg.model_copy(update={"short_leg_policy": "refuse"})
    with pytest.raises(MissionError) as e:
        Mission(refuse, Config().mission, Config().control, ORIGIN).load(items)
    assert e.value.item_seq == 2 and e.value.code == MissionResult.INVALID


def test_the_plan_check_stops_the_chain_at_a_stop() -> None:
    nodes = [PathNode(0, 0.0, 0.0, False, U), PathNode(1, 100.0, 0.0, False, U), PathNode(2, 100.0, 100.0, True, U),
             PathNode(3, 0.0, 100.0, False, U)]
    # item 1 holds (a stop): no fillet there; item 2 is a 90 deg corner between 100 m legs
    short = leg_shortfalls(nodes, 0.8, 1.0)
    assert [(s.seq, s.from_seq) for s in short] == [(2, 1), (3, 2)]
    assert short[0].tangent_start_m == 0.0 and short[0].tangent_end_m == pytest.approx(U / OMEGA)


def test_a_missed_item_is_said_with_its_miss_distance_the_way_ardupilot_words_it() -> None:
    rep = ItemReport(10.0, 4, int(MissionCommand.NAV_WAYPOINT), "missed", 10.8, 10.0)
    assert rep.miss_m == pytest.approx(0.8)
    assert item_report_text(rep) == "Passed waypoint #4 dist 10.8 m: missed by 0.8 m (acceptance radius 10 m)"
    ok = ItemReport(10.0, 3, int(MissionCommand.NAV_WAYPOINT), "reached", 4.0, 10.0)
    assert ok.miss_m == 0.0 and item_report_text(ok) == "Reached waypoint #3 dist 4.0 m"
    assert item_report_text(ItemReport(1.0, 2, int(MissionCommand.DO_CHANGE_SPEED), "done")) is None


def test_the_plan_file_check_before_a_dive(tmp_path: Path) -> None:
    from tools.analysis.plan_turns import PlanTurnsInputError, check_plan_file

    no_loops = replace(Config(), {"guidance": {"loop_turns": False}})
    r = check_plan_file(LAWNMOWER, no_loops)
    assert [c.seq for c in r.corners] == list(range(1, 11))
    assert [s.seq for s in r.short_legs] == [2, 4, 6, 8, 10] and r.loops == []
    assert "make it at least 366 m" in r.lines()[-1]
    # an identified current along the lines (north): the crossings' arcs need less than the any-direction case
    along = check_plan_file(LAWNMOWER, no_loops, current_ne_mps=(0.2, 0.0))
    assert all(s.shortest_m < r.short_legs[0].shortest_m for s in along.short_legs)
    with pytest.raises(PlanTurnsInputError, match=r"nope\.plan"):
        check_plan_file(tmp_path / "nope.plan", Config())


def test_the_upload_check_uses_the_current_once_identified() -> None:
    # GIVEN a mission in fillet mode that knows the current flows along the lawnmower's lines (north), its
    # crossings' fillets shrunk to share them (no loops)
    cfg = replace(Config(), {"guidance": {"fillet_turns": True, "loop_turns": False}})
    m = Mission.from_config(cfg)
    items = read_mission(LAWNMOWER).items
    unknown = [w for w in m.load(items) if w.rule == "fillet leg"]
    m.flow = FlowEstimate(U, 0.2, 0.0, 0.02, identified=True)
    known = [w for w in m.load(items) if w.rule == "fillet leg"]
    # THEN the warning says so, and asks less of the crossings than the any-direction case
    assert "in any direction" in unknown[0].message and "as identified" in known[0].message
    assert len(known) == len(unknown) == 5


def test_the_paper_scenarios_fly_the_papers_guidance_a_users_plan_the_apps(tmp_path: Path) -> None:
    from sim.harness import MissionController
    from sim.scenarios import SCENARIOS, get_scenario, plan_scenario
    from tools.harness.sitl import SitlOptions, build_commands

    cfg = load_config()
    # GIVEN the paper's scenarios: each carries the paper's guidance, and S2's mission is flown with it
    for name in ("S1", "S2", "S3", "S4", "S5"):
        assert get_scenario(name, cfg).profiles == (PAPER_GUIDANCE,)
    assert "straight" in SCENARIOS and get_scenario("straight", cfg).profiles == ()
    s2 = get_scenario("S2", cfg)
    g = MissionController(cfg, s2, record=False).pilot.cfg.guidance
    assert not (g.fillet_turns or g.current_feedforward or g.integral_los)
    # WHEN the same plan is flown as a user's (--mission): the app's guidance
    user = plan_scenario(s2, CONFIG_DIR / "missions" / "a_to_e.plan", cfg)
    assert user.profiles == ()
    g = MissionController(cfg, user, record=False).pilot.cfg.guidance
    assert g.fillet_turns and g.current_feedforward and g.integral_los
    # AND in the SITL the app gets the paper's profile for S2's own plan only
    def app_cmd(opts: SitlOptions) -> list[str]:
        return build_commands(opts, tmp_path, tmp_path, 1, 2, tmp_path / "m.plan")[1]

    assert app_cmd(SitlOptions(scenario="S5")).count("--profile") == 2 and "paper" in app_cmd(SitlOptions())
    assert "paper" not in app_cmd(SitlOptions(mission=str(LAWNMOWER)))
    assert "paper" not in app_cmd(SitlOptions(no_mission=True))


# ------------------------------------------------------------------------------------------------------------
# The per-leg geometry against the per-sample formulas it replaced (the guidance's cost per sample)
# ------------------------------------------------------------------------------------------------------------


def _bits(v: object) -> object:
    """A value compared bit for bit: a float by its IEEE bytes (NaN equals NaN, -0.0 differs from 0.0)."""
    return struct.pack("<d", v) if isinstance(v, float) else v


class _PerSampleLeg:
    """``FilletLeg.locate`` as it was before its geometry was computed once per leg: every expression evaluated
    at every sample, from the ``Fillet``'s fields."""

    def __init__(self, leg: FilletLeg) -> None:
        self.waypoint_ne, self.entry, self.exit = leg.waypoint_ne, leg.entry, leg.exit
        self.line_from_ne, self.line_to_ne, self.segment = leg.line_from_ne, leg.line_to_ne, leg.segment

    @staticmethod
    def _arc(f: Fillet, n: float, e: float) -> tuple[float, float]:
        rn, re = n - f.center_ne[0], e - f.center_ne[1]
        return ssa(math.atan2(re, rn) + f.direction * 0.5 * math.pi), f.direction * (f.radius_m - math.hypot(rn, re))

    @staticmethod
    def _beyond(f: Fillet, course: float, n: float, e: float) -> bool:
        return (n - f.center_ne[0]) * math.cos(course) + (e - f.center_ne[1]) * math.sin(course) >= 0.0

    def locate(self, n: float, e: float) -> tuple[object, ...]:
        if self.segment == "entry_arc" and self._beyond(self.entry, self.entry.course_out_rad, n, e):
            self.segment = "straight"
        (n0, e0), (n1, e1) = self.line_from_ne, self.line_to_ne
        length = math.hypot(n1 - n0, e1 - e0)
        alpha = math.atan2(e1 - e0, n1 - n0) if length > 1e-9 else (
            self.exit.course_in_rad if self.exit is not None else math.atan2(self.waypoint_ne[1] - e,
                                                                             self.waypoint_ne[0] - n))
        rn, re = n - n0, e - e0
        s = rn * math.cos(alpha) + re * math.sin(alpha)
        y = -rn * math.sin(alpha) + re * math.cos(alpha)
        if self.segment == "straight" and self.exit is not None and s >= length:
            self.segment = "exit_arc"
        if self.segment == "entry_arc":
            return (*self._arc(self.entry, n, e), math.nan, "entry_arc", False, False)
        if self.segment == "exit_arc":
            reached = self._beyond(self.exit, self.exit.course_mid_rad, n, e)
            return (*self._arc(self.exit, n, e), math.nan, "exit_arc", reached, True)
        return (alpha, y, s, "straight", False, s >= length)


def _per_sample_law(c: CurrentCompensation, y_int: float, course: float, y: float, dt: float,
                    flow: FlowEstimate | None, integrate: bool) -> tuple[float, float]:
    """``CurrentCompensation``'s law as it was, its mode read at every sample: (heading, the new integral)."""
    delta, use_ilos, y_eff = c.lookahead_m, c.mode in ("ilos", "crab+ilos"), y
    if use_ilos:
        if integrate and dt > 0.0 and math.isfinite(y) and abs(y) <= min(delta, c.ilos_band_m):
            y_cur = y + c.ilos_gain * y_int
            y_int = max(-c.ilos_limit_m, min(c.ilos_limit_m, y_int + dt * delta * y / (y_cur * y_cur + delta * delta)))
        y_eff = y + c.ilos_gain * y_int
    heading = ssa(course - math.atan2(y_eff, delta))
    if c.mode in ("crab", "crab+ilos") and flow is not None and flow.usable(c.std_max_mps):
        u = flow.speed_through_water_mps
        u = u if math.isfinite(u) and u > 0.5 * c.cruise_speed_mps else c.cruise_speed_mps
        heading = crab_heading_rad(heading, u, flow.current_north_mps, flow.current_east_mps)
    return heading, y_int


def test_the_leg_geometry_kept_per_leg_steers_as_the_per_sample_formulas_bit_for_bit(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # GIVEN the lawnmower flown with fillets, crab + ILOS, in a current the guidance knows (every segment kind,
    # corners both ways, the straights' integral), its flow changing at every sample as the estimate's does; its
    # crossings' fillets shrunk to share them, as when this was written (guidance.loop_turns off)
    cfg = replace(Config(), {"guidance": {"fillet_turns": True, "current_feedforward": True, "integral_los": True,
                                          "loop_turns": False}})
    located: list[tuple[FilletLeg, float, float, PathPoint]] = []
    laws: list[tuple[CurrentCompensation, float, tuple[object, ...], float, float]] = []
    locate, law = FilletLeg.locate, CurrentCompensation.heading_rad

    def spy_locate(leg: FilletLeg, n: float, e: float) -> PathPoint:
        p = locate(leg, n, e)
        located.append((leg, n, e, p))
        return p

    def spy_law(comp: CurrentCompensation, *args: object) -> float:
        y0 = comp.y_int_m
        h = law(comp, *args)  # type: ignore[arg-type]
        laws.append((comp, y0, args, h, comp.y_int_m))
        return h

    monkeypatch.setattr(FilletLeg, "locate", spy_locate)
    monkeypatch.setattr(CurrentCompensation, "heading_rad", spy_law)
    m = Mission.from_config(cfg)
    m.load(read_mission(LAWNMOWER).items)
    m.arm(0.0)
    m.start(0.0)
    nav = SimpleNamespace(north_m=0.0, east_m=0.0, down_m=0.0, heading_rad=0.0)
    dt = 0.1
    for k in range(int(6000.0 / dt)):
        flow = FlowEstimate(U + 0.01 * math.sin(0.1 * k), 0.002 * math.cos(0.03 * k), 0.2, 0.02, identified=True)
        out = m.step(nav, k * dt, flow)
        if out.state.name != "RUNNING":
            break
        psi = out.reference.heading_ref_rad
        nav.heading_rad = psi
        nav.north_m += dt * U * math.cos(psi)
        nav.east_m += dt * (U * math.sin(psi) + 0.2)
    assert [r.seq for r in m.reports] == list(range(12))  # the whole plan flown
    # (the mission builds its reference by position: the fields in the order it passes them)
    assert [f.name for f in dataclasses.fields(GuidanceReference)] == [
        "t_s", "heading_ref_rad", "depth_ref_m", "thruster_on", "heading_ref_rate_radps", "active_waypoint",
        "distance_to_waypoint_m", "thruster_rpm_setpoint"]
    # THEN every path point is the per-sample formulas' own, bit for bit, each leg's segments followed alike
    refs: dict[int, _PerSampleLeg] = {}
    for leg, n, e, p in located:
        ref = refs.setdefault(id(leg), _PerSampleLeg(FilletLeg(leg.start_ne, leg.waypoint_ne, leg.entry, leg.exit)))
        assert tuple(map(_bits, p)) == tuple(map(_bits, ref.locate(n, e))), (n, e, p)
    assert {p.segment for *_, p in located} == {"entry_arc", "straight", "exit_arc"}
    assert len(refs) == 12
    # AND the exit arc's midpoint kept with the leg is the fillet's
    assert all(leg.exit_midpoint_ne == (leg.exit.midpoint_ne if leg.exit else None) for leg, *_ in located)
    # AND every heading of the current's law, and its integral, are the per-sample law's
    assert len(laws) == len(located) - sum(p.reached for *_, p in located)  # none at a corner's reached line
    for comp, y0, args, h, y1 in laws:
        assert (_bits(h), _bits(y1)) == tuple(map(_bits, _per_sample_law(comp, y0, *args)))  # type: ignore[arg-type]
    assert sum(1 for *_, y0, _, _, y1 in laws if y1 != y0) > 1000  # the integral did wind (ILOS exercised)
