"""Navigation scenarios S1 (turns-4km) and S4 (vc-init) (docs/campaigns.md), in-process and seeded.

S1: successive +-90 deg turns at 0.8 deg/s, 500 rpm, V_c 0.2 m/s to 100 deg, sea state 2, at the surface
(GPS at 1 Hz). S4: S1's manoeuvres with the filter's current speed started at 0.1 m/s, truth 0.2.

What this simulator makes of the paper's claims, measured (seed 1, full S1, 4.2 km):
the open-loop VDNM drifts from the NLDM by metres only (both come from the same parameter file, and the
VDNM's operating point follows the heading), so told the exact current it is nearly an oracle; told a
mis-identified one it drifts by the error times the time. The MA-INS's heading follows the AHRS, whose
heading-dependent deviation (1 deg RMS, the sensor model) is not corrected here; its heading error state, sized for
the uncorrected compass, takes what the GPS track shows of it, and its current estimate carries the rest.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.config import Config
from app.nav.mains import N_INP, Inp, MainsFilter
from app.nav.metrics import horizontal_error_m, metrics_table
from app.nav.strategy import make_strategy
from sim.harness import Harness, RunResult, strategy_init
from sim.nldm import Nldm, X
from sim.scenarios import get_scenario

pytestmark = pytest.mark.slow(s=30)  # S1 and S4 flown with every strategy
SEED = 1
RUN_S = 700.0  # the first 700 s of S1: 1.4 km and two turns, enough for S4's convergence


@pytest.fixture(scope="module")
def s1_run(cfg: Config, plant: Nldm) -> RunResult:
    """S1 flown once; every estimator steps on the same samples (they do not act on the plant)."""
    s1 = get_scenario("S1", cfg).with_overrides(duration_s=RUN_S)
    s4 = get_scenario("S4", cfg)
    h = Harness(cfg, s1, seed=SEED, plant=plant)
    told_truth, told_wrong = strategy_init(s1), strategy_init(s4)
    assert told_wrong.current_speed_mps == pytest.approx(0.1)
    est = {n: make_strategy(n, cfg, h.origin, told_truth) for n in ("mains", "baseline", "ins", "vdnm-open-loop")}
    for n in ("mains", "vdnm-open-loop"):
        s = make_strategy(n, cfg, h.origin, told_wrong)
        s.name = f"{n}@vc0.1"
        est[s.name] = s
    h.estimators = est
    res = h.run()
    print(f"\nS1 first {RUN_S:.0f} s, seed {SEED}: {res.distance_m:.0f} m travelled")
    print(metrics_table(list(res.metrics().values())))
    return res


def test_s1_open_loop_vdnm_drifts_from_the_nldm_while_headings_agree(cfg: Config, plant: Nldm) -> None:
    # GIVEN S1's open-loop rudder and rpm schedule over the whole 4 km, current 0.2 m/s to 100 deg, no waves
    sc = get_scenario("S1", cfg)
    dt = cfg.nav.dt_s
    n = int(sc.duration_s / dt)
    t = np.arange(n + 1) * dt
    rud, rpm = sc.schedule.arrays(t)
    beta = math.radians(sc.current_dir_deg)
    vc = sc.current_speed_mps * np.array([math.cos(beta), math.sin(beta), 0.0])
    # WHEN the NLDM and the VDNM (no measurements, same commands, same current) are flown side by side
    xs = plant.run(plant.initial_state(u_mps=sc.initial.u_mps, rpm=sc.initial.rpm),
                   np.column_stack((rud, np.zeros_like(rud), rpm)), np.tile(vc, (n + 1, 1)),
                   np.zeros((n + 1, 3)), dt)[: n + 1]  # xs[k]: the state at t_k
    rows = np.zeros((n + 1, N_INP))
    rows[:, Inp.T], rows[:, Inp.N_CMD], rows[:, Inp.D_CMD], rows[:, Inp.FZ] = t, rpm, rud, -9.81
    f = MainsFilter(cfg, strategy_init(sc), use_measurements=False, use_gps=False, ins_feedback=False)
    vd = f.run_batch(rows).x
    # THEN the headings agree through every turn ...
    dpsi = np.degrees(np.remainder(vd[:, 5] - xs[:, X.PSI] + math.pi, 2 * math.pi) - math.pi)
    assert np.sqrt(np.mean(dpsi**2)) < 0.5 and np.abs(dpsi).max() < 1.0
    # ... while the positions drift apart as the turns accumulate (the paper's Fig. 13)
    err = horizontal_error_m(vd[:, 3], vd[:, 4], xs[:, X.N], xs[:, X.E])
    dist = float(np.sum(np.hypot(np.diff(xs[:, X.N]), np.diff(xs[:, X.E]))))
    half, end = err[: n // 2].max(), err[-1]
    print(f"\nS1 open loop, {dist:.0f} m: VDNM - NLDM heading RMS {np.sqrt(np.mean(dpsi**2)):.3f} deg, "
          f"max {np.abs(dpsi).max():.3f} deg; position drift max over the first half {half:.2f} m, "
          f"final {end:.2f} m ({100 * end / dist:.2f} % of distance), {f.counters['rebuilds']} rebuilds")
    assert end > half > 0.1  # the drift grows with the turns ...
    assert end < 0.01 * dist  # ... and stays small: the VDNM is linearised about the heading, every 6 deg


def test_s1_mains_beats_ins_alone_by_orders_of_magnitude(s1_run: RunResult) -> None:
    m = s1_run.metrics()
    # (seeded, seed 1; the observed values beside each threshold)
    # GIVEN the same AHRS samples; WHEN the INS runs alone it drifts away within minutes (3 mg biases)
    assert m["ins"].final_error_m > 1000.0  # 13 228 m
    # THEN the MA-INS stays near the truth: GPS-bounded
    assert m["mains"].cep95_m < 10.0 and m["mains"].final_error_m < 10.0  # CEP95 2.6 m, final 1.4 m
    assert m["ins"].final_error_m > 100.0 * m["mains"].final_error_m  # 9500 times


def test_s1_mains_beats_the_open_loop_vdnm_when_the_current_is_misidentified(s1_run: RunResult) -> None:
    m = s1_run.metrics()
    # GIVEN both told V_c = 0.1 m/s against a true 0.2: the open-loop model drifts by the difference
    drift = m["vdnm-open-loop@vc0.1"].final_error_m
    assert drift > 0.5 * 0.1 * RUN_S
    # THEN the MA-INS, which estimates the current from the fixes, stays bounded: a wide margin
    assert m["mains@vc0.1"].final_error_m < drift / 10.0
    assert m["mains@vc0.1"].rms_error_m < m["vdnm-open-loop@vc0.1"].rms_error_m / 10.0
    # (told the exact current, the open-loop VDNM is nearly an oracle here: printed in the table, not asserted)


def test_s1_mains_and_baseline_both_navigate(s1_run: RunResult) -> None:
    m = s1_run.metrics()
    # the comparison is reported (the table above), not decided here; both must work on the same inputs
    for name in ("mains", "baseline"):
        assert m[name].cep95_m < 10.0, name  # seeded: 2.6 and 4.5 m
        assert m[name].final_error_pct_distance < 0.5, name  # 0.10 and 0.08 %
    # the baseline estimates the current's direction too; it must land near the identified one
    assert abs(m["baseline"].current_dir_error_final_deg) < 10.0  # +0.7 deg


def test_s4_current_speed_converges_from_a_wrong_start(s1_run: RunResult) -> None:
    # GIVEN the filter's V_c started at 0.1 m/s with the truth at 0.2
    t = s1_run.column("t_s")
    vc = s1_run.nav_array("mains@vc0.1", "current_speed_mps")
    truth = s1_run.column("current_speed_mps")
    assert vc[0] == pytest.approx(0.1)
    # THEN it leaves the wrong start for the truth: within 10 % at some point in the first two minutes,
    # and its error is under half the initial one from 300 s on ...
    within = np.abs(vc - truth) <= 0.1 * truth
    first = float(t[np.argmax(within)]) if within.any() else math.inf
    late = t >= 300.0
    half = len(t) // 2
    mean2 = float(np.mean(vc[half:]))
    true2 = float(np.mean(truth[half:]))
    print(f"\nS4: V_c within 10 % of the truth first at {first:.0f} s; largest error after 300 s "
          f"{np.abs(vc - truth)[late].max():.4f} m/s; second-half mean {mean2:.4f} m/s against {true2:.4f} "
          f"({100 * (mean2 - true2) / true2:+.1f} %)")
    assert first <= 120.0  # seeded: 9 s
    assert np.abs(vc - truth)[late].max() < 0.05  # 0.026 m/s
    # ... and its mean over the second half is within 15 %. The goal asks 10 % within 60 s and 2 %: not met
    # here. The AHRS's heading error (deviation curve, 1 deg RMS, not corrected here) moves the track across: on
    # S1's north legs, with the water flowing to 100 deg, 1 deg of it reads as 0.033 m/s of current, 16 % of 0.2.
    # The heading error state, sized for the uncorrected compass, takes part of it (the test below); what the
    # GPS cannot tell from current in 350 s stays in the estimate
    assert abs(mean2 - true2) <= 0.15 * true2  # seeded: +5.2 %
    # and the wrong start is forgotten: the S1 filter told 0.2 ends at the same estimate
    assert vc[-1] == pytest.approx(s1_run.nav_array("mains", "current_speed_mps")[-1], abs=2e-3)


def test_s4_goals_are_judged_beside_the_filters_own_std_of_the_current(s1_run: RunResult) -> None:
    """``hrc-auv evaluate S4`` judges the two current-speed goals (docs/figures.md) per seed and reports, beside them,
    the MA-INS's own std of the current at 60 s and over the second half: S4's misses are read against it."""
    from dataclasses import replace as dc_replace

    from tools.analysis.evaluation import aggregate, current_table, evaluate_run, goals

    # GIVEN the wrongly started MA-INS of this run, evaluated as the tool does
    res = dc_replace(s1_run, nav={"mains": s1_run.nav["mains@vc0.1"]})
    rec = evaluate_run(res).summary["strategies"]["mains"]
    # THEN its std of the current shrinks as GPS and the turns inform it, and the second half's mean error
    # is within a few of its own stds (the filter knows what it does not know)
    assert 0.0 < rec["current_std_2nd_half_mps"] < rec["current_std_60s_mps"] < 0.1
    # (seeded: 0.0102 < 0.040 m/s; z +1.03 against 4)
    assert math.isfinite(rec["current_z_2nd_half"]) and abs(rec["current_z_2nd_half"]) < 4.0
    # AND the goals are the metrics' figures against the goals' limits
    report = {"seed": 1, "strategies": {"mains": rec}}
    agg = aggregate([report | {"mains_beats_baseline": None, "ins_over_mains": None, "mission": None,
                               "ks_truth": None}], ["mains"])
    g = {x["goal"]: x for x in goals(agg, has_gap=False, current_goals=True)}
    first = next(x for k, x in g.items() if "in <= 60 s" in k)
    mean = next(x for k, x in g.items() if "second half" in k)
    assert first["measured"] == rec["current_first_10pct_s"] and first["met"] == (first["measured"] <= 60.0)
    pct = 100.0 * abs(rec["current_mean_2nd_half_mps"] / rec["current_true_mean_2nd_half_mps"] - 1.0)
    assert mean["measured"] == pytest.approx(pct) and mean["met"] == (pct <= 2.0)
    assert mean["filter_std_2nd_half_pct_median"] == pytest.approx(
        100.0 * rec["current_std_2nd_half_mps"] / rec["current_true_mean_2nd_half_mps"])
    assert not any("current speed" in x["goal"] for x in goals(agg, has_gap=False))  # S4's only
    # a seed that never came within 10 % makes the worst infinite, whatever the other seeds did
    never = report | {"seed": 2, "strategies": {"mains": rec | {"current_first_10pct_s": math.inf}}}
    agg2 = aggregate([r | {"mains_beats_baseline": None, "ins_over_mains": None, "mission": None, "ks_truth": None}
                      for r in (report, never)], ["mains"])
    first2 = next(x for x in goals(agg2, has_gap=False, current_goals=True) if "in <= 60 s" in x["goal"])
    assert first2["measured"] == math.inf and not first2["met"] and first2["seeds_within"].endswith("/2")
    assert first2["ideal_p_all_seeds"] is None  # no bound computed: said as none, not as a chance
    # with the ideal estimator's bound per seed, the goal rows carry its chance to meet them on every seed
    bnd = {"std_60s_frac": 0.16, "err_rms_60s_frac": 0.16, "std_2nd_half_frac": 0.024,
           "mean_err_std_2nd_half_frac": 0.016, "p_first_within": 0.9, "p_mean_within": 0.8, "p_both": 0.7,
           "draws": 10}
    agg3 = aggregate([r | {"mains_beats_baseline": None, "ins_over_mains": None, "mission": None, "ks_truth": None,
                           "current_bound": bnd | {"p_first_within": p}} for r, p in ((report, 0.9), (never, 0.5))],
                     ["mains"])
    g3 = goals(agg3, has_gap=False, current_goals=True)[:2]  # the two current-speed rows come first
    assert [x["ideal_p_all_seeds"] for x in g3] == [pytest.approx(0.45), pytest.approx(0.64)]
    assert g3[1]["ideal_mean_err_std_pct"] == pytest.approx(1.6)
    table = current_table({"goals": list(g.values()), "per_seed": [report]})
    assert table is not None and "std 2nd %" in table and table.splitlines()[1].split()[:2] == ["1", "mains"]


def test_the_mains_claims_no_more_about_the_current_than_an_ideal_estimator_could_know(
        cfg: Config, s1_run: RunResult) -> None:
    """S4's goals read against the sensors' information (tools/analysis/current_bound.py): an estimator that knows the
    water velocity and ``beta_c`` exactly and the sensors' error models, on this run's trajectory and fixes.
    The MA-INS started at 0.1 m/s claims a std of the current no smaller than that estimator's (a smaller one
    would be a filter fooling itself), and the ideal estimator's own std is what its draws show."""
    from dataclasses import replace as dc_replace

    from app.config import replace
    from tools.analysis.current_bound import CurrentBound, ideal_current_bound
    from tools.analysis.evaluation import evaluate_run

    sc = get_scenario("S4", cfg)
    gps_t = np.array([g.t_s for g in s1_run.gps])

    def bound(c: Config, draws: int = 1000, cross_std_mps: float = 0.0) -> CurrentBound:
        return ideal_current_bound(c, s1_run.column("t_s"), s1_run.column("heading_rad"), s1_run.column("ur_mps"),
                                   s1_run.column("vr_mps"), gps_t, beta_c_rad=math.radians(sc.current_dir_deg),
                                   vc_mean_mps=sc.current_speed_mps, vc0_mps=0.1, vc0_std_mps=cfg.nav.noise.p0_vc_mps,
                                   first_within_s=60.0, within_frac=0.1, mean_within_frac=0.02, draws=draws, seed=3,
                                   cross_current_std_mps=cross_std_mps)

    # GIVEN the ideal estimator on this run's truth, with the simulated sensors
    b = bound(cfg)
    # THEN its covariance is what its draws show (the Monte Carlo and the filter model the same errors; the start
    # 0.1 m/s off with a std of 0.1 m/s is one std off)
    assert b.err_rms_60s_frac == pytest.approx(b.std_60s_frac, rel=0.08)  # seeded draws: 0.995 of it
    assert 0.0 < b.std_2nd_half_frac < b.std_60s_frac < 0.5 and 0.0 <= b.p_both <= b.p_first_within <= 1.0
    # AND the MA-INS told 0.1 m/s claims no more than it: its std at 60 s and over the second half at least the
    # ideal's (within the draws' noise), and not wildly more (it uses the same information)
    rec = evaluate_run(dc_replace(s1_run, nav={"mains": s1_run.nav["mains@vc0.1"]})).summary["strategies"]["mains"]
    true_mean = rec["current_true_mean_2nd_half_mps"]
    print(f"\nthe current's std at 60 s: MA-INS {100 * rec['current_std_60s_mps'] / true_mean:.1f} %, ideal "
          f"{100 * b.std_60s_frac:.1f} %; second half {100 * rec['current_std_2nd_half_mps'] / true_mean:.2f} % "
          f"vs {100 * b.std_2nd_half_frac:.2f} %")
    for key, ideal in (("current_std_60s_mps", b.std_60s_frac), ("current_std_2nd_half_mps", b.std_2nd_half_frac)):
        assert 0.9 * ideal <= rec[key] / sc.current_speed_mps <= 3.0 * ideal, key  # seeded: 1.22, 1.64 of it
    # AND the bound answers the sensors: a precise GPS pins the current sooner, no AHRS heading error leaves
    # less of it in the second half
    precise = bound(replace(cfg, {"sensors": {"gps": {"horizontal_variance_m2": 0.05}}}), draws=200)
    no_heading = bound(replace(cfg, {"sensors": {"ahrs": {"heading_gm_rms_deg": 0.0}}}), draws=200)
    assert precise.std_60s_frac < 0.5 * b.std_60s_frac  # seeded: 0.28 of it
    assert no_heading.std_2nd_half_frac < b.std_2nd_half_frac  # 0.76 of it
    # AND not knowing beta_c (the current across it a state, as the MA-INS has it) cannot make it surer
    assert bound(cfg, draws=200, cross_std_mps=0.1).std_2nd_half_frac >= b.std_2nd_half_frac


