"""S2 a-to-e flown in closed loop steering on the MA-INS estimate, as the vehicle flies it: the app's mission,
guidance and autopilot against the plant with the environment (current 0.2 m/s to 100 deg, sea state 2) and
the sensor models in the loop, and the multi-seed evaluation (docs/campaigns.md) on that run (S5's dive against the INS
alone is in test_evaluate_s5.py); ``hrc-auv evaluate``'s per-seed records, aggregates, tables and files on
tiny runs. (One 40 min flight serves the mission, guidance and evaluation tests: ``make test`` flies it once.)"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from app.config import Config
from app.mission import MissionState
from app.nav.heading_cal import DeviationCurve
from drivers.vocab.messages import MissionCommand
from sim.harness import Harness, MissionController, RunResult
from sim.scenarios import get_scenario
from tools.analysis.evaluation import SeedResult, evaluate_run, gps_gap
from tools.cli import main


@pytest.fixture(scope="module")
def s2_on_mains(cfg: Config) -> tuple[MissionController, SeedResult, RunResult]:
    # GIVEN S2 (at the surface, GPS at 1 Hz) with the guidance steering on the MA-INS estimate, seed 1, the
    # baseline beside it; the mission takes about 2410 s
    sc = get_scenario("S2", cfg).with_overrides(duration_s=2460.0)
    mc = MissionController(cfg, sc, steer_on="mains")
    h = Harness(cfg, sc, seed=1, nav=["mains", "baseline"], controller=mc)
    # a vehicle whose circle has calibrated B..E (here the simulator's own, to 0.02 deg as a circle gives
    # them): at the end of the mission the tick learns A from the straight legs
    true = h.world.sensors.ahrs.deviation_coeffs_rad
    h.tick.heading_curve = DeviationCurve(coeffs_rad=(0.0, *map(float, true[1:])),
                                          se_rad=(math.inf,) + (math.radians(0.02),) * 4,
                                          identified=(False, True, True, True, True))
    res = h.run()
    _LEARNT["curve"], _LEARNT["true"] = h.tick.heading_curve, true
    return mc, evaluate_run(res, mc), res


_LEARNT: dict[str, object] = {}


@pytest.mark.slow(s=70)
def test_s2_at_the_surface_teaches_the_vehicle_its_heading_offset_a_from_the_straight_legs(s2_on_mains) -> None:
    curve, true = _LEARNT["curve"], _LEARNT["true"]
    assert isinstance(curve, DeviationCurve)
    # THEN A is identified from the legs (GPS velocity against the B..E-corrected heading), within 4 standard
    # errors and 0.3 deg of the simulator's; B..E kept as they were
    assert curve.identified == (True,) * 5
    a, se = curve.coeffs_rad[0], curve.se_rad[0]
    # seeded (seed 1, A +0.71 deg): se 0.042 deg (0.2); error -0.147 deg, z -3.47 (4: a margin of 0.53 se, 0.022
    # deg; a z this size on one seed hints at a bias on the legs not yet accounted for), and 0.147 of the 0.3 deg
    assert se < math.radians(0.2)
    assert abs(a - true[0]) <= max(4.0 * se, 0.0), (math.degrees(a), math.degrees(true[0]), math.degrees(se))
    assert abs(math.degrees(a - true[0])) < 0.3
    assert curve.coeffs_rad[1:] == tuple(float(v) for v in true[1:])


@pytest.mark.slow(s=70)
def test_s2_steering_on_the_mains_estimate_completes(s2_on_mains) -> None:
    mc, ev, _ = s2_on_mains
    m = ev.summary["mission"]
    # THEN the mission completes with every item reported in order, every waypoint reached within its radius
    assert m["steer_on"] == "mains" and m["completed"] and m["final_state"] == "COMPLETE"
    assert [r.seq for r in mc.log.reports] == [it.seq for it in mc.mission.items]
    assert m["items_reached"] == m["items_total"] == len(mc.mission.items)
    assert m["missed"] == [] and m["not_reached"] == []
    # and the estimate it steered on stayed within a few acceptance radii of the truth (GPS aiding
    # throughout; measured 15.6 m at worst, at the full stop between B and C)
    assert ev.summary["gps"]["gap"] is None and ev.summary["figure"] == "final error"
    assert ev.summary["strategies"]["mains"]["max_error_m"] < 30.0  # seeded: 4.3 m


@pytest.mark.slow(s=70)
def test_s2_ks_of_the_positions_at_the_fix_times_against_gps(s2_on_mains) -> None:
    _, ev, _ = s2_on_mains
    s = ev.summary
    # THEN every strategy and the truth reference are tested on every fix after the first (the estimate
    # of the step before each fix)
    records = [s["strategies"]["mains"]["ks"], s["strategies"]["baseline"]["ks"], s["ks_truth"]]
    for ks in records:
        assert ks["n1"] == ks["n2"] >= 2400 and 0.0 <= ks["D"] <= 1.0
    # and the baseline, which follows the GPS closely, is not told apart from it. (Measured on this seed:
    # the MA-INS rejects, D 0.107, p 1e-9, and so does the truth itself, D 0.089, p 2e-6: the GPS error
    # is a slow Gauss-Markov wander, so the KS goal (docs/figures.md) for the MA-INS is not asserted here.)
    # Seeded: the baseline's D 0.030 on 2459 fixes, p_ff 0.41, p_matlab 0.2 (its clip) against 0.05
    assert not s["strategies"]["baseline"]["ks"]["reject"]
    assert s["strategies"]["baseline"]["ks"]["p_matlab"] > 0.05


@pytest.mark.slow(s=70)
def test_s2_every_waypoint_is_reached_in_order_within_the_acceptance_radius(s2_on_mains) -> None:
    mc, _, _ = s2_on_mains
    reports = mc.log.reports
    # THEN each item is reported once, in order, positional ones within their radius (on the estimate the
    # guidance steers on)
    assert [r.seq for r in reports] == [it.seq for it in mc.mission.items]
    for r in reports:
        assert r.outcome == "reached", f"item {r.seq}: {r.outcome}, closest {r.closest_m:.1f} m"
        assert r.closest_m <= r.acceptance_radius_m + 1e-9
    assert [t.to_state for t in mc.log.transitions] == [MissionState.ARMED, MissionState.RUNNING,
                                                         MissionState.COMPLETE]
    assert 1800.0 < mc.log.transitions[-1].t_s < 2460.0  # 3.6 km at 1.9 m/s plus turns and the stop


@pytest.mark.slow(s=70)
def test_s2_the_heading_reference_never_turns_faster_than_the_limit(s2_on_mains, cfg: Config) -> None:
    mc, _, _ = s2_on_mains
    ref = np.array(mc.reference)
    running = ref[:, 3] == MissionState.RUNNING
    both = running[1:] & running[:-1]
    rate = np.abs((np.diff(ref[:, 1]) + np.pi) % (2 * np.pi) - np.pi) / np.diff(ref[:, 0])
    limit = math.radians(cfg.guidance.heading_rate_limit_degps)
    assert rate[both].max() <= limit * (1 + 1e-9)
    assert rate[both].max() > 0.99 * limit  # the hard turns at B and C do ride the limit


@pytest.mark.slow(s=70)
def test_s2_the_full_stop_between_b_and_c_happens(s2_on_mains) -> None:
    mc, _, res = s2_on_mains
    stop_item = next(it for it in mc.mission.items if it.command == MissionCommand.NAV_LOITER_TIME)
    running = np.array([row[3] for row in mc.reference]) == MissionState.RUNNING
    off = np.array([not c.thruster_on for c in res.commands]) & running
    t = res.column("t_s")
    seq = np.array([row[4] for row in mc.reference])
    # THEN while RUNNING the thruster is off for the stop's length, only while the stop item is active
    assert off.sum() * res.dt_s == pytest.approx(stop_item.hold_s, abs=0.05)
    assert set(seq[off].tolist()) == {stop_item.seq}
    # and the vehicle comes (nearly) to rest through the water, near the stop point: the estimate within the
    # acceptance radius of it, the truth within that and the estimate's error there
    assert res.column("ur_mps")[off].min() < 0.4
    k0 = int(np.flatnonzero(off)[0])
    est = res.nav["mains"][k0]
    assert math.hypot(est.north_m - stop_item.north_m, est.east_m - stop_item.east_m) <= 10.0
    err = math.hypot(est.north_m - res.column("north_m")[k0], est.east_m - res.column("east_m")[k0])
    n, e = res.column("north_m")[k0], res.column("east_m")[k0]
    assert math.hypot(n - stop_item.north_m, e - stop_item.east_m) <= 10.0 + err + 1e-6
    # and drives on afterwards
    after = t > t[off][-1] + 60.0
    assert res.column("ur_mps")[after][:100].min() > 1.5


def test_gps_gap_finds_the_dive_and_a_run_ending_submerged() -> None:
    fixes = [0.0, 1.0, 2.0, 3.0, 500.0, 501.0]
    # a dive from 3 s, surfacing with the fix at 500 s
    assert gps_gap(fixes, 600.0, 30.0) == (3.0, 500.0, True)
    # a dropped fix is not a dive; a run ending 40 s after its last fix ends in a gap
    assert gps_gap([0.0, 1.0, 3.0, 4.0], 10.0, 30.0) is None
    assert gps_gap([0.0, 1.0], 41.0, 30.0) == (1.0, 41.0, False)
    assert gps_gap([], 100.0, 30.0) == (0.0, 100.0, False)


def test_evaluate_tool_aggregates_seeds_into_tables_json_csv_and_png(tmp_path: Path, capsys) -> None:
    # GIVEN two seeds of a 60 s S5 (the dive starts at about 8 s: the run ends submerged), in this process
    out = tmp_path / "ev"
    rc = main(["evaluate", "S5", "--seeds", "1-2", "--duration-s", "60", "--jobs", "1", "--nav",
               "mains,baseline,ins", "--quiet", "--out", str(out), "--report"])
    assert rc == 0
    text = capsys.readouterr().out
    rep = json.loads((out / "evaluate.json").read_text())
    # THEN every seed has the figure, final, RMS, max per strategy, the comparisons and the mission outcome
    assert rep["seeds"] == [1, 2] and rep["nav"] == ["mains", "baseline", "ins"] and rep["has_gap"]
    for s in rep["per_seed"]:
        assert s["figure"] == "final error, no GPS after the gap"
        assert s["gps"]["gap"]["first_fix_after_s"] is None
        for name in rep["nav"]:
            r = s["strategies"][name]
            assert r["figure_m"] == pytest.approx(r["final_error_m"])
            assert r["figure_pct_distance"] == pytest.approx(100.0 * r["figure_m"] / r["figure_distance_m"])
            assert r["rms_error_m"] <= r["max_error_m"] and r["ks"] is None
        assert s["mains_beats_baseline"] == (s["strategies"]["mains"]["figure_m"]
                                             < s["strategies"]["baseline"]["figure_m"])
        assert s["ins_over_mains"] == pytest.approx(s["strategies"]["ins"]["figure_m"]
                                                    / s["strategies"]["mains"]["figure_m"])
        assert s["mission"]["final_state"] == "RUNNING" and not s["mission"]["completed"]
        assert s["mission"]["items_total"] == 6
    # and the aggregates are the medians and worst over the seeds
    agg = rep["aggregate"]
    figs = sorted(s["strategies"]["mains"]["figure_m"] for s in rep["per_seed"])
    assert agg["strategies"]["mains"]["figure_median_m"] == pytest.approx(sum(figs) / 2)
    assert agg["strategies"]["mains"]["figure_worst_m"] == pytest.approx(figs[-1])
    wins = sum(s["mains_beats_baseline"] for s in rep["per_seed"])
    assert agg["mains_beats_baseline"] == {"seeds": 2, "wins": wins, "fraction": wins / 2}
    assert agg["ins_over_mains"]["seeds"] == 2 and agg["missions"]["completed"] == 0
    # the three goals for a dive (docs/figures.md), and the MA-INS's consistency (its position NEES against
    # the 95 % band)
    assert [g["goal"].split()[0] for g in rep["goals"]] == ["MA-INS"] * 4
    assert "NEES" in rep["goals"][3]["goal"] and rep["aggregate"]["strategies"]["mains"]["nees"]["seeds"] == 2
    # and the tables, the CSV (a row per seed and strategy) and the plot are written
    assert "per seed:" in text and "over seeds" in text and "goals:" in text
    rows = list(csv.DictReader((out / "evaluate.csv").open()))
    assert [(r["seed"], r["strategy"]) for r in rows] == [(s, n) for s in ("1", "2")
                                                          for n in ("mains", "baseline", "ins")]
    assert float(rows[0]["figure_m"]) == pytest.approx(rep["per_seed"][0]["strategies"]["mains"]["figure_m"])
    assert (out / "evaluate.png").stat().st_size > 10_000
    # and --report: the page over the seeds, self-contained, with the plot embedded
    page = (out / "report.html").read_text()
    assert page.count('src="data:image/png;base64,') == 1 and "Per seed" in page and "Goals" in page
    assert "| 2 |" in (out / "report.md").read_text()  # a row of seed 2


def test_evaluate_in_worker_processes_gives_the_same_figures_and_ks_at_the_surface(tmp_path: Path,
                                                                                     capsys) -> None:
    # GIVEN two seeds of a 40 s S2 (GPS throughout), once in this process and once in two workers; the INS
    # alone on seed 2 only
    reps = []
    for jobs in ("1", "2"):
        out = tmp_path / f"j{jobs}"
        assert main(["evaluate", "S2", "--seeds", "1,2", "--duration-s", "40", "--jobs", jobs, "--nav",
                     "mains,ins", "--ins-seeds", "2", "--quiet", "--no-plot", "--json", "--out", str(out)]) == 0
        reps.append(json.loads(capsys.readouterr().out))
    one, two = ([{k: v for k, v in s.items() if k != "wall_time_s"} for s in r["per_seed"]] for r in reps)
    # THEN the workers give the very same per-seed figures (same seed, same bits) in seed order
    assert one == two and [s["seed"] for s in one] == [1, 2]
    # and with GPS throughout the figure is the final error and each strategy gets a KS record
    s1, s2 = one
    assert s1["gps"]["gap"] is None and s1["figure"] == "final error"
    assert set(s1["strategies"]) == {"mains"} and set(s2["strategies"]) == {"mains", "ins"}
    ks = s1["strategies"]["mains"]["ks"]
    assert ks["n1"] == ks["n2"] == 39 and 0.0 <= ks["D"] <= 1.0 and 0.0 <= ks["p_matlab"] <= 0.2
    assert reps[0]["aggregate"]["strategies"]["ins"]["seeds"] == 1


def test_evaluate_refuses_bad_options_naming_them(tmp_path: Path, capsys) -> None:
    out = tmp_path / "ev"
    cases = [(["--seeds", "5-1"], "--seeds: '5-1'"), (["--seeds", "1,1"], "--seeds: '1,1': seed 1 is named twice"),
             (["--steer-on", "baseline", "--nav", "mains"], "--steer-on baseline"),
             (["--ins-seeds", "3", "--seeds", "1-2"], "--ins-seeds"), (["--jobs", "0"], "--jobs 0"),
             (["--nav", "mains,kalman"], "--nav kalman"), (["--bound-draws", "1"], "--bound-draws 1")]
    for extra, what in cases:
        assert main(["evaluate", "S2", "--duration-s", "10", "--out", str(out), *extra]) == 2
        assert what in capsys.readouterr().err
    assert not out.exists()
