"""MA-INS error states (``nav.bias_states``, docs/mathematics.md): off, the filter is the nine-state one bit for bit;
on, a GPS whose error is a slow Gauss-Markov (the sensor model) no longer makes it overconfident, and a current
direction told wrong is corrected through the current across ``beta_c``."""

from __future__ import annotations

import math

import numpy as np
import pytest
from nav_synthetic import straight_run

from app.config import Config, replace
from app.nav.mains import BGN, BPSI, N_X, N_XA, VCX, Inp, MainsFilter, MainsStrategy
from app.nav.strategy import StrategyInit
from app.nav.vdnm import Meas
from app.vehicle_model import derive, steady_surge_speed_mps
from drivers.vocab.geo import Origin
from drivers.vocab.messages import NavState as S

BETA = math.radians(100.0)


def _on(cfg: Config, on: bool = True) -> Config:
    return replace(cfg, {"nav": {"bias_states": on}})


def _init(cfg: Config, heading: float, beta: float = BETA, calibrated: bool = True) -> StrategyInit:
    """The start; ``calibrated``: the AHRS heading is corrected by a learnt curve (the synthetic runs' heading has
    none to correct: their compass is exact)."""
    u = steady_surge_speed_mps(derive(cfg.vehicle), 500.0)
    return StrategyInit(heading_rad=heading, u_mps=u, rpm=500.0, current_speed_mps=0.2, current_dir_rad=beta,
                        heading_calibrated=calibrated)


def _correlated_gps(rows: np.ndarray, truth: np.ndarray, seed: int, var_m2: float = 5.26, frac: float = 0.8,
                    tau_s: float = 60.0) -> np.ndarray:
    """The fixes of ``rows`` made as the simulated GPS makes them: truth plus a Gauss-Markov (``frac`` of the variance,
    ``tau_s``) plus white noise, per axis."""
    rng = np.random.default_rng(seed)
    out = rows.copy()
    k = np.flatnonzero(rows[:, Inp.GPS_VALID] != 0.0)
    a = math.exp(-1.0 / tau_s)
    s_gm, s_w = math.sqrt(frac * var_m2), math.sqrt((1.0 - frac) * var_m2)
    b = rng.normal(0.0, s_gm, 2)
    for i in k:
        b = a * b + s_gm * math.sqrt(1.0 - a * a) * rng.standard_normal(2)
        out[i, Inp.GPS_N] = truth[i, 0] + b[0] + s_w * rng.standard_normal()
        out[i, Inp.GPS_E] = truth[i, 1] + b[1] + s_w * rng.standard_normal()
    return out


def test_the_heading_error_state_is_the_uncorrected_compass_s_until_a_learnt_curve_corrects_it(cfg: Config) -> None:
    from dataclasses import replace as dc_replace

    from app.nav.heading_cal import DeviationCurve
    from app.vehicle import VehicleTick

    # GIVEN the error states on, and an AHRS heading with no learnt curve (the default start) or with B..E learnt
    raw = MainsFilter(_on(cfg), _init(cfg, 0.4, calibrated=False))
    cal = MainsFilter(_on(cfg), _init(cfg, 0.4))
    # THEN uncorrected the heading error state is the compass's whole error, as the config declares it, and the
    # fed-back INS is turned by the AHRS heading less it; corrected, the curve's residual and the AHRS heading
    nav = cfg.nav
    assert raw.P[BPSI, BPSI] == pytest.approx(math.radians(nav.heading_bias_uncalibrated_std_deg) ** 2, rel=1e-12)
    assert cal.P[BPSI, BPSI] == pytest.approx(math.radians(nav.heading_bias_std_deg) ** 2, rel=1e-12)
    assert nav.heading_bias_uncalibrated_std_deg > 2.0 * nav.heading_bias_std_deg
    assert raw.heading_feedback and not cal.heading_feedback
    assert not MainsFilter(_on(cfg, False), _init(cfg, 0.4, calibrated=False)).heading_feedback  # nine states
    assert StrategyInit().heading_calibrated is False  # a raw AHRS unless told
    # WHEN the filter runs a straight leg whose AHRS heading reads 1 deg off, the INS turns by its estimate
    u = steady_surge_speed_mps(derive(cfg.vehicle), 500.0)
    rows, _ = straight_run(6000, heading_rad=0.4, u_mps=u, vc_mps=0.2, beta_rad=BETA, gps_std_m=1.0, seed=3)
    rows[:, Inp.HEADING] += math.radians(1.0)
    raw.run_batch(rows)
    cal.run_batch(rows)
    assert raw.ins[15] == pytest.approx(raw.x[BPSI], abs=1e-6)  # InsIdx.HCORR: b_psi of the last reset
    assert cal.ins[15] == 0.0
    # AND the vehicle tick tells its strategies which case they are in: its curve's B..E learnt or not
    assert not DeviationCurve().corrects_turns
    learnt = DeviationCurve(identified=(False, True, True, True, True))
    assert learnt.corrects_turns and not DeviationCurve(identified=(True, False, True, True, True)).corrects_turns
    for curve, want in ((None, False), (learnt, True)):
        # (told the opposite at the start: the tick's own curve decides)
        tick = VehicleTick(_on(cfg), pilot=False, strategies=("mains",), origin=Origin(59.0, 10.0),
                           init=dc_replace(_init(cfg, 0.4), heading_calibrated=not want), heading_cal=curve)
        assert tick.init is not None and tick.init.heading_calibrated is want
        assert tick.estimators["mains"].filter.heading_feedback is (not want)