def test_the_ideal_estimator_on_the_runs_own_errors(cfg: Config, s1_run: RunResult) -> None:
    """The ideal estimator run once on this run's actual GPS fixes and AHRS heading error (not on draws): what the
    seed's own errors allowed, beside the MA-INS's figure for the same seed."""
    from tools.analysis.current_bound import ideal_on_run_errors, run_heading_error_rad

    sc = get_scenario("S4", cfg)
    t, psi = s1_run.column("t_s"), s1_run.column("heading_rad")
    assert s1_run.deviation_coeffs_rad is not None
    # GIVEN the AHRS's heading error of the run with its deviation curve and the waves' heading taken out: what
    # is left is the sensor model's 0.3 deg Gauss-Markov and 0.1 deg white (with the curve left in it would be ~1 deg)
    e = run_heading_error_rad(np.array([s.heading_rad for s in s1_run.imu]), psi, s1_run.column("wave_heading_rad"),
                              s1_run.deviation_coeffs_rad)
    # (seeded: 0.135 deg)
    assert e.shape == t.shape and 0.05 < math.degrees(float(np.std(e))) < 0.6, math.degrees(float(np.std(e)))
    fixes = [g for g in s1_run.gps if g.valid]
    ft = np.array([g.t_s for g in fixes])
    j = np.clip(np.searchsorted(t, ft), 0, t.size - 1)
    tn, te = s1_run.column("north_m"), s1_run.column("east_m")

    def ideal(heading_err: np.ndarray, fix_ne: np.ndarray, cross_std_mps: float = 0.0) -> tuple[float, float]:
        r = ideal_on_run_errors(cfg, t, psi, heading_err, s1_run.column("ur_mps"), s1_run.column("vr_mps"),
                                (float(tn[0]), float(te[0])), ft, fix_ne, s1_run.column("current_speed_mps"),
                                beta_c_rad=math.radians(sc.current_dir_deg), vc0_mps=0.1, vc0_std_mps=0.1,
                                within_frac=0.1, cross_current_std_mps=cross_std_mps)
        return r.mean_err_2nd_half_frac, r.first_within_s

    # WHEN the fixes are the truth and the heading has no error, THEN from 0.1 m/s it finds the truth's 0.2 m/s
    # within 10 % inside a minute and within 1.5 % over the second half (what is left: the dead reckoning's 2D
    # kinematics against the plant's 6-DOF, the waves)
    err, first = ideal(np.zeros_like(e), np.column_stack([tn[j], te[j]]))
    # seeded: -1.39 % and 39 s (a thin margin, 0.11 % of the 1.5; no sensor noise enters, only the seeded run's
    # kinematics and waves, so only a change to those can move it)
    assert abs(err) < 0.015 and first <= 60.0, (err, first)
    # AND on the run's own fixes and heading error it gives a figure for the seed, with beta_c known and with the
    # current across it unknown (as the MA-INS carries it)
    own = np.array([s1_run.origin.to_ned(g.lat_deg, g.lon_deg) for g in fixes])
    known, first_k = ideal(e, own)
    unknown, _ = ideal(e, own, cross_std_mps=0.1)
    print(f"\nthe ideal estimator on this run's errors: 2nd-half mean {100 * known:+.2f} % (beta_c known), "
          f"{100 * unknown:+.2f} % (the current across it unknown); first within 10 % after {first_k:.0f} s")
    assert math.isfinite(known) and math.isfinite(unknown) and abs(known) < 0.1 and abs(unknown) < 0.1  # 1.0, 1.2 %
    # AND the run's own heading error is what moves it: without it, on the same fixes, the figure changes
    assert ideal(np.zeros_like(e), own)[0] != pytest.approx(known, abs=1e-4)


