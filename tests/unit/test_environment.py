"""Current and wave models of sim/environment.py against their closed forms (docs/mathematics.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm, solve_continuous_lyapunov

from app.config import EnvironmentConfig, load_config, replace
from sim.environment import (
    Environment,
    gauss_markov_coeffs,
    van_loan,
    wave_gain,
    wave_matrices,
    wave_stationary_cov,
)

pytestmark = pytest.mark.portable  # numbers against references and each other (make test-portable)


def env_cfg(overrides: dict | None = None) -> EnvironmentConfig:
    cfg = load_config()
    if overrides:
        cfg = replace(cfg, {"environment": overrides})
    return cfg.environment


def sample_variance_sd(autocov: np.ndarray, n: int) -> float:
    """Std of the zero-mean sample variance (1/n) sum x_k^2 of a stationary Gaussian sequence of n samples.

    Var = (2 / n^2) sum_{i,j} gamma(i - j)^2 = (2 / n^2) [n gamma_0^2 + 2 sum_k (n - k) gamma_k^2].
    """
    k = np.arange(1, len(autocov))
    total = n * autocov[0] ** 2 + 2.0 * np.sum((n - k) * autocov[1:] ** 2)
    return math.sqrt(2.0 * total) / n


@pytest.mark.parametrize(("omega0", "lam", "std"), [(6.0, 0.1, 0.003), (1.2, 0.05, 0.02), (6.0, 0.7, 0.06)])
def test_wave_gain_closed_form_gives_the_stationary_std(omega0: float, lam: float, std: float) -> None:
    # GIVEN K_w from the closed form, WHEN the continuous Lyapunov equation is solved numerically,
    # THEN the output xh2 has exactly the target variance and the closed-form covariance holds
    k_w = wave_gain(std, omega0, lam)
    a, b = wave_matrices(omega0, lam)
    p = solve_continuous_lyapunov(a, -(k_w**2) * (b @ b.T))
    assert p[1, 1] == pytest.approx(std**2, rel=1e-10)
    np.testing.assert_allclose(p, wave_stationary_cov(omega0, lam, k_w), rtol=1e-9, atol=1e-18)


def test_van_loan_discretisation_is_exact() -> None:
    # Phi is the matrix exponential, and Q_d keeps the stationary covariance stationary: P = Phi P Phi^T + Q_d
    omega0, lam, dt = 6.0, 0.1, 0.01
    a, b = wave_matrices(omega0, lam)
    phi, qd = van_loan(a, b @ b.T, dt)
    np.testing.assert_allclose(phi, expm(a * dt), rtol=1e-12, atol=1e-15)
    p = wave_stationary_cov(omega0, lam, 1.0)
    np.testing.assert_allclose(qd, p - phi @ p @ phi.T, rtol=1e-8, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(qd) > 0.0)
    # first-order Gauss-Markov: the same identity in one dimension
    a1, b1 = gauss_markov_coeffs(1.0 / 600.0, 0.005, 0.01)
    assert a1 == pytest.approx(math.exp(-0.01 / 600.0))
    assert b1**2 == pytest.approx(0.005**2 * (1.0 - a1**2))


@pytest.mark.parametrize("sea_state", [2, 3])
def test_wave_channels_have_the_configured_std(sea_state: int) -> None:
    cfg = env_cfg({"waves": {"sea_state": sea_state}})
    env = Environment(cfg, np.random.default_rng(11), 0.01)
    n = 360_000  # one hour at 100 Hz
    _, wave = env.draw(n)
    want = np.array([cfg.waves.heading_std_by_sea_state_rad[sea_state], cfg.waves.sway_std_by_sea_state_mps[sea_state],
                     cfg.waves.heave_std_by_sea_state_mps[sea_state]])
    # the honest tolerance: the sampling spread of the variance of this correlated process over one hour
    p = wave_stationary_cov(cfg.waves.omega0_radps, cfg.waves.damping_lambda, 1.0)
    lags = 3000  # the autocovariance has decayed to 1e-8 of its start by then (lambda omega0 = 0.6 /s)
    rho = np.empty(lags)
    m = np.eye(2)
    for k in range(lags):
        rho[k] = (m @ p)[1, 1] / p[1, 1]
        m = env.wave_phi @ m
    rel_sd = sample_variance_sd(rho, n)  # of the variance, for unit variance
    tol = 4.0 * rel_sd
    assert tol < 0.1
    got_var = np.mean(wave**2, axis=0)
    # seeded: the variances sit -0.08, +1.48 and +1.04 of their sampling sd from 1 (allowed 4), both sea states
    np.testing.assert_allclose(got_var / want**2, 1.0, atol=tol)
    # xh2 is the rate of xh1, so its hour mean is (xh1_end - xh1_0) / T, of order sigma / (omega0 T) = 5e-5 sigma
    assert np.all(np.abs(np.mean(wave, axis=0)) < 0.01 * want)


def test_waves_attenuate_with_depth_by_the_dispersion_law() -> None:
    cfg = env_cfg()
    surface = Environment(cfg, np.random.default_rng(5), 0.01)
    deep = Environment(cfg, np.random.default_rng(5), 0.01)
    k = cfg.waves.omega0_radps**2 / 9.81
    for i in range(500):
        s0 = surface.step(i * 0.01, 0.0)
        s1 = deep.step(i * 0.01, 1.5)
        np.testing.assert_allclose(s1.wave_body_mps, s0.wave_body_mps * math.exp(-k * 1.5), rtol=1e-12, atol=0)
        assert s0.wave_body_mps[0] == 0.0
        assert s1.wave_heading_rad == s0.wave_heading_rad  # the heading channel is what the AHRS sees
        assert s1.current_speed_mps == s0.current_speed_mps


def test_sea_state_zero_is_calm() -> None:
    env = Environment(env_cfg({"waves": {"sea_state": 0}}), np.random.default_rng(1), 0.01)
    _, wave = env.draw(1000)
    assert np.all(wave == 0.0)


def test_current_gauss_markov_has_the_right_mean_and_std_and_stays_in_bounds() -> None:
    cfg = env_cfg()
    cur = cfg.current
    # the discretisation is exact, so a 5 s step has the statistics of the 0.01 s one: 278 h (1700
    # correlation times) in 200000 steps
    dt, n = 5.0, 200_000
    env = Environment(cfg, np.random.default_rng(3), dt)
    vc, _ = env.draw(n)
    assert np.all(vc >= 0.0)
    assert np.all(vc <= cur.max_speed_mps)
    a = math.exp(-cur.gauss_markov_mu_per_s * dt)
    # std of the sample mean of an AR(1): sigma sqrt((1 + a) / ((1 - a) n)), with the start at the mean
    sd_mean = cur.gauss_markov_sigma_mps * math.sqrt((1.0 + a) / ((1.0 - a) * n))
    # seeded: the mean is 0.51 of its sampling sd off, the variance 1.07 (allowed 4 each)
    assert abs(vc.mean() - cur.speed_mps) < 4.0 * sd_mean
    gamma = cur.gauss_markov_sigma_mps**2 * a ** np.arange(5_000)
    sd_var = sample_variance_sd(gamma, n)
    assert abs(np.mean((vc - cur.speed_mps) ** 2) - cur.gauss_markov_sigma_mps**2) < 4.0 * sd_var
    assert 4.0 * sd_var < 0.2 * cur.gauss_markov_sigma_mps**2


def test_current_clips_at_both_bounds() -> None:
    high = Environment(env_cfg({"current": {"speed_mps": 0.29, "gauss_markov_sigma_mps": 0.05}}),
                       np.random.default_rng(2), 1.0)
    low = Environment(env_cfg({"current": {"speed_mps": 0.01, "gauss_markov_sigma_mps": 0.05}}),
                      np.random.default_rng(2), 1.0)
    vh, _ = high.draw(20_000)
    vl, _ = low.draw(20_000)
    assert vh.max() == 0.3 and np.all(vh >= 0.0)
    assert vl.min() == 0.0 and np.all(vl <= 0.3)


def test_current_direction_is_constant_or_drifts_and_the_vector_agrees() -> None:
    env = Environment(env_cfg(), np.random.default_rng(1), 0.01, current_speed_mps=0.2, current_dir_deg=30.0)
    for i in range(200):
        s = env.step(i * 0.01, 2.0)
        assert s.current_dir_rad == pytest.approx(math.radians(30.0))
        np.testing.assert_allclose(s.current_ned_mps, s.current_speed_mps
                                   * np.array([math.cos(s.current_dir_rad), math.sin(s.current_dir_rad), 0.0]))
    drifting = Environment(env_cfg({"current": {"direction_drift_degps": 0.01}}), np.random.default_rng(1), 0.01)
    assert math.degrees(drifting.step(100.0, 0.0).current_dir_rad) == pytest.approx(100.0 + 1.0)
    assert math.degrees(drifting.step(10000.0, 0.0).current_dir_rad) == pytest.approx(200.0 - 360.0)


def test_draw_is_the_stream_step_reads() -> None:
    cfg = env_cfg()
    a = Environment(cfg, np.random.default_rng(9), 0.01)
    b = Environment(cfg, np.random.default_rng(9), 0.01)
    n = 5000  # more than one block
    vc, wave = a.draw(n)
    steps = [b.step(i * 0.01, 0.0) for i in range(n)]
    np.testing.assert_array_equal(vc, [s.current_speed_mps for s in steps])
    np.testing.assert_array_equal(wave[:, 0], [s.wave_heading_rad for s in steps])
    np.testing.assert_array_equal(wave[:, 1:], [s.wave_body_mps[1:] for s in steps])


def test_same_seed_same_bits_different_seed_differs() -> None:
    cfg = env_cfg()

    def run(seed: int) -> np.ndarray:
        env = Environment(cfg, np.random.default_rng(seed), 0.01)
        rows = []
        for i in range(3000):
            s = env.step(i * 0.01, 0.2)
            rows.append([s.current_speed_mps, s.current_dir_rad, s.wave_heading_rad, *s.current_ned_mps,
                         *s.wave_body_mps])
        return np.array(rows)

    r1, r2, r3 = run(4), run(4), run(5)
    assert r1.tobytes() == r2.tobytes()
    assert not np.array_equal(r1[:, 2], r3[:, 2])
    assert not np.array_equal(r1[:, 0], r3[:, 0])


def test_bad_inputs_are_refused_with_what_is_wrong() -> None:
    cfg = env_cfg()
    with pytest.raises(ValueError, match=r"0\.5 m/s is outside \[0, 0\.3\]"):
        Environment(cfg, np.random.default_rng(1), 0.01, current_speed_mps=0.5)
    with pytest.raises(ValueError, match="dt_s must be positive"):
        Environment(cfg, np.random.default_rng(1), 0.0)
