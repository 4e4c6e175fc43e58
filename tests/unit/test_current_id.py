"""Sea-current identification from synthetic sliding circles: accuracy, robustness, honest errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from app.config import CurrentIdConfig
from app.nav.current_id import (
    CurrentIdError,
    circumcentres,
    fit_noise_model,
    identify_current,
    identify_current_from_residual,
    model_residual_positions,
)

pytestmark = pytest.mark.portable  # numbers against references and each other (make test-portable)

# GPS error of the sensor model / config sensors.gps: 5.26 m^2 per axis, 80 % Gauss-Markov (60 s), 20 % white
GPS_VAR_M2 = 5.26
GPS_GM_SIGMA_M = math.sqrt(0.8 * GPS_VAR_M2)
GPS_WHITE_SIGMA_M = math.sqrt(0.2 * GPS_VAR_M2)
GPS_TAU_S = 60.0


def sliding_circle(duration_s: float, vc_mps: float, beta_c_deg: float, *, rate_radps: float = 0.06,
                   speed_mps: float = 1.5, dt_s: float = 1.0, psi0_rad: float = 0.3,
                   offset_m: tuple[float, float] = (40.0, -25.0)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Analytic turn at a constant yaw rate through the water (radius speed / rate), carried by a
    current V_c towards beta_c: p(t) = p0 + R (sin psi, -cos psi) + v_c t, psi = psi0 + r t."""
    t = np.arange(0.0, duration_s + 1e-9, dt_s)
    psi = psi0_rad + rate_radps * t
    radius = speed_mps / rate_radps
    b = math.radians(beta_c_deg)
    north = offset_m[0] + radius * np.sin(psi) + vc_mps * math.cos(b) * t
    east = offset_m[1] - radius * np.cos(psi) + vc_mps * math.sin(b) * t
    return t, north, east


def gps_noise(t: np.ndarray, rng: np.random.Generator, *, gm_sigma_m: float = GPS_GM_SIGMA_M,
              white_sigma_m: float = GPS_WHITE_SIGMA_M, tau_s: float = GPS_TAU_S) -> np.ndarray:
    """(n, 2) first-order Gauss-Markov (exact discretisation) plus white noise, per axis."""
    n = t.size
    g = np.empty((n, 2))
    g[0] = rng.normal(0.0, gm_sigma_m, 2)
    a = np.exp(-np.diff(t) / tau_s)
    w = rng.normal(0.0, 1.0, (n, 2))
    for k in range(1, n):
        g[k] = a[k - 1] * g[k - 1] + gm_sigma_m * math.sqrt(1.0 - a[k - 1] ** 2) * w[k]
    return g + rng.normal(0.0, white_sigma_m, (n, 2))


def dbeta(a_deg: float, b_deg: float) -> float:
    return (a_deg - b_deg + 180.0) % 360.0 - 180.0


QUADRANT_BETAS = (30.0, 120.0, 210.0, 300.0)


# --------------------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------------------


def test_circumcentre_and_shape_factor() -> None:
    a = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    b = np.array([[0.0, 1.0], [1.0, 0.0], [1.0, 0.0]])
    c = np.array([[-1.0, 0.0], [0.5, math.sqrt(3) / 2], [2.0, 0.0]])
    centre, radius, q = circumcentres(a, b, c)
    np.testing.assert_allclose(centre[0], [0.0, 0.0], atol=1e-12)  # points on the unit circle
    assert radius[0] == pytest.approx(1.0)
    assert q[1] == pytest.approx(1.0)  # equilateral
    np.testing.assert_allclose(centre[1], [0.5, math.sqrt(3) / 6], atol=1e-12)
    assert q[2] == 0.0 and np.isnan(centre[2]).all()  # collinear


# --------------------------------------------------------------------------------------------------
# Accuracy
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("vc", [0.1, 0.2, 0.3])
@pytest.mark.parametrize("beta", QUADRANT_BETAS)
def test_noise_free_circles_are_identified_exactly(vc: float, beta: float) -> None:
    # GIVEN a 400 s (3.8 turns, non-integer) analytic sliding circle, no noise
    t, n, e = sliding_circle(400.0, vc, beta)
    # WHEN the current is identified
    r = identify_current(t, n, e)
    # THEN the drift-corrected regression is exact and the paper's line is within its trochoid bias
    assert abs(dbeta(r.beta_c_deg, beta)) < 0.01
    assert r.V_c_mps == pytest.approx(vc, rel=1e-3)
    assert abs(dbeta(r.beta_c_line_deg, beta)) < 1.0
    assert r.n_centres_rejected == 0 and r.n_centres_used > 300
    assert r.radius_m == pytest.approx(25.0, rel=1e-3)
    assert r.turns == pytest.approx(400.0 * 0.06 / (2 * math.pi), rel=0.02)