@pytest.mark.portable  # bit for bit, one build
def test_off_the_filter_is_the_nine_state_one_and_on_the_error_states_are_wired(cfg: Config) -> None:
    u = steady_surge_speed_mps(derive(cfg.vehicle), 500.0)
    rows, _ = straight_run(3000, heading_rad=0.4, u_mps=u, vc_mps=0.2, beta_rad=BETA, gps_std_m=2.0, seed=4)
    off = MainsFilter(_on(cfg, False), _init(cfg, 0.4))
    assert off.n_x == N_X and off.P.shape == (N_X, N_X) and off.M is off.model.M
    on = MainsFilter(_on(cfg), _init(cfg, 0.4))
    assert on.n_x == N_XA and on.P.shape == (N_XA, N_XA) and on.M.shape == (5, N_XA, N_XA)
    # the AHRS row measures psi + xh2 + b_psi; a fix measures position plus the GPS error
    c = on.hidx[Meas.PSI_AHRS, -1]
    assert set(on.hidx[Meas.PSI_AHRS, :c]) == {S.PSI, S.XH2, BPSI}
    nav = cfg.nav
    assert on.prm[6] == nav.gps_variance_m2 * (1.0 - nav.gps_correlated_fraction)
    assert on.P[BGN, BGN] == nav.gps_variance_m2 * nav.gps_correlated_fraction
    # each error state is a stationary Gauss-Markov: Phi^2 P + Q = P
    for k in (BPSI, BGN):
        assert math.isclose(on.M[0, k, k] ** 2 * on.P[k, k] + on.M[2, k, k], on.P[k, k], rel_tol=1e-12)
    # the same run through both: the nine states differ (the error states take part), both stay finite
    a, b = off.run_batch(rows), on.run_batch(rows)
    assert a.x.shape == b.x.shape == (3000, N_X)
    assert np.all(np.isfinite(b.x)) and not np.array_equal(a.x, b.x)
    assert a.counters["repairs"] == b.counters["repairs"] == 0


def test_a_correlated_gps_error_no_longer_makes_the_filter_overconfident(cfg: Config) -> None:
    # GIVEN 30 min straight at the surface with the simulated GPS (2 m Gauss-Markov over 60 s), four seeds
    u = steady_surge_speed_mps(derive(cfg.vehicle), 500.0)
    nees = {False: [], True: []}
    for seed in range(4):
        rows, truth = straight_run(180_000, heading_rad=0.4, u_mps=u, vc_mps=0.2, beta_rad=BETA, gps_std_m=0.0,
                                   heading_std_rad=0.002, seed=seed)
        rows = _correlated_gps(rows, truth, seed)
        for on in (False, True):
            res = MainsFilter(_on(cfg, on), _init(cfg, 0.4)).run_batch(rows)
            e = res.x[:, [S.X, S.Y]] - truth
            k = slice(30_000, None, 100)  # after 5 min, once a second
            pxx, pyy, pxy = res.p_diag[k, S.X], res.p_diag[k, S.Y], res.p_ne[k]
            det = pxx * pyy - pxy**2
            en, ee = e[k, 0], e[k, 1]
            nees[on].append(float(np.mean((pyy * en**2 - 2 * pxy * en * ee + pxx * ee**2) / det)))
    # THEN the nine-state filter takes the fixes for white and believes their average (NEES far above 2);
    # with the error states the position NEES averages near its 2 degrees of freedom
    # (seeded: 65.9 measured, seeds 50-101; with the error states 1.59, seeds 0.70-3.05)
    assert np.mean(nees[False]) > 10.0, nees
    assert 0.5 < np.mean(nees[True]) < 4.0, nees


def test_a_current_direction_told_wrong_is_corrected_across_beta_c(cfg: Config) -> None:
    # GIVEN the water flowing 8 deg off the direction the filter was built with, 40 min of GPS fixes on two
    # headings (a straight leg alone cannot tell a current across it from a heading error)
    u = steady_surge_speed_mps(derive(cfg.vehicle), 500.0)
    true_beta = BETA + math.radians(8.0)
    legs = []
    for j, psi in enumerate((0.4, 0.4 + math.pi / 2)):
        rows, _ = straight_run(120_000, heading_rad=psi, u_mps=u, vc_mps=0.2, beta_rad=true_beta, gps_std_m=1.0,
                               seed=10 + j)
        legs.append(rows)
    # the second leg continues the first: its time and position follow on
    b = legs[1].copy()
    b[:, Inp.T] += legs[0][-1, Inp.T] + 0.01
    last = np.flatnonzero(legs[0][:, Inp.GPS_VALID])[-1]
    end = legs[0][last, [Inp.GPS_N, Inp.GPS_E]]
    b[:, Inp.GPS_N] += end[0]
    b[:, Inp.GPS_E] += end[1]
    rows = np.vstack((legs[0], b))
    s = MainsStrategy(_on(cfg), Origin(59.0, 10.0), _init(cfg, 0.4))
    s.filter.run_batch(rows)
    est = s.estimate(float(rows[-1, Inp.T]))
    # THEN the estimated current points within 3 deg of the water's (the nine-state filter keeps its 8 deg error)
    err = math.degrees(math.remainder(est.current_dir_rad - true_beta, 2 * math.pi))
    assert abs(err) < 3.0, (err, est.current_speed_mps, s.filter.x[VCX])
    assert abs(est.current_speed_mps - 0.2) < 0.03
