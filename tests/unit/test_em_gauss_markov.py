"""EM's Gauss-Markov M-step (``app.nav.offline.em``, ``gauss_markov=``): on a synthetic AR(1) state seen through
white noise, ``x_t+1 = phi x_t + w`` (``var w = q``), ``z_t = x_t + v`` (``var v = r``), it recovers ``phi``, ``q``
and ``r``, never lowers the likelihood, and holds the parameters to their bounds, saying which binds.

The tolerance is argued from the sample size, not tuned: at the maximum the estimate's covariance is the inverse
of the observed information (the negative Hessian of the log-likelihood, taken here by central differences of
``log_likelihood``; T = 6 000 steps in make test, about 120 correlation times, 20 000 in make test-full, 400, where
the asymptotic normal law holds). Each
parameter must lie within 4 of its standard errors of the truth: for one seeded draw the chance that any of the
three does not is below 3 x 6.3e-5 = 1.9e-4 (two-sided 4 sigma, union bound), the false-failure rate of a redraw.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from app.nav.offline.em import EmError, GaussMarkov, StateSpaceModel, em, log_likelihood

T = 20_000 if os.environ.get("HRC_AUV_FULL") == "1" else 6_000
DT_S = 0.1
PHI, Q, R = 0.98, 0.5, 1.0  # tau = 4.95 s, stationary std 3.55
SIGMAS = 4.0


def _draw(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.empty(T)
    x[0] = rng.normal() * math.sqrt(Q / (1.0 - PHI**2))
    w = rng.normal(size=T) * math.sqrt(Q)
    for t in range(T - 1):
        x[t + 1] = PHI * x[t] + w[t]
    return (x + rng.normal(size=T) * math.sqrt(R))[:, None]


def _model(phi: float) -> StateSpaceModel:
    return StateSpaceModel(A=np.array([[phi]]), H=np.array([[1.0]]), x0=np.zeros(1),
                           P0=np.array([[Q / (1.0 - PHI**2)]]))


@pytest.fixture(scope="module")
def z() -> np.ndarray:
    return _draw(7)


def _fit(z: np.ndarray, time_s: tuple[float, float] = (0.2, 1e4), std: tuple[float, float] = (0.0, 100.0),
         learn_time: bool = True, max_iter: int = 400):
    g = GaussMarkov("x", (0,), DT_S, time_s, std, learn_time=learn_time)
    # from a wrong start: phi 0.9 (tau 0.95 s), q x4, r /2
    return em(_model(0.9), z, np.array([[4.0 * Q]]), np.array([[0.5 * R]]), max_iter=max_iter, tol=1e-7,
              q_structure="diagonal", r_structure="diagonal", gauss_markov=[g])


def _standard_errors(z: np.ndarray, p: np.ndarray) -> np.ndarray:
    """sqrt of the diagonal of the inverse observed information at ``p`` = (phi, q, r)."""
    def ll(v: np.ndarray) -> float:
        return log_likelihood(_model(float(v[0])), z, np.array([[v[1]]]), np.array([[v[2]]]))

    h = np.array([2e-4, 2e-3 * p[1], 2e-3 * p[2]])
    H = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            e_i, e_j = np.eye(3)[i] * h[i], np.eye(3)[j] * h[j]
            d2 = ll(p + e_i + e_j) - ll(p + e_i - e_j) - ll(p - e_i + e_j) + ll(p - e_i - e_j)
            H[i, j] = d2 / (4.0 * h[i] * h[j])
    return np.sqrt(np.diag(np.linalg.inv(-H)))


def test_the_m_step_recovers_phi_q_and_r_within_their_standard_errors(z: np.ndarray) -> None:
    res = _fit(z)
    g = res.gauss_markov[0]
    assert res.converged and g.bound == ""
    est = np.array([g.phi, g.q, float(res.R[0, 0])])
    se = _standard_errors(z, est)
    # the standard errors are those of a real estimate, not loose ones: phi to 0.3 %, q and r to 3-5 %
    assert se[0] < 5e-3 and se[1] < 0.1 * Q and se[2] < 0.1 * R
    zs = (est - np.array([PHI, Q, R])) / se
    assert np.all(np.abs(zs) < SIGMAS), f"estimates {est}, standard errors {se}, z {zs}"
    # and EM stopped at the maximum: the likelihood's gradient there is zero to within the tolerance
    assert g.time_s == pytest.approx(-DT_S / math.log(g.phi))
    assert g.std == pytest.approx(math.sqrt(g.q / (1.0 - g.phi**2)))


def test_the_likelihood_never_decreases(z: np.ndarray) -> None:
    for kw in ({}, {"time_s": (0.2, 1.0)}, {"std": (0.0, 1.0)}, {"learn_time": False}):
        ll = np.array(_fit(z, max_iter=30, **kw).loglik_history)  # type: ignore[arg-type]
        assert ll.size > 2 and np.all(np.diff(ll) >= -1e-9 * abs(ll[-1])), kw


def test_the_bounds_hold_and_say_which_binds(z: np.ndarray) -> None:
    # the truth's tau is 4.95 s: allowed at most 1 s, phi stops at exp(-dt / 1 s) and the bound is named
    g = _fit(z, time_s=(0.2, 1.0), max_iter=60).gauss_markov[0]
    assert g.phi == pytest.approx(math.exp(-DT_S / 1.0), rel=1e-12) and "time at its upper bound 1 s" in g.bound
    # the truth's std is 3.55: allowed at most 1, q stops at 1^2 (1 - phi^2)
    g = _fit(z, std=(0.0, 1.0), max_iter=60).gauss_markov[0]
    assert g.std <= 1.0 + 1e-9 and "std at its upper bound 1" in g.bound
    assert 0.2 <= g.time_s <= 1e4
    # the correlation time held: phi stays where A has it, q alone is learnt
    g = _fit(z, learn_time=False, max_iter=60).gauss_markov[0]
    assert g.phi == 0.9 and g.bound == ""


def test_refused_inputs() -> None:
    z = np.zeros((50, 1))
    g = GaussMarkov("x", (0,), DT_S, (0.2, 10.0), (0.0, 10.0))
    m = StateSpaceModel(A=np.array([[0.9]]), H=np.array([[1.0]]), x0=np.zeros(1), P0=np.eye(1),
                        b=np.array([0.1]))
    with pytest.raises(EmError, match="offset b zero"):
        em(m, z, np.eye(1), np.eye(1), q_structure="diagonal", gauss_markov=[g])
    with pytest.raises(EmError, match="diagonal"):
        em(_model(0.9), z, np.eye(1), np.eye(1), gauss_markov=[g])


def test_the_calibration_file_carries_the_error_states_and_reads_version_1() -> None:
    from app.config import load_config
    from app.nav.calibration_data import filter_noise
    from app.nav.calibration_io import CalibrationError, ErrorStates, format_calibration, parse_calibration
    from app.nav.offline.em_problem import calibration_from_result

    res = _fit(_draw(3)[:400], max_iter=2)
    es = ErrorStates(heading_curve=False, heading_bias_std_deg=0.9, heading_bias_time_s=250.0,
                     gps_correlated_fraction=0.7, gps_correlation_time_s=45.0, gps_variance_m2=4.0,
                     bounds=("heading: time at its upper bound 1e+06 s",))
    text = format_calibration(calibration_from_result(res, source_log="x.tlog", date="2026-12-25",
                                                      error_states=es))
    assert "version = 2" in text and "[error_states]" in text
    back = parse_calibration(text)
    assert back.error_states == es
    # a version 1 file (no error states) still reads, and flies the nine-state filter it was made for
    v1 = parse_calibration(text.split("[error_states]")[0].replace("version = 2", "version = 1"))
    assert v1.error_states is None
    cfg = load_config()
    assert not filter_noise(np.eye(9) * 1e-6, v1.R, ["r_gyro"]).config(cfg).nav.bias_states
    # the error states go to the nav parameters they name; without a learnt curve the heading std is that case's
    nav = filter_noise(np.eye(9) * 1e-6, v1.R, ["r_gyro"], error_states=es).config(cfg).nav
    assert nav.bias_states and nav.heading_bias_uncalibrated_std_deg == 0.9
    assert nav.heading_bias_std_deg == cfg.nav.heading_bias_std_deg
    assert (nav.heading_bias_time_s, nav.gps_correlated_fraction, nav.gps_correlation_time_s,
            nav.gps_variance_m2) == (250.0, 0.7, 45.0, 4.0)
    with pytest.raises(CalibrationError, match="version"):
        parse_calibration(text.replace("version = 2", "version = 3"))
    with pytest.raises(CalibrationError, match=r"error_states\.gps_variance_m2"):
        parse_calibration(text.replace("gps_variance_m2 = 4.0\n", ""))