def test_raw_centre_regression_has_the_trochoid_bias_the_drift_correction_removes() -> None:
    t, n, e = sliding_circle(400.0, 0.3, 120.0)
    raw = identify_current(t, n, e, CurrentIdConfig(drift_iterations=0))
    corrected = identify_current(t, n, e)
    assert raw.iterations == 0 and corrected.iterations >= 1
    assert 0.05 < abs(dbeta(raw.beta_c_deg, 120.0)) < 2.0
    assert abs(dbeta(corrected.beta_c_deg, 120.0)) < 0.01


def test_port_turn_and_ins_rate_samples() -> None:
    # turning to port (negative yaw rate), positions at 20 Hz as an INS gives them
    t, n, e = sliding_circle(300.0, 0.2, 250.0, rate_radps=-0.08, dt_s=0.05)
    r = identify_current(t, n, e)
    assert r.turns < -3.0
    assert abs(dbeta(r.beta_c_deg, 250.0)) < 0.01 and r.V_c_mps == pytest.approx(0.2, rel=1e-3)


@pytest.mark.parametrize("vc", [0.1, 0.2, 0.3])
@pytest.mark.parametrize("q", range(4))
def test_gps_noise_with_time_correlation(vc: float, q: int) -> None:
    # GIVEN 30 min of circling (1 Hz fixes) with the simulated GPS error, 80 % of it correlated over 60 s.
    # A shorter circle cannot meet 2 deg at 0.1 m/s with this error: over 40 seeds the direction error
    # was 4.6 deg RMS at 400 s, 1.0 at 1200 s, 0.56 at 1800 s (max 1.06); half of that at 0.2 m/s.
    beta = QUADRANT_BETAS[q]
    t, n, e = sliding_circle(1800.0, vc, beta)
    noise = gps_noise(t, np.random.default_rng(1000 + 10 * q + int(vc * 10)))
    # WHEN the current is identified from the noisy fixes
    r = identify_current(t, n + noise[:, 0], e + noise[:, 1])
    # THEN direction within 2 deg, speed within 10 %, and the errors within 4 standard errors. Seeded (one noise
    # draw per case): margins over the twelve cases, worst direction 0.68 deg, speed 1.9 %, |z| 3.09 (speed, 0.2
    # m/s, second quadrant), line 0.72 deg
    assert abs(dbeta(r.beta_c_deg, beta)) <= 2.0
    assert abs(r.V_c_mps - vc) <= 0.1 * vc
    assert abs(dbeta(r.beta_c_deg, beta)) <= 4.0 * r.beta_c_se_deg
    assert abs(r.V_c_mps - vc) <= 4.0 * r.V_c_se_mps
    # the paper's line through the raw centres: same accuracy on direction
    assert abs(dbeta(r.beta_c_line_deg, beta)) <= 2.0


def test_standard_errors_match_the_scatter_over_seeds() -> None:
    # GIVEN 24 seeds of the default 400 s manoeuvre with GPS error (errors several degrees there)
    z_beta, z_v = [], []
    for seed in range(24):
        beta = QUADRANT_BETAS[seed % 4]
        t, n, e = sliding_circle(400.0, 0.2, beta)
        noise = gps_noise(t, np.random.default_rng(seed))
        r = identify_current(t, n + noise[:, 0], e + noise[:, 1])
        z_beta.append(dbeta(r.beta_c_deg, beta) / r.beta_c_se_deg)
        z_v.append((r.V_c_mps - 0.2) / r.V_c_se_mps)
    # THEN error / standard error has a spread near 1 (it was 2.5 with a residual HAC estimate). Seeded: 1.28 for
    # both, 0.32 inside the band's top
    assert 0.6 < float(np.std(z_beta)) < 1.6
    assert 0.6 < float(np.std(z_v)) < 1.6


def test_noise_model_recovers_gps_error_parameters() -> None:
    t = np.arange(0.0, 3000.0, 1.0)
    r = gps_noise(t, np.random.default_rng(4))
    m = fit_noise_model(t, r)
    assert m.gm_var_m2 == pytest.approx(0.8 * GPS_VAR_M2, rel=0.35)
    assert m.white_var_m2 == pytest.approx(0.2 * GPS_VAR_M2, rel=0.35)
    assert m.gm_time_s == pytest.approx(GPS_TAU_S, rel=0.5)


