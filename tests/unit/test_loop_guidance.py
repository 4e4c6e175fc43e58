"""A crossing too short for its two fillets flown as one loop of the full radius (app/guidance/loop.py): its
geometry, its leg, a kinematic flight of a short-crossing plan, the plan check's verdicts, the log's loop arcs.

The flight is the kinematic vehicle of ``test_fillet_guidance`` (it heads where the rate-limited reference says
and moves at its speed through the water plus the current): the guidance's geometry and sequencing, not the
autopilot (``hrc-auv path-grid`` flies the plant)."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from app.config import Config, replace
from app.guidance.current import FlowEstimate
from app.guidance.fillet import arc_text, turn_radius_m
from app.guidance.loop import LoopLeg, UTurn, loop_courses, make_uturn, plan_uturn
from app.guidance.plan_check import PathNode, leg_shortfalls, plan_loops
from app.mission import Mission, fillet_loops, fillet_shortfalls, item_report_text
from app.mission_files import MissionPlan, read_mission, waypoint, write_mission
from app.runlog import mission_outcome
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ssa
from tests.support.kinematic import U_MPS, kinematic_flight
from tools.analysis.legs import distance_to_path_m, fillet_path, logged_loops, mission_legs

U = 1.9
OMEGA = math.radians(0.8)
ORIGIN = Origin(23.15, -82.36)
R = 183.0
D = 300.0  # a lawnmower's crossing: lines north then south, 300 m apart, right turns
LINE_IN, A, B, LINE_OUT = (0.0, 0.0), (800.0, 0.0), (800.0, D), (0.0, D)


def _points(f: object, n: int = 60) -> list[tuple[float, float]]:
    c, r, t = f.center_ne, f.radius_m, f.turn_rad  # type: ignore[attr-defined]
    b0 = math.atan2(f.in_ne[1] - c[1], f.in_ne[0] - c[0])  # type: ignore[attr-defined]
    return [(c[0] + r * math.cos(b0 + t * k / n), c[1] + r * math.sin(b0 + t * k / n)) for k in range(n + 1)]


def test_the_loop_is_tangent_throughout_of_the_full_radius_and_ends_on_the_next_line_at_its_heading() -> None:
    u = make_uturn(LINE_IN, A, B, LINE_OUT, R)
    assert isinstance(u, UTurn)
    arcs = u.arcs
    # it starts at the corner on the line's course and ends at the next corner on the next line's (due south)
    assert arcs[0].in_ne == A and arcs[0].course_in_rad == pytest.approx(0.0)
    assert math.dist(arcs[-1].out_ne, B) < 1e-6
    assert ssa(arcs[-1].course_out_rad - math.pi) == pytest.approx(0.0, abs=1e-9)
    # every arc of the radius, its ends on its circle, each meeting the next at the same point and course
    for f in arcs:
        assert f.radius_m == R
        for p in (f.in_ne, f.out_ne):
            assert math.dist(p, f.center_ne) == pytest.approx(R, abs=1e-6)
        assert abs(f.turn_rad) < math.pi  # a Fillet each (its corner where the end tangents meet)
    for f, g in itertools.pairwise(arcs):
        assert math.dist(f.out_ne, g.in_ne) < 1e-6
        assert ssa(f.course_out_rad - g.course_in_rad) == pytest.approx(0.0, abs=1e-9)
    # out (left), back (right, two halves), onto the line (left): the outer arcs atan2(h, d/2 + R), h the centres'
    h = math.sqrt(4.0 * R * R - (0.5 * D + R) ** 2)
    theta = math.atan2(h, 0.5 * D + R)
    assert [f.turn_rad for f in arcs] == pytest.approx([-theta, 0.5 * math.pi + theta, 0.5 * math.pi + theta,
                                                        -theta])
    assert u.length_m == pytest.approx(R * (math.pi + 4.0 * theta))  # 888 m
    assert u.length_m == pytest.approx(888.1, abs=0.1)
    # outside the pattern: beyond the lines' ends, its top h + R from the crossing
    assert min(n for f in arcs for n, _ in _points(f)) >= 800.0 - 1e-6
    assert u.offset_from_plan_m == pytest.approx(h + R, abs=0.05)
    assert loop_courses(u) == (arcs[1].course_in_rad, pytest.approx(math.pi + 2.0 * theta))


def test_no_loop_where_the_corners_turn_opposite_ways_or_the_fillets_fit() -> None:
    assert make_uturn(LINE_IN, A, B, (1600.0, D), R) is None  # an S-bend: no CCC of this kind
    assert make_uturn(LINE_IN, A, B, LINE_OUT, 0.45 * D) is None  # 2 R < d: the circles too far apart
    # at 2 R = d the loop is the two fillets' half circle
    half = make_uturn(LINE_IN, A, B, LINE_OUT, 0.5 * D)
    assert half is not None and half.length_m == pytest.approx(math.pi * 0.5 * D, rel=1e-6)

    def still(course: float, turn: float) -> float:
        return R

    assert plan_uturn(LINE_IN, A, (800.0, 400.0), (0.0, 400.0), R, R, still) is None  # 366 m fit in 400 m
    assert plan_uturn(LINE_IN, A, B, LINE_OUT, R, R, still) is not None


def test_the_loops_radius_covers_what_the_current_needs_over_its_courses() -> None:
    # GIVEN a current across the lines, toward the turn (east): the loop flies every course from west of north
    # round through east to south, downstream (east) among them
    def over(course: float, turn: float) -> float:
        return turn_radius_m(U, 0.8, current_east_mps=0.3, course_from_rad=course, turn_rad=turn, margin=1.1)

    corner = over(0.0, 0.5 * math.pi)  # the first corner's arc, north to east: 192 m, 2 x 192 m > 300 m
    u = plan_uturn(LINE_IN, A, B, LINE_OUT, corner, corner, over)
    assert u is not None
    # THEN its radius is the downstream worst case, (U + c)^2 / (U omega) times the margin, for the loop built
    assert u.radius_m == pytest.approx((U + 0.3) ** 2 / (U * OMEGA) * 1.1, rel=1e-3)
    assert u.radius_m >= over(*loop_courses(u)) - 1e-6


def test_the_loop_leg_follows_its_arcs_and_ends_at_the_next_corner() -> None:
    u = make_uturn(LINE_IN, A, B, LINE_OUT, R)
    assert u is not None
    leg = LoopLeg(u)
    assert leg.reach_on_path and leg.exit is None and leg.exit_midpoint_ne == B
    seen = []
    for f in u.arcs:
        for n, e in _points(f, 20)[1:-1]:
            p = leg.locate(n, e)
            assert p.cross_track_m == pytest.approx(0.0, abs=1e-6) and not p.reached
            seen.append(leg._k)
    assert seen == sorted(seen) and set(seen) == {0, 1, 2, 3}
    # 2 m outside the last arc (away from its centre): to the path's right (a left arc), positive
    f = u.arcs[-1]
    b = math.atan2(f.out_ne[1] - f.center_ne[1], f.out_ne[0] - f.center_ne[0]) + 0.05
    p = leg.locate(f.center_ne[0] + (R + 2.0) * math.cos(b), f.center_ne[1] + (R + 2.0) * math.sin(b))
    assert p.cross_track_m == pytest.approx(2.0, abs=1e-6)
    assert leg.locate(B[0] - 0.5, B[1]).reached  # past the end line through the centre and B


def _short_crossings(tmp_path: Path) -> Path:
    """Three 500 m lines 300 m apart, north, south, north: two crossings of 300 m, one right U-turn, one left."""
    ne = [(0.0, 0.0), (500.0, 0.0), (500.0, D), (0.0, D), (0.0, 2 * D), (500.0, 2 * D)]
    items = tuple(waypoint(k, *ORIGIN.to_geodetic(n, e)) for k, (n, e) in enumerate(ne))
    path = tmp_path / "short_crossings.plan"
    write_mission(path, MissionPlan(items, ORIGIN.lat_deg, ORIGIN.lon_deg))
    return path


def _fly(cfg: Config, plan: Path, current_ne: tuple[float, float]) -> tuple[Mission, np.ndarray]:
    """The plan flown by the kinematic vehicle in a current the guidance knows; the track (t, north, east)."""
    assert U == U_MPS
    flow = FlowEstimate(U, current_ne[0], current_ne[1], 0.02, identified=True)
    m, track = kinematic_flight(cfg, plan, current_ne, flow, t_end_s=4000.0)
    return m, np.array(track)


@pytest.mark.parametrize("current_ne", [(0.0, 0.2), (0.0, 0.3), (0.3, 0.0), (-0.2, 0.0)])
def test_a_plan_of_short_crossings_is_flown_on_its_loops_within_the_path_goal(
        tmp_path: Path, current_ne: tuple[float, float]) -> None:
    # GIVEN the app's guidance (fillets, loops, crab + ILOS) and a current it knows, across or along the lines
    plan = _short_crossings(tmp_path)
    m, track = _fly(Config(), plan, current_ne)
    # THEN both crossings are flown as loops (no fillet at their corners) and every item is reached
    assert m.state.name == "COMPLETE" and sorted(m.loops) == [2, 4] and m.fillets == {}
    assert [r.outcome for r in m.reports] == ["reached"] * 6
    # the loop's end corner reached on the loop itself (within a metre), and said so to the ground station
    for seq in (2, 4):
        rep = next(r for r in m.reports if r.seq == seq)
        assert rep.loop is m.loops[seq] and rep.closest_m < 1.0
        assert item_report_text(rep) == f"Reached waypoint #{seq} dist {rep.closest_m:.1f} m"
    # AND every leg within the 10 m RMS goal from the vehicle's own path (the loops' arcs), the plan's largest
    # distance within what the loop needs plus 10 m
    rows = mission_legs(track, m.items, {r.seq: r.t_s for r in m.reports}, (0.0, 0.0), m.fillets,
                        {s: u.arcs for s, u in m.loops.items()})
    assert len(rows) == 6
    assert max(r.rms_from_path_m for r in rows[1:]) < 10.0
    assert max(r.max_from_path_m for r in rows[1:]) < 10.0
    need = max(u.offset_from_plan_m for u in m.loops.values())
    assert max(r.max_from_plan_m for r in rows[1:]) <= need + 10.0
    # AND the lines flown end to end on their planned line (no corner cut): the steady offset within a metre
    assert all(abs(rows[k].mean_xt_m) < 1.0 for k in (1, 3, 5))
    assert all(math.isnan(rows[k].mean_xt_m) for k in (2, 4))  # a loop's leg is all turn


def test_the_plan_check_flies_the_crossings_as_loops_and_still_warns_where_even_the_loop_cannot() -> None:
    cfg = Config().guidance
    items = read_mission(Path(__file__).resolve().parents[2] / "config" / "missions" / "lawnmower.plan").items
    # GIVEN the lawnmower: its five crossings flown as loops, no leg short
    assert fillet_shortfalls(items, cfg, ORIGIN) == []
    loops = fillet_loops(items, cfg, ORIGIN)
    assert [(lp.from_seq, lp.seq) for lp in loops] == [(1, 2), (3, 4), (5, 6), (7, 8), (9, 10)]
    assert all(lp.fillets_m == pytest.approx(2.0 * turn_radius_m(U, 0.8, current_north_mps=0.2, margin=1.1))
               for lp in loops)
    # AND an S-bend between 120 m legs (the corners turn opposite ways: no loop) is still short (still water: a
    # 150 m radius, 300 m of crossing needed)
    nodes = [PathNode(0, 0.0, 0.0, False, U), PathNode(1, 120.0, 0.0, True, U), PathNode(2, 120.0, 280.0, True, U),
             PathNode(3, 240.0, 280.0, False, U)]
    assert plan_loops(nodes, 0.8, 1.1) == []
    assert [s.seq for s in leg_shortfalls(nodes, 0.8, 1.1, loops=True)] == [1, 2, 3]
    # AND the same legs with both corners turning right: one loop, and the legs beside it need no tangent
    nodes[3] = PathNode(3, 0.0, 280.0, False, U)
    assert [lp.seq for lp in plan_loops(nodes, 0.8, 1.1)] == [2]
    assert leg_shortfalls(nodes, 0.8, 1.1, loops=True) == []
    assert [s.seq for s in leg_shortfalls(nodes, 0.8, 1.1)] == [1, 2, 3]  # without loops: as before


def test_the_loop_arcs_in_the_log_give_back_the_loop() -> None:
    u = make_uturn(LINE_IN, A, B, LINE_OUT, R)
    assert u is not None
    texts = [(10.0, 6, "mission: item 2 reached at t=12.00 s, closest 0.4 m")]
    texts += [(10.0, 6, arc_text(2, f, loop=True)) for f in u.arcs]
    assert texts[1][2].startswith("mission: item 2 loop arc R 183.00 m corner")
    out = mission_outcome(texts).to_dict()
    assert "arc" not in out["items"][0] and len(out["items"][0]["loop_arcs"]) == 4
    arcs = logged_loops(out)[2]
    assert len(arcs) == 4
    for f, g in zip(arcs, u.arcs, strict=True):
        assert math.dist(f.center_ne, g.center_ne) < 0.05 and f.turn_rad == pytest.approx(g.turn_rad, abs=1e-4)
    # the per-leg path from them: the crossing's line replaced by the loop
    path = fillet_path([LINE_IN, A, B, LINE_OUT], loops={2: arcs})
    top = (800.0 + u.offset_from_plan_m, 0.5 * D)
    assert distance_to_path_m(path, *top) < 0.1
    assert distance_to_path_m(path, 800.0, 0.5 * D) > 100.0  # the planned crossing is not the path


def test_a_plan_flown_with_loops_lasts_the_loops_not_the_crossings() -> None:
    # the run's length counts each loop's 888 m instead of its 300 m crossing (the harness flies the whole length:
    # without it the lawnmower's app-guidance run at 0.3 m/s ended before its last item)
    from app.config import CONFIG_DIR
    from sim.scenarios import get_scenario, plan_scenario

    cfg = Config()
    lawn = CONFIG_DIR / "missions" / "lawnmower.plan"
    with_loops = plan_scenario(get_scenario("S2", cfg), lawn, cfg).duration_s
    without = plan_scenario(get_scenario("S2", cfg), lawn, replace(cfg, {"guidance": {"loop_turns": False}}))
    assert with_loops - without.duration_s == pytest.approx(1.4 * 5 * (888.1 - 300.0) / cfg.nav.u0_mps, rel=5e-3)
