"""Mission files: QGC .plan and QGC WPL 110 read and written, the depth convention, bad plans refused."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import pytest

from app.config import CONFIG_DIR, load_config, profile_path, read_toml
from app.config import replace as cfg_replace
from app.mission import MissionError, MissionResult, validate_mission
from app.mission_files import (
    MissionPlan,
    change_speed,
    format_plan,
    format_wpl,
    loiter_time,
    parse_mission,
    parse_plan,
    parse_wpl,
    read_mission,
    return_to_launch,
    waypoint,
    write_mission,
)
from drivers.vocab.geo import Origin
from drivers.vocab.messages import MissionCommand, ssa
from sim.scenarios import PAPER_GUIDANCE

CFG = load_config()
ORIGIN = Origin(CFG.sensors.gps.origin_lat_deg, CFG.sensors.gps.origin_lon_deg)
A_TO_E = CONFIG_DIR / "missions" / "a_to_e.plan"


def _plan() -> MissionPlan:
    items = (
        waypoint(0, 23.15, -82.36),
        waypoint(1, 23.158, -82.36, 5.0, hold_s=0.0, acceptance_radius_m=15.0),
        loiter_time(2, 23.155, -82.362, 60.0, depth_m=2.5),
        change_speed(3, 1.5),
        waypoint(4, 23.151, -82.3645, 0.0),
        return_to_launch(5),
    )
    return MissionPlan(items=items, home_lat_deg=23.15, home_lon_deg=-82.36, home_alt_m=0.0)


def test_plan_round_trip(tmp_path: Path) -> None:
    plan = _plan()
    back = parse_plan(format_plan(plan))
    assert back == plan
    path = tmp_path / "m.plan"
    write_mission(path, plan)
    assert read_mission(path) == plan


def test_wpl_round_trip(tmp_path: Path) -> None:
    plan = _plan()
    text = format_wpl(plan)
    lines = text.splitlines()
    assert lines[0] == "QGC WPL 110"
    assert len(lines[1].split("\t")) == 12 and lines[1].split("\t")[0] == "0"  # the home line
    assert parse_wpl(text) == plan
    path = tmp_path / "m.waypoints"
    write_mission(path, plan)
    assert path.read_text().startswith("QGC WPL 110")
    assert read_mission(path) == plan
    assert parse_mission(format_plan(plan)) == parse_mission(text)


def test_depth_rides_in_the_altitude_as_its_negative() -> None:
    doc = json.loads(format_plan(_plan()))
    wp1 = doc["mission"]["items"][1]
    assert wp1["frame"] == 3 and wp1["params"][6] == -5.0 and wp1["Altitude"] == -5.0
    assert doc["mission"]["items"][3]["frame"] == 2  # DO_CHANGE_SPEED in MAV_FRAME_MISSION
    # QGC's null yaw reads as NaN, written back as null
    wp1["params"][3] = None
    back = parse_plan(json.dumps(doc))
    assert math.isnan(back.items[1].params[3])
    assert json.loads(format_plan(back))["mission"]["items"][1]["params"][3] is None


def _doc_with(item_patch: dict, index: int = 1) -> str:
    doc = json.loads(format_plan(_plan()))
    doc["mission"]["items"][index].update(item_patch)
    return json.dumps(doc)


def test_bad_plans_are_refused_naming_the_item_and_the_rule() -> None:
    text = format_plan(_plan())
    with pytest.raises(MissionError) as ei:
        parse_plan(text[: len(text) // 2], "cut.plan")
    assert ei.value.rule == "JSON" and "cut.plan" in str(ei.value) and "line" in str(ei.value)

    with pytest.raises(MissionError) as ei:
        parse_plan(_doc_with({"command": 21}), "land.plan")  # MAV_CMD_NAV_LAND
    e = ei.value
    assert (e.item_seq, e.rule, e.code) == (1, "unsupported command", MissionResult.UNSUPPORTED)
    assert "mission.items[1]" in str(e) and "command 21" in str(e)

    doc = json.loads(text)
    doc["mission"]["items"][1]["params"][4] = 95.0
    with pytest.raises(MissionError) as ei:
        parse_plan(json.dumps(doc))
    assert (ei.value.item_seq, ei.value.rule, ei.value.code) == (1, "latitude", MissionResult.INVALID_PARAM5_X)
    assert "95.0" in str(ei.value)

    doc = json.loads(text)
    doc["mission"]["items"][4]["params"][6] = 50.0  # QGC's default altitude
    with pytest.raises(MissionError) as ei:
        parse_plan(json.dumps(doc))
    assert (ei.value.item_seq, ei.value.rule) == (4, "depth convention")
    assert "-depth_m" in str(ei.value)

    with pytest.raises(MissionError) as ei:
        parse_plan(_doc_with({"frame": 10}))
    assert ei.value.code == MissionResult.UNSUPPORTED_FRAME

    with pytest.raises(MissionError) as ei:
        parse_plan(_doc_with({"type": "ComplexItem"}, index=2))
    assert (ei.value.item_seq, ei.value.code) == (2, MissionResult.UNSUPPORTED)

    with pytest.raises(MissionError, match="fileType"):
        parse_plan(json.dumps({"mission": {"items": []}}))


def test_a_short_leg_in_a_file_is_refused_when_the_policy_says_so() -> None:
    lat2, lon2 = ORIGIN.to_geodetic(60.0, 0.0)
    plan = MissionPlan(items=(waypoint(0, ORIGIN.lat_deg, ORIGIN.lon_deg), waypoint(1, lat2, lon2)))
    items = parse_plan(format_plan(plan)).items
    strict = cfg_replace(CFG, {"guidance": {"short_leg_policy": "refuse"}}).guidance
    with pytest.raises(MissionError) as ei:
        validate_mission(items, strict, ORIGIN)
    assert (ei.value.item_seq, ei.value.rule) == (1, "minimum leg")
    assert "60.0 m" in str(ei.value)


def test_bad_wpl_files() -> None:
    good = format_wpl(_plan())
    with pytest.raises(MissionError, match="QGC WPL 110"):
        parse_wpl("QGC WPL 100\n" + good.split("\n", 1)[1])
    cut = good.rstrip("\n").rsplit("\t", 3)[0]  # the last line lost its last fields
    with pytest.raises(MissionError) as ei:
        parse_wpl(cut, "cut.waypoints")
    assert ei.value.rule == "item format" and "line 8" in str(ei.value) and ei.value.item_seq == 5
    lines = good.splitlines()
    f = lines[3].split("\t")
    f[0] = "7"  # index 7 where 2 is expected
    lines[3] = "\t".join(f)
    with pytest.raises(MissionError) as ei:
        parse_wpl("\n".join(lines))
    assert ei.value.code == MissionResult.INVALID_SEQUENCE and "line 4" in str(ei.value)
    lines = good.splitlines()
    f = lines[3].split("\t")  # index 2 in the file: item 1 (index 0 is the home)
    f[3] = "21"
    lines[3] = "\t".join(f)
    with pytest.raises(MissionError) as ei:
        parse_wpl("\n".join(lines))
    assert (ei.value.item_seq, ei.value.code) == (1, MissionResult.UNSUPPORTED)


def test_missing_file() -> None:
    with pytest.raises(MissionError, match="not found"):
        read_mission("/nonexistent/x.plan")


def test_the_a_to_e_plan() -> None:
    # GIVEN the S2 plan shipped in config/missions
    plan = read_mission(A_TO_E)
    # flown as S2 flies it (the paper's guidance: corners turned at the points) nothing is warned about
    paper = cfg_replace(CFG, read_toml(profile_path(PAPER_GUIDANCE))).guidance
    items, warnings = validate_mission(plan.items, paper, ORIGIN)
    assert warnings == []
    # with the app's guidance (fillets), the two 450 m legs beside the stop are too short for B's and C's
    # 150 deg arcs (682 m of tangent each)
    _, warnings = validate_mission(plan.items, CFG.guidance, ORIGIN)
    assert [(w.item_seq, w.rule, w.refuse) for w in warnings] == [(2, "fillet leg", False), (3, "fillet leg", False)]
    # THEN: A, B, a full stop, C, D, E; home at A near the GPS origin
    assert [it.command for it in items] == [16, 16, int(MissionCommand.NAV_LOITER_TIME), 16, 16, 16]
    assert math.hypot(*ORIGIN.to_ned(plan.home_lat_deg, plan.home_lon_deg)) < 500.0
    stop = items[2]
    assert stop.hold_s >= 30.0
    pts = [(it.north_m, it.east_m) for it in items]
    legs = [math.dist(a, b) for a, b in itertools.pairwise(pts)]
    assert sum(legs) == pytest.approx(3600.0, rel=0.05)
    abcde = [pts[i] for i in (0, 1, 3, 4, 5)]
    spacing = [math.dist(a, b) for a, b in itertools.pairwise(abcde)]
    assert all(700.0 <= d <= 1000.0 for d in spacing)
    # the stop lies on the B-C leg
    b, c = pts[1], pts[3]
    assert math.dist(b, stop_ne := pts[2]) + math.dist(stop_ne, c) == pytest.approx(math.dist(b, c), abs=1.0)

    def course(p: tuple[float, float], q: tuple[float, float]) -> float:
        return math.atan2(q[1] - p[1], q[0] - p[0])

    turn_b = abs(math.degrees(ssa(course(pts[1], pts[2]) - course(pts[0], pts[1]))))
    turn_c = abs(math.degrees(ssa(course(pts[3], pts[4]) - course(pts[2], pts[3]))))
    turn_d = abs(math.degrees(ssa(course(pts[4], pts[5]) - course(pts[3], pts[4]))))
    assert turn_b >= 120.0 and turn_c >= 120.0  # hard turns at B and C
    assert turn_d < 90.0
