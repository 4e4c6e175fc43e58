"""The multi-seed evaluation on S5: the dive without GPS, the MA-INS against the INS alone at surfacing."""

from __future__ import annotations

import pytest

from app.config import Config
from sim.harness import Harness, MissionController
from sim.scenarios import get_scenario
from tools.analysis.evaluation import SeedResult, evaluate_run

pytestmark = pytest.mark.slow(s=65)


@pytest.fixture(scope="module")
def s5_dive(cfg: Config) -> SeedResult:
    # GIVEN S5 (5 m deep after A: no GPS from the dive until the vehicle surfaces after E), seed 1, steering on
    # truth, the MA-INS and the INS alone side by side; the vehicle surfaces at about 2443 s
    sc = get_scenario("S5", cfg).with_overrides(duration_s=2460.0)
    mc = MissionController(cfg, sc, steer_on="truth")
    res = Harness(cfg, sc, seed=1, nav=["mains", "ins"], controller=mc).run()
    return evaluate_run(res, mc)


def test_s5_mains_beats_the_ins_alone_by_20_times_at_surfacing(s5_dive) -> None:
    s = s5_dive.summary
    gap = s["gps"]["gap"]
    # THEN the figure is taken at surfacing: the last estimate before the first fix after the dive
    assert s["figure"] == "error at surfacing"
    assert gap["last_fix_before_s"] < 30.0 and 2300.0 < gap["first_fix_after_s"] < 2460.0
    assert s["figure_t_s"] < gap["first_fix_after_s"]
    assert gap["distance_without_gps_m"] > 4000.0
    mains, ins = s["strategies"]["mains"], s["strategies"]["ins"]
    # and the MA-INS, with no GPS for 4 km, is at least 20 times closer to the truth than the INS alone
    assert s["ins_over_mains"] >= 20.0  # seeded: 3428 (37.7 km against 11.0 m)
    assert ins["figure_m"] >= 20.0 * mains["figure_m"]
    # (over seeds 1-20 the MA-INS ends the dive 0.2-2.4 % of the distance off, the INS alone tens of km:
    # the 1 % goal is not met on every seed, so it is not asserted; this bounds a regression)
    assert mains["figure_pct_distance"] < 3.0  # seeded: 0.25 %
    assert s["mission"]["completed"]
