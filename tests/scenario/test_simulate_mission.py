"""``hrc-auv simulate --mission FILE``: any plan flown in closed loop, its outcome in the JSON summary;
bad plans refused with the item and the rule, nothing written."""

from __future__ import annotations

import json
from pathlib import Path

from app.config import CONFIG_DIR
from tools.cli import main

PLAN = CONFIG_DIR / "missions" / "a_to_e.plan"


def test_simulate_flies_a_plan_file_and_reports_each_item(tmp_path: Path, capsys) -> None:
    # GIVEN the A-to-E plan, 10 min of it, steering on truth
    out = tmp_path / "run"
    rc = main(["simulate", "--mission", str(PLAN), "--nav", "none", "--duration-s", "600", "--json", "--no-plot",
               "--out", str(out)])
    assert rc == 0
    info = json.loads(capsys.readouterr().out)
    m = info["mission"]
    # THEN it is flown as a user's plan, with the app's guidance (docs/path-following.md): B's 150 deg corner is a
    # fillet, reached within the radius of the arc's midpoint; the arc begins 450 m before B (its tangent capped by
    # the 450 m leg out to the stop), the midpoint 158 m of arc on: 608 m, 320 s at 1.9 m/s (900 m and 450-520 s
    # with the paper's plain LOS, as S2 flies it)
    assert [(i["seq"], i["outcome"]) for i in m["items"]][:2] == [(0, "reached"), (1, "reached")]
    assert m["items"][1]["closest_m"] <= m["items"][1]["acceptance_radius_m"]
    assert 300.0 < m["items"][1]["t_s"] < 370.0
    # AND the stop (60 s) and C are done within the 10 min (measured 479 s and 576 s), D and E still to fly
    assert [(i["seq"], i["outcome"]) for i in m["items"]][2:] == [(2, "reached"), (3, "reached")]
    assert m["not_reached"] == [4, 5] and m["final_state"] == "RUNNING"
    # AND the legs beside the stop are said too short for their arcs (warned: short_leg_policy 'warn')
    assert [w.split(":")[0] for w in m["warnings"]] == ["item 2", "item 3"]
    assert all("fillet leg" in w for w in m["warnings"])
    assert [t["to"] for t in m["transitions"]] == ["ARMED", "RUNNING"]
    assert json.loads((out / "summary.json").read_text())["mission"] == m


def test_simulate_refuses_a_bad_plan_naming_the_item(tmp_path: Path, capsys) -> None:
    doc = json.loads(PLAN.read_text())
    doc["mission"]["items"][3]["command"] = 21  # NAV_LAND
    bad = tmp_path / "land.plan"
    bad.write_text(json.dumps(doc))
    out = tmp_path / "run"
    assert main(["simulate", "--mission", str(bad), "--nav", "none", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "mission.items[3]" in err and "unsupported command" in err and "command 21" in err
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == ["land.plan"]