def test_evaluate_reports_the_ideal_on_each_seeds_own_errors_beside_the_mains() -> None:
    """``hrc-auv evaluate S4`` prints, per seed, the ideal estimator run on that seed's own errors under the
    MA-INS's row, and counts the seeds on which it met S4's goals."""
    from tools.analysis.evaluation import current_table, ideal_own_line

    rec = {"current_true_mean_2nd_half_mps": 0.2, "current_mean_2nd_half_mps": 0.205, "current_first_10pct_s": 9.0,
           "current_settle_10pct_s": 75.0, "current_std_60s_mps": 0.035, "current_std_2nd_half_mps": 0.0056,
           "current_z_2nd_half": 0.9}
    goal = [{"goal": "MA-INS current speed within 10 % of the truth in <= 60 s, each seed"}]
    seeds = [{"seed": 1, "strategies": {"mains": rec},
              "current_ideal_own": {"mean_err_2nd_half_frac": 0.0215, "first_within_s": 81.0},
              "current_ideal_own_cross": {"mean_err_2nd_half_frac": 0.0323, "first_within_s": 81.0}},
             {"seed": 2, "strategies": {"mains": rec},
              "current_ideal_own": {"mean_err_2nd_half_frac": -0.0004, "first_within_s": 30.0},
              "current_ideal_own_cross": {"mean_err_2nd_half_frac": -0.0004, "first_within_s": None}}]
    report = {"goals": goal, "per_seed": seeds}
    rows = [ln.split() for ln in current_table(report).splitlines()[1:]]
    # THEN each seed's MA-INS row is followed by the ideal's (beta_c known; the current across it unknown), its
    # error in per cent of the truth's mean
    assert [r[:2] for r in rows] == [["1", "mains"], ["1", "ideal-own"], ["1", "ideal-own-cross"], ["2", "mains"],
                                     ["2", "ideal-own"], ["2", "ideal-own-cross"]]
    assert rows[1][2:5] == ["81", "-", "+2.15"] and rows[2][4] == "+3.23" and rows[4][4] == "-0.04"
    # AND the counts: within 2 % on seed 2 only (both), within 60 s on seed 2 with beta_c known; a never (None,
    # as a NaN reads back from JSON) is not within
    line = ideal_own_line(report)
    assert line is not None
    assert "beta_c known: within 10 % in 60 s on 1/2 seeds, 2nd-half mean within 2 % on 1/2" in line
    assert "unknown: within 10 % in 60 s on 0/2 seeds, 2nd-half mean within 2 % on 1/2" in line
    assert ideal_own_line({"goals": goal, "per_seed": [{"seed": 1, "strategies": {"mains": rec}}]}) is None