def test_outlier_fixes_are_downweighted() -> None:
    # GIVEN a 600 s circle with modest noise and 5 % of the fixes thrown 40 m off (multipath)
    rng = np.random.default_rng(8)
    t, n, e = sliding_circle(600.0, 0.2, 210.0)
    noise = gps_noise(t, rng, gm_sigma_m=0.5, white_sigma_m=0.5)
    n, e = n + noise[:, 0], e + noise[:, 1]
    bad = rng.choice(t.size, t.size // 20, replace=False)
    ang = rng.uniform(0, 2 * np.pi, bad.size)
    n[bad] += 40.0 * np.cos(ang)
    e[bad] += 40.0 * np.sin(ang)
    # WHEN identified robustly, and with the Huber threshold so high it is least squares
    robust = identify_current(t, n, e)
    plain = identify_current(t, n, e, CurrentIdConfig(huber_k=100.0))
    # THEN the robust fit stays within 2 deg and 10 %, and it did down-weight centres
    assert robust.n_centres_downweighted > 0
    assert abs(dbeta(robust.beta_c_deg, 210.0)) <= 2.0
    assert abs(robust.V_c_mps - 0.2) <= 0.02
    assert abs(dbeta(plain.beta_c_deg, 210.0)) > abs(dbeta(robust.beta_c_deg, 210.0))


def test_gaps_in_the_fixes_skip_triplets() -> None:
    t, n, e = sliding_circle(600.0, 0.2, 30.0)
    keep = (t < 200.0) | (t > 260.0)
    r = identify_current(t[keep], n[keep], e[keep])
    assert r.n_triplets_skipped > 0
    assert abs(dbeta(r.beta_c_deg, 30.0)) < 0.05 and r.V_c_mps == pytest.approx(0.2, rel=1e-3)


def test_result_serialises() -> None:
    t, n, e = sliding_circle(300.0, 0.2, 30.0)
    d = identify_current(t, n, e).to_dict()
    json.dumps(d)
    assert {"beta_c_deg", "V_c_mps", "beta_c_se_deg", "V_c_se_mps", "n_centres_used"} <= set(d)


# --------------------------------------------------------------------------------------------------
# Model residual
# --------------------------------------------------------------------------------------------------


def test_model_residual_is_the_centre_drift() -> None:
    # GIVEN measured positions of a sliding circle and a model run of the same commands without current
    t, n, e = sliding_circle(400.0, 0.25, 300.0)
    _, mn, me = sliding_circle(400.0, 0.0, 0.0, offset_m=(0.0, 0.0))
    rng = np.random.default_rng(3)
    noise = gps_noise(t, rng)
    rn, re = model_residual_positions(n + noise[:, 0], e + noise[:, 1], mn, me)
    # THEN the residual regressed on time gives the current
    r = identify_current_from_residual(t, rn, re)
    assert r.method == "residual"
    assert abs(dbeta(r.beta_c_deg, 300.0)) <= 2.0 and abs(r.V_c_mps - 0.25) <= 0.025
    assert abs(dbeta(r.beta_c_deg, 300.0)) <= 4.0 * r.beta_c_se_deg
    # and the residual is not a turning path: identify_current says so and names the other function
    with pytest.raises(CurrentIdError, match=r"not a turning path.*identify_current_from_residual"):
        identify_current(t, rn, re)


def test_model_residual_shapes_must_match() -> None:
    with pytest.raises(CurrentIdError, match="same times"):
        model_residual_positions(np.zeros(5), np.zeros(5), np.zeros(4), np.zeros(4))


# --------------------------------------------------------------------------------------------------
# Refused input
# --------------------------------------------------------------------------------------------------


def test_too_short() -> None:
    t, n, e = sliding_circle(30.0, 0.2, 30.0)
    with pytest.raises(CurrentIdError, match=r"manoeuvre too short: 30\.0 s"):
        identify_current(t, n, e)


def test_straight_track_is_not_a_turning_path() -> None:
    t = np.arange(0.0, 400.0, 1.0)
    rng = np.random.default_rng(1)
    with pytest.raises(CurrentIdError, match=r"not a turning path: it turns 0\.0"):
        identify_current(t, 1.5 * t + rng.normal(0, 0.3, t.size), 0.2 * t + rng.normal(0, 0.3, t.size))


def test_weaving_track_is_not_a_turning_path() -> None:
    # S-turns: heading swings +-80 deg, so the track turns both ways
    t = np.arange(0.0, 600.0, 1.0)
    psi = math.radians(80.0) * np.sin(2 * np.pi * t / 120.0)
    n = np.cumsum(1.5 * np.cos(psi))
    e = np.cumsum(1.5 * np.sin(psi))
    with pytest.raises(CurrentIdError, match="not a turning path"):
        identify_current(t, n, e, CurrentIdConfig(min_turns=0.0))


def test_too_few_valid_centres() -> None:
    # a spacing of half the turn period puts the first and last point of every triplet together
    t, n, e = sliding_circle(600.0, 0.05, 30.0)
    half_period = math.pi / 0.06
    with pytest.raises(CurrentIdError, match="too few valid centres"):
        identify_current(t, n, e, CurrentIdConfig(spacing_s=half_period, min_shape=0.3))


def test_bad_arrays() -> None:
    t, n, e = sliding_circle(300.0, 0.2, 30.0)
    n_bad = n.copy()
    n_bad[7] = np.nan
    with pytest.raises(CurrentIdError, match=r"north_m\[7\] is nan"):
        identify_current(t, n_bad, e)
    with pytest.raises(CurrentIdError, match="differ in length"):
        identify_current(t, n[:-1], e)
    t_bad = t.copy()
    t_bad[10] = t_bad[9]
    with pytest.raises(CurrentIdError, match="not strictly increasing at index 10"):
        identify_current(t_bad, n, e)
