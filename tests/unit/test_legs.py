"""Per-leg figures (tools.analysis.legs) on synthetic tracks whose answers are known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.guidance.fillet import arc_text, make_fillet, parse_arc_text
from app.mission_files import change_speed, return_to_launch
from app.runlog import mission_outcome
from drivers.vocab.messages import MissionCommand, MissionItem
from tools.analysis.legs import (
    LegsInputError,
    distance_to_path_m,
    fillet_path,
    folder_legs,
    format_table,
    leg_figures,
    legs_json,
    logged_arcs,
    mission_legs,
)

POINTS = [(0.0, 0.0), (1000.0, 0.0), (1000.0, 1000.0)]


def _track_offset(offset_m: float) -> np.ndarray:
    """North along e = offset (right of the first leg), then east along n = 1000 - offset, at 2 m/s."""
    t1 = np.arange(0.0, 500.0, 1.0)
    leg1 = np.column_stack([t1, 2.0 * t1, np.full_like(t1, offset_m)])
    t2 = np.arange(500.0, 1000.0, 1.0)
    leg2 = np.column_stack([t2, np.full_like(t2, 1000.0 - offset_m), 2.0 * (t2 - 500.0)])
    return np.vstack([leg1, leg2])


def test_a_constant_offset_is_the_mean_and_the_rms_and_the_largest_distance() -> None:
    rows = leg_figures(_track_offset(3.0), POINTS, [0.0, 499.5, 999.5], settle_m=50.0)
    assert [r.leg for r in rows] == [0, 1, 2]
    r1, r2 = rows[1], rows[2]
    assert r1.mean_xt_m == pytest.approx(3.0) and r1.rms_xt_m == pytest.approx(3.0)
    assert r2.mean_xt_m == pytest.approx(3.0)  # 3 m south of an eastward leg: right of it too
    assert r1.max_from_plan_m == pytest.approx(3.0) and r1.time_s == pytest.approx(499.5)
    assert r1.steady_samples > 400
    assert "mean xt" in format_table(rows, "t")


def test_the_distance_from_the_fillet_path() -> None:
    f = make_fillet(POINTS[0], POINTS[1], POINTS[2], 200.0)
    assert f is not None
    path = fillet_path(POINTS, {1: f})
    assert [s.arc is not None for s in path] == [False, True, False]
    # the arc's midpoint is on the path; the corner is R (sqrt 2 - 1) from it, and on the polyline
    assert distance_to_path_m(path, *f.midpoint_ne) == pytest.approx(0.0, abs=1e-9)
    assert distance_to_path_m(path, *POINTS[1]) == pytest.approx(200.0 * (math.sqrt(2.0) - 1.0))
    assert distance_to_path_m(fillet_path(POINTS), *f.midpoint_ne) == pytest.approx(200.0 * (1 - math.cos(math.pi / 4)))
    # the figures against it: the polyline track is, at most, the corner's distance from the arc
    rows = leg_figures(_track_offset(0.0), POINTS, [0.0, 499.5, 999.5], {1: f})
    assert rows[1].max_from_path_m == pytest.approx(200.0 * (math.sqrt(2.0) - 1.0), rel=0.02)
    assert rows[1].max_from_plan_m == pytest.approx(0.0, abs=1e-9)


def test_refusals_are_worded_in_the_libraries_terms() -> None:
    with pytest.raises(LegsInputError, match="track must be rows"):
        leg_figures(np.zeros(5), POINTS, [1.0])
    with pytest.raises(LegsInputError, match="settle_m"):
        leg_figures(_track_offset(0.0), POINTS, [1.0], settle_m=-1.0)


def test_an_item_without_a_point_ends_no_leg() -> None:
    # a speed change between the two waypoints: the second leg still runs from the first corner
    pts = [POINTS[0], POINTS[1], None, POINTS[2]]
    rows = leg_figures(_track_offset(3.0), pts, [0.0, 499.5, 499.5, 999.5])
    assert [r.leg for r in rows] == [0, 1, 3]
    assert rows[2].length_m == pytest.approx(1000.0) and rows[2].mean_xt_m == pytest.approx(3.0)


def _wp(seq: int, n: float, e: float) -> MissionItem:
    return MissionItem(seq=seq, command=int(MissionCommand.NAV_WAYPOINT), lat_deg=1.0, lon_deg=1.0, north_m=n,
                       east_m=e)


def test_a_mission_with_a_speed_change_and_a_return_to_launch_gives_its_legs() -> None:
    """GIVEN waypoints, a speed change between them and a return to launch (the launch the track's start),
    each finished at the track's corner times THEN the legs are those of the points, the return leg ends at
    the launch point; an item never finished ends the legs."""
    items = [_wp(0, 0.0, 0.0), change_speed(1, 1.5), _wp(2, 1000.0, 0.0), _wp(3, 1000.0, 1000.0),
             return_to_launch(4)]
    track = _track_offset(3.0)
    rows = mission_legs(track, items, {0: 0.0, 1: 0.0, 2: 499.5, 3: 999.5}, (0.0, 0.0), settle_m=50.0)
    assert [r.leg for r in rows] == [0, 2, 3] and rows[1].mean_xt_m == pytest.approx(3.0)
    assert mission_legs(track, items, {}, (0.0, 0.0)) == []
    back = np.vstack([track, [[1500.0, 1000.0 - 3.0, 1000.0]]])
    rows = mission_legs(back, items, {0: 0.0, 1: 0.0, 2: 499.5, 3: 999.5, 4: 1500.0}, (0.0, 0.0))
    assert rows[-1].leg == 4 and rows[-1].length_m == pytest.approx(math.hypot(1000.0, 1000.0))
    js = legs_json(rows)
    assert js[0]["leg"] == 0 and set(js[0]) >= {"mean_xt_m", "max_from_path_m", "time_s"}
    assert all(v is None or isinstance(v, (int, float)) for d in js for v in d.values())


def test_the_report_tabulates_the_legs_a_summary_carries() -> None:
    from tools.analysis.report import LEG_HEAD, leg_rows

    rows = mission_legs(_track_offset(3.0), [_wp(0, 0.0, 0.0), _wp(1, 1000.0, 0.0), _wp(2, 1000.0, 1000.0)],
                        {0: 0.0, 1: 499.5, 2: 999.5}, (0.0, 0.0), settle_m=50.0)
    table = leg_rows({"truth": legs_json(rows), "mains": legs_json(rows)})
    assert table[0] == LEG_HEAD and len(table) == 7
    assert table[2][:2] == ["truth", "1"] and table[2][5] == "3.00" and table[1][5] == "-"
    assert leg_rows(None) == [] and leg_rows({}) == []


def test_a_run_folder_gives_the_legs_of_the_truth_and_of_the_steering_estimate(tmp_path) -> None:
    """GIVEN a folder with truth.csv and nav.csv (the SITL's) and the logged outcome THEN the legs of both
    tracks, the plan's points projected on the origin, from the start of RUNNING."""
    from drivers.vocab.geo import Origin
    from drivers.vocab.truth_columns import TC, TRUTH_COLUMNS

    origin = Origin(23.15, -82.36)
    track = _track_offset(3.0)
    truth = np.zeros((len(track), len(TRUTH_COLUMNS)))
    truth[:, TC["t_s"]], truth[:, TC["north_m"]], truth[:, TC["east_m"]] = track.T
    np.savetxt(tmp_path / "truth.csv", truth, delimiter=",", header=",".join(TRUTH_COLUMNS), comments="")
    lines = ["t_s,strategy,north_m,east_m"] + [f"{t},mains,{n},{e}" for t, n, e in track]
    (tmp_path / "nav.csv").write_text("\n".join(lines) + "\n")
    items = []
    for seq, (n, e) in enumerate(POINTS):
        lat, lon = origin.to_geodetic(n, e)
        items.append(MissionItem(seq=seq, command=int(MissionCommand.NAV_WAYPOINT), lat_deg=lat, lon_deg=lon))
    mission = {"items": [{"seq": 0, "t_s": 0.0}, {"seq": 1, "t_s": 499.5}, {"seq": 2, "t_s": 999.5}],
               "transitions": ["t=0.00 s ARMED -> RUNNING: mission start"]}
    legs = folder_legs(tmp_path, items, origin, mission)
    assert list(legs) == ["truth", "mains"]
    for rows in legs.values():
        assert [r.leg for r in rows] == [0, 1, 2] and rows[1].mean_xt_m == pytest.approx(3.0, abs=0.01)
    assert folder_legs(tmp_path, items, origin, {"items": [], "transitions": []}) == {}


@pytest.mark.parametrize("prev, corner, nxt, radius_m", [
    ((0.0, 0.0), (1000.0, 0.0), (1000.0, 1000.0), 136.4),  # 90 deg right: north, then east
    ((-123.45, 67.8), (400.0, -250.0), (-300.0, -900.0), 183.2),  # 140 deg, negative coordinates
    ((0.0, 0.0), (400.0, 0.0), (650.0, 250.0), 57.0),  # 45 deg
])
def test_an_arc_logged_as_text_is_rebuilt_as_the_vehicle_flew_it(prev, corner, nxt, radius_m) -> None:
    """GIVEN an arc the mission flew, WHEN its line goes through the log (the recorder's text, the run log's
    outcome) THEN the per-leg tools rebuild it to the log's centimetre: same centre, radius, tangent points and
    turn; the item's other texts are left alone."""
    f = make_fillet(prev, corner, nxt, radius_m)
    assert f is not None
    text = arc_text(7, f)
    assert parse_arc_text("mission: item 7 reached at t=12.00 s, closest 0.4 m") is None
    out = mission_outcome([(10.0, 6, "mission: item 7 reached at t=12.00 s, closest 0.4 m"), (10.0, 6, text)])
    assert [it["seq"] for it in out.items] == [7] and out.items[0]["outcome"] == "reached"
    g = logged_arcs(out.to_dict())[7]
    assert g.radius_m == pytest.approx(f.radius_m, abs=0.005)
    for a, b in ((g.center_ne, f.center_ne), (g.in_ne, f.in_ne), (g.out_ne, f.out_ne), (g.corner_ne, f.corner_ne)):
        # the rounding of each logged coordinate (5 mm) moves the rebuilt legs' directions by under 5 mm / tangent
        assert math.dist(a, b) < 0.05, (a, b)
    assert g.turn_rad == pytest.approx(f.turn_rad, abs=1e-4)
    assert logged_arcs({"items": [{"seq": 1, "t_s": 3.0}]}) == {}


def test_the_first_leg_is_measured_from_where_the_mission_began_it_not_the_estimates_first_update() -> None:
    """GIVEN an estimate whose first recorded sample is 2 m east of where the mission began its first leg (its
    first update moved by the first fix), flown along the mission's own line WHEN leg_tracks measures it THEN the
    first leg's steady mean offset is 0, not the tilt of a line from that first sample."""
    from types import SimpleNamespace

    from app.mission import MissionState, Transition
    from tools.analysis.legs import leg_tracks

    t = np.arange(0.0, 500.0, 1.0)
    north, east = 2.0 * t, np.zeros_like(t)
    est_east = east.copy()
    est_east[0] = 2.0  # the estimate's first update, before the guidance steered on it
    cols = {"t_s": t, "north_m": north, "east_m": east}
    res = SimpleNamespace(truth=t, column=cols.__getitem__, nav={"mains": None},
                          nav_array=lambda name, c: {"north_m": north, "east_m": est_east}[c])
    item = MissionItem(seq=0, command=int(MissionCommand.NAV_WAYPOINT), lat_deg=0.0, lon_deg=0.0, north_m=998.0,
                       east_m=0.0)
    mission = SimpleNamespace(items=(item,), fillets={}, loops={}, launch_ne=(0.0, 0.0))
    log = SimpleNamespace(transitions=[Transition(0.0, MissionState.ARMED, MissionState.RUNNING, "start")],
                          reports=[SimpleNamespace(seq=0, t_s=499.0)])
    legs = leg_tracks(res, SimpleNamespace(log=log, mission=mission, steer_on="mains"))  # type: ignore[arg-type]
    assert legs["mains"][0].mean_xt_m == pytest.approx(0.0, abs=1e-9)
    assert legs["truth"][0].mean_xt_m == pytest.approx(0.0, abs=1e-9)