def test_s4_with_the_compass_uncorrected_the_mains_no_longer_takes_its_curve_for_current(cfg: Config,
                                                                                          plant: Nldm) -> None:
    """``hrc-auv simulate S4`` with the defaults: the AHRS's deviation curve (1 deg RMS) is not corrected, as in
    the paper. Told so (no learnt curve: ``StrategyInit.heading_calibrated`` False), the MA-INS sizes its heading
    error state by the uncorrected compass and turns its INS by the AHRS heading less it (docs/mathematics.md, 'The
    error states'); believing the compass (the error state sized for a learnt curve's residual, the INS turned by
    the AHRS heading) it read the curve's cross-track velocity as current. Seed 17 is the issue's run (the full S4:
    -15.1 % and first within 10 % after 1405 s before; docs/figures.md has the 20 seeds), flown 600 s here. Seeded
    and deterministic: a failure is a change of the filter or the simulator, not chance."""
    from dataclasses import replace as dc_replace

    s4 = get_scenario("S4", cfg).with_overrides(duration_s=600.0)
    h = Harness(cfg, s4, seed=17, plant=plant)
    raw = strategy_init(s4)
    assert raw.heading_calibrated is False  # the harness's start: no curve corrects the AHRS
    est = {"mains": make_strategy("mains", cfg, h.origin, raw)}
    believing = make_strategy("mains", cfg, h.origin, dc_replace(raw, heading_calibrated=True))
    believing.name = "mains@believes-compass"
    est[believing.name] = believing
    h.estimators = est
    res = h.run()
    truth = res.column("current_speed_mps")
    half = len(truth) // 2

    def err_pct(name: str) -> float:
        return 100.0 * (float(np.mean(res.nav_array(name, "current_speed_mps")[half:])) / float(np.mean(truth[half:]))
                        - 1.0)

    told, believed = err_pct("mains"), err_pct("mains@believes-compass")
    print(f"\nS4 seed 17, 600 s, compass uncorrected: second-half V_c error {told:+.2f} % (the default), "
          f"{believed:+.2f} % believing the compass")
    assert abs(told) < 5.0  # seeded: +1.57 %
    assert abs(believed) > 10.0  # seeded: -16.7 %: what the default did before


