"""EM-calibrated against data-sheet Q and R on held-out seeds (docs/figures.md), in-process, on S1's first 400 s.

What is asserted is what this simulator supports (the full figure, on S2, is ``hrc-auv em-eval``, in
docs/figures.md): on the paper's nine-state model the calibration generalises in likelihood, with GPS it makes
the filter's position better, and without GPS (dead reckoning) it does not make it worse. The goal (ratio 0.8)
is not asserted: here it measured about 0.93 with GPS, 0.85 on S2. On the 13-state model the vehicle flies, EM
learns the error states' Gauss-Markov parameters within their declared bounds without lowering the likelihood.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from app.config import load_config
from app.nav.offline.em import log_likelihood
from sim.scenarios import get_scenario
from tools.analysis.em_eval import calibrate_runs, calibrated_noise, em_problem, evaluate, fly, pooled

pytestmark = pytest.mark.slow(s=20)  # flies runs to calibrate on

DURATION_S = 400.0  # the first straight leg and the first 90 deg turn
TRAIN_SEED = 1
TEST_SEEDS = (2, 3)


@pytest.fixture(scope="module")
def experiment():
    cfg = load_config()
    sc = replace(get_scenario("S1", cfg), duration_s=DURATION_S)
    # GIVEN one training run and two held-out runs of the same manoeuvre (other seeds: other sensor noise,
    # waves, turn-on biases, GPS errors)
    train = fly(cfg, sc, TRAIN_SEED)
    tests = [fly(cfg, sc, s) for s in TEST_SEEDS]
    # WHEN Q and R are calibrated by EM on the training run (20 iterations, diagonal, joint; default rows)
    trainings = calibrate_runs(cfg, [(TRAIN_SEED, train)], iterations=20, tolerance=1e-3, full=False, staged=False,
                               error_states=False)
    Q, R = pooled(trainings)
    return cfg, trainings, Q, R, tests


def test_em_never_decreases_the_likelihood(experiment):
    _, trainings, _, _, _ = experiment
    ll = np.array(trainings[0].result.loglik_history)
    assert ll.size >= 2
    assert np.all(np.diff(ll) >= 0.0)


def test_calibration_raises_the_held_out_likelihood(experiment):
    """THEN the calibrated model explains runs it never saw better than the data sheet does."""
    cfg, trainings, Q, R, tests = experiment
    ll = trainings[0].result.loglik_history
    gain_train = ll[-1] - ll[0]
    for res in tests:
        pb = em_problem(cfg, res, error_states=False)
        ll_sheet = log_likelihood(pb.model, pb.z, pb.Q0, pb.R0, mask=pb.mask)
        ll_em = log_likelihood(pb.model, pb.z, Q, R, mask=pb.mask)
        # seeded: 1.85 nats per step on the training run, 1.84 and 1.83 on the held-out ones (0.92 needed)
        assert (ll_em - ll_sheet) / pb.n_steps > 0.5 * gain_train / trainings[0].problem.n_steps, f"seed {res.seed}"


def test_calibrated_filter_is_better_with_gps_and_not_worse_without(experiment):
    """THEN the MA-INS with the EM Q and R, replayed on the held-out runs, has an RMS position error below the
    data-sheet one with GPS (measured 0.965 and 0.932 on seeds 2, 3), and no more than 1 % above it without
    (measured 0.997 and 0.999: the calibrated rows are mostly the GPS's)."""
    cfg, trainings, Q, R, tests = experiment
    noise = calibrated_noise(trainings, Q, R)
    for res in tests:
        r, _ = evaluate(cfg, res, noise)
        assert r.rms_m["data-sheet/gps"] < 10.0  # the baseline is a working filter, not a strawman: 2.9, 2.0 m
        assert r.ratio("gps") < 0.98, f"seed {res.seed}: {r.rms_m}"  # seeded: 0.965, 0.932
        assert r.ratio("nogps") <= 1.01, f"seed {res.seed}: {r.rms_m}"  # 0.997, 0.999


def test_em_of_the_vehicles_filter_learns_its_error_states_within_their_bounds(experiment):
    """The 13-state model, built from the filter's own matrices (``mains.error_state_matrices``): EM's
    log-likelihood never falls, the Gauss-Markov parameters it writes are inside the bounds the config declares
    (the config accepts them), and the filter on the calibration flies the error states."""
    from app.config import replace as config_replace
    from app.nav.calibration_data import calibrated_filter
    from app.nav.mains import BGN, BPSI, dense_error_state_model, error_state_parameters
    from sim.harness import strategy_init

    cfg, _, _, _, tests = experiment
    train = tests[0]
    t = calibrate_runs(cfg, [(TRAIN_SEED, train)], iterations=6, tolerance=1e-3, full=False, staged=False)[0]
    pb = t.problem
    assert pb.error_states and pb.n_states == 13
    # the problem's matrices are the filter's, at its first operating point
    from app.nav.vdnm import Vdnm

    var, a, _ = error_state_parameters(cfg, False)
    phi, _, _, _ = dense_error_state_model(Vdnm(cfg, pb.beta_c_rad).build(float(pb.psi0_rad[0])), var, a, cfg.nav.dt_s)
    np.testing.assert_array_equal(pb.model.A[0], phi)
    ll = np.array(t.result.loglik_history)
    assert np.all(np.diff(ll) >= 0.0) and ll[-1] > ll[0]
    gm = {g.name: g for g in t.result.gauss_markov}
    assert gm["heading"].phi != pb.model.A[0][BPSI, BPSI] or gm["gps"].phi != pb.model.A[0][BGN, BGN]
    noise = calibrated_noise([t], *pooled([t]))
    es = noise.error_states
    assert es is not None
    nav = noise.config(cfg).nav  # the config refuses a value outside a declared bound (ConfigError)
    assert nav.bias_states and nav.heading_bias_uncalibrated_std_deg == es.heading_bias_std_deg
    f = calibrated_filter(config_replace(cfg, {}), strategy_init(train.scenario), noise)
    assert f.n_x == 13


def test_the_oracle_tuning_bounds_what_any_calibration_could_reach(experiment):
    """``hrc-auv em-eval --oracle-tune``: the nine-state filter's noise tuned on the held-out runs themselves. It
    starts at the data sheet and keeps only what lowers the median RMS ratio, so it never ends above 1; a value a
    parameter's bounds refuse is skipped and counted, not fatal; its factors give its ratio again."""
    from tools.analysis.em_eval import Replay, _scaled, oracle_tune

    cfg, _, _, _, tests = experiment
    replays = [Replay.of(r) for r in tests]
    # x1000 is beyond both parameters' bounds (1 rad, 10 m/s/sqrt(Hz)) from wherever x0.3 and x3 left them
    got = oracle_tune(cfg, replays, keys=("r_psi_ahrs_rad", "q_pos_mps_rthz"), factors=(0.3, 3.0, 1000.0), passes=1)
    assert got.refused == 2 and got.replays == (1 + 4) * len(replays)
    assert got.median_ratio_gps <= 1.0 and len(got.ratio_gps) == len(replays)
    # measured on S1's 400 s: the data sheet is not at this filter's optimum (seeded: median 0.998, of 0.999 and
    # 0.997; a thin margin, 0.002, but it fails only at exactly 1, when no step is kept: last bits cannot undo a
    # step worth 0.2 %)
    assert got.median_ratio_gps < 1.0
    from app.nav.mains import MainsFilter

    c = _scaled(cfg, got.factors)
    ref = _scaled(cfg, {})
    again = []
    for r in replays:
        xs = [MainsFilter(k, r.init).run_batch(r.inputs).x for k in (c, ref)]
        e = [np.hypot(x[:, 3] - r.north_m, x[:, 4] - r.east_m) for x in xs]
        again.append(float(np.sqrt(np.mean(e[0] ** 2)) / np.sqrt(np.mean(e[1] ** 2))))
    assert float(np.median(again)) == pytest.approx(got.median_ratio_gps, rel=1e-9)