def test_evaluate_prints_the_mains_over_the_ideal_ratio_and_the_median_first_times() -> None:
    """S4's figure against the ideal: the RMS over the seeds of the MA-INS's second-half mean current error over
    the ideal's (on the same seeds' errors, the current across beta_c unknown), and both median first times within
    10 %."""
    from tools.analysis.evaluation import ideal_ratio, ideal_ratio_line

    def mains(err_pct: float, first_s: float) -> dict[str, float]:
        return {"current_true_mean_2nd_half_mps": 0.2, "current_mean_2nd_half_mps": 0.2 * (1.0 + err_pct / 100.0),
                "current_first_10pct_s": first_s}

    seeds = [{"seed": 1, "strategies": {"mains": mains(3.0, 9.0)},
              "current_ideal_own_cross": {"mean_err_2nd_half_frac": 0.02, "first_within_s": 81.0}},
             {"seed": 2, "strategies": {"mains": mains(-4.0, 238.0)},
              "current_ideal_own_cross": {"mean_err_2nd_half_frac": 0.0, "first_within_s": None}},
             {"seed": 3, "strategies": {"mains": mains(1.0, 25.0)},
              "current_ideal_own_cross": {"mean_err_2nd_half_frac": -0.01, "first_within_s": 30.0}}]
    r = ideal_ratio({"per_seed": seeds})
    assert r is not None
    # THEN RMS sqrt((9 + 16 + 1) / 3) over sqrt((4 + 0 + 1) / 3); the medians of 9, 238, 25 and of 81, never, 30
    assert r["mains_rms_pct"] == pytest.approx(math.sqrt(26 / 3)) and r["ideal_rms_pct"] == pytest.approx(
        math.sqrt(5 / 3))
    assert r["ratio"] == pytest.approx(math.sqrt(26 / 5))
    assert r["mains_first_median_s"] == 25.0 and r["ideal_first_median_s"] == 81.0
    line = ideal_ratio_line({"per_seed": seeds})
    assert line is not None and "ratio 2.28 (goal <= 1.10)" in line and "25 s against 81 s" in line
    # AND a seed without the ideal's run: no figure
    assert ideal_ratio({"per_seed": [*seeds, {"seed": 4, "strategies": {"mains": mains(1.0, 9.0)}}]}) is None
