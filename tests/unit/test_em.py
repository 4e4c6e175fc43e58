"""EM calibration of Q and R (app/nav/offline/em.py) against closed forms and independent implementations.

References: pykalman 0.11.2 ``KalmanFilter.em`` / ``smooth`` (masked arrays hide whole steps),
filterpy 2.0.0 ``KalmanFilter`` + ``rts_smoother`` (no offsets, no lag-one term), and a brute-force
joint Gaussian of all states and measurements of a tiny run (exact conditioning on the observed
entries) for per-element masks, which neither library supports.
"""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter as FpKalmanFilter
from filterpy.kalman import rts_smoother
from pykalman import KalmanFilter as PkKalmanFilter
from scipy import optimize
from scipy.linalg import block_diag
from scipy.stats import multivariate_normal

from app.nav.calibration_io import (
    CalibrationError,
    format_calibration,
    parse_calibration,
    read_calibration,
    write_calibration,
)
from app.nav.offline.em import EmError, EmProgress, StateSpaceModel, em, kalman_smoother, log_likelihood
from app.nav.offline.em_problem import calibration_from_result


def simulate(rng: np.random.Generator, A_stack: np.ndarray, A_index: np.ndarray, b: np.ndarray | None,
             H: np.ndarray, Q: np.ndarray, R: np.ndarray, x0: np.ndarray, P0: np.ndarray, T: int,
             H_index: np.ndarray | None = None) -> np.ndarray:
    """Draw z (T, m) from the model itself (H one matrix, or a stack with H_index)."""
    n, m = H.shape[-1], H.shape[-2]
    Hs = H[None] if H.ndim == 2 else H
    hi = np.zeros(T, dtype=np.int64) if H_index is None else H_index
    x = rng.multivariate_normal(x0, P0)
    w = rng.multivariate_normal(np.zeros(n), Q, size=T)
    v = rng.multivariate_normal(np.zeros(m), R, size=T)
    z = np.empty((T, m))
    for t in range(T):
        if t:
            x = A_stack[A_index[t - 1]] @ x + (0.0 if b is None else b[t - 1]) + w[t - 1]
        z[t] = Hs[hi[t]] @ x + v[t]
    return z


def small_model(rng: np.random.Generator, T: int, b_on: bool = True):
    """3 states, 2 correlated measurements; two transition and two measurement matrices switching
    along the run (as the VDNM's do at operating-point changes)."""
    A1 = np.array([[0.9, 0.1, 0.0], [0.0, 0.8, 0.2], [0.05, 0.0, 0.95]])
    A2 = np.array([[0.85, 0.0, 0.1], [0.1, 0.9, 0.0], [0.0, -0.1, 0.9]])
    A_stack = np.stack([A1, A2])
    A_index = ((np.arange(T - 1) // 37) % 2).astype(np.int64)
    H_stack = np.stack([np.array([[1.0, 0.0, 0.0], [0.0, 0.5, 1.0]]), np.array([[1.0, 0.0, 0.3], [0.0, 0.5, 0.8]])])
    H_index = ((np.arange(T) // 37) % 2).astype(np.int64)
    Q = np.array([[0.5, 0.1, 0.0], [0.1, 0.2, 0.0], [0.0, 0.0, 0.1]])
    R = np.array([[0.3, 0.05], [0.05, 0.4]])
    b = 0.3 * rng.normal(size=(T - 1, 3)) if b_on else None
    x0, P0 = np.array([0.5, -0.2, 0.1]), np.diag([1.0, 0.5, 2.0])
    z = simulate(rng, A_stack, A_index, b, H_stack, Q, R, x0, P0, T, H_index)
    model = StateSpaceModel(A=A_stack, A_index=A_index, b=b, H=H_stack, H_index=H_index, x0=x0, P0=P0)
    return model, z, Q, R


def pykalman_of(model: StateSpaceModel, Q: np.ndarray, R: np.ndarray) -> PkKalmanFilter:
    A_steps = model.A[model.A_index]  # pykalman wants one matrix per transition, and per step
    return PkKalmanFilter(transition_matrices=A_steps, observation_matrices=model.H[model.H_index],
                          transition_covariance=Q,
                          observation_covariance=R, transition_offsets=model.b, initial_state_mean=model.x0,
                          initial_state_covariance=model.P0)


def joint_gaussian(model: StateSpaceModel, Q: np.ndarray, R: np.ndarray, T: int):
    """Mean and covariance of the stacked states (nT) and measurements (mT) of a tiny run."""
    n = model.n_states
    A_stack = np.asarray(model.A)
    maps = [np.zeros((n, n * T))]
    maps[0][:, :n] = np.eye(n)  # noise vector: [x_0 - x0, w_0, ..., w_T-2]
    mean = [np.asarray(model.x0, dtype=float)]
    for t in range(T - 1):
        A = A_stack[model.A_index[t]]
        e = np.zeros((n, n * T))
        e[:, n * (t + 1): n * (t + 2)] = np.eye(n)
        maps.append(A @ maps[-1] + e)
        mean.append(A @ mean[-1] + (0.0 if model.b is None else model.b[t]))
    M = np.vstack(maps)
    D = np.zeros((n * T, n * T))
    D[:n, :n] = model.P0
    for t in range(1, T):
        D[n * t: n * (t + 1), n * t: n * (t + 1)] = Q
    Sxx = M @ D @ M.T
    Hb = block_diag(*[model.H[model.H_index[t]] for t in range(T)])
    Szz = Hb @ Sxx @ Hb.T + np.kron(np.eye(T), R)
    mx = np.concatenate(mean)
    return mx, Sxx, Hb @ mx, Szz, Sxx @ Hb.T


# ----------------------------------------------------------------------------------------------
# E-step


def test_smoother_and_likelihood_agree_with_pykalman() -> None:
    model, z, Q, R = small_model(np.random.default_rng(1), 400)
    out = kalman_smoother(model, z, Q, R)
    kf = pykalman_of(model, Q, R)
    xf, Pf = kf.filter(z)
    xs, Ps = kf.smooth(z)
    np.testing.assert_allclose(out.x_filt, xf, rtol=0, atol=1e-11)
    np.testing.assert_allclose(out.P_filt, Pf, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.x_smooth, xs, rtol=0, atol=1e-11)
    np.testing.assert_allclose(out.P_smooth, Ps, rtol=0, atol=1e-12)
    assert out.loglik == pytest.approx(kf.loglikelihood(z), rel=1e-12)


def test_rts_smoother_agrees_with_filterpy() -> None:
    # filterpy's rts_smoother has no offsets, hence b = 0; Fs[k] moves step k to k+1 as in our A_index
    rng = np.random.default_rng(2)
    T = 300
    model, z, Q, R = small_model(rng, T, b_on=False)
    out = kalman_smoother(model, z, Q, R)
    fs = [model.A[model.A_index[k]] for k in range(T - 1)] + [model.A[0]]
    kf = FpKalmanFilter(dim_x=3, dim_z=2)
    kf.x = model.x0.reshape(3, 1).copy()
    kf.P = model.P0.copy()
    kf.Q, kf.R = Q, R
    xs_f, Ps_f = [], []
    for t in range(T):
        if t:
            kf.predict(F=fs[t - 1])
        kf.update(z[t].reshape(2, 1), H=model.H[model.H_index[t]])  # a column z (filterpy's update wants one)
        xs_f.append(kf.x.ravel().copy())
        Ps_f.append(kf.P.copy())
    Xs, Ps = np.array(xs_f), np.array(Ps_f)
    np.testing.assert_allclose(out.x_filt, Xs, rtol=0, atol=1e-10)
    np.testing.assert_allclose(out.P_filt, Ps, rtol=0, atol=1e-10)
    xsm, Psm, _, _ = rts_smoother(Xs, Ps, fs, [Q] * T)
    np.testing.assert_allclose(out.x_smooth, xsm, rtol=0, atol=1e-10)
    np.testing.assert_allclose(out.P_smooth, Psm, rtol=0, atol=1e-10)


def test_per_element_mask_matches_joint_gaussian_conditioning() -> None:
    # GIVEN a tiny run with some single measurement rows missing (and a whole step missing)
    rng = np.random.default_rng(3)
    T = 7
    model, z, Q, R = small_model(rng, T)
    mask = np.ones_like(z, dtype=bool)
    mask[1, 0] = mask[2, 1] = mask[4, 0] = False
    z = z.copy()
    z[5, :] = np.nan  # NaN means missing too
    # WHEN the filter/smoother run
    out = kalman_smoother(model, z, Q, R, mask=mask)
    # THEN they equal the exact conditional of the joint Gaussian on the observed entries
    obs = (mask & np.isfinite(z)).ravel()
    mx, Sxx, mz, Szz, Sxz = joint_gaussian(model, Q, R, T)
    zo = np.nan_to_num(z).ravel()[obs]
    So = Szz[np.ix_(obs, obs)]
    K = np.linalg.solve(So, Sxz[:, obs].T).T
    mean = mx + K @ (zo - mz[obs])
    cov = Sxx - K @ Sxz[:, obs].T
    n = 3
    for t in range(T):
        np.testing.assert_allclose(out.x_smooth[t], mean[n * t: n * t + n], atol=1e-10)
        np.testing.assert_allclose(out.P_smooth[t], cov[n * t: n * t + n, n * t: n * t + n], atol=1e-10)
        if t:
            np.testing.assert_allclose(out.P_lag1[t], cov[n * t: n * t + n, n * (t - 1): n * t], atol=1e-10)
    assert out.loglik == pytest.approx(multivariate_normal(mz[obs], So).logpdf(zo), rel=1e-10)


# ----------------------------------------------------------------------------------------------
# EM against pykalman


@pytest.mark.parametrize("masked", [False, True])
def test_em_agrees_with_pykalman_after_same_iterations(masked: bool) -> None:
    """Both implement the same recursions in double precision; they differ only in rounding (scalar
    whitened updates and Cholesky here, pinv there), and EM contracts errors near its fixed point, so
    after 8 iterations the covariances agree to 1e-9 relative (measured: 1e-14). pykalman hides a
    whole step when any entry is masked, so the masked variant masks whole steps."""
    model, z, _, _ = small_model(np.random.default_rng(4), 250)
    Q0, R0 = np.eye(3), np.eye(2)
    if masked:
        hide = np.random.default_rng(5).random(len(z)) < 0.3
        zm = np.ma.masked_array(z, mask=np.repeat(hide[:, None], 2, axis=1))
        mask = ~np.ma.getmaskarray(zm)
    else:
        zm, mask = z, None
    res = em(model, z, Q0, R0, mask=mask, max_iter=8, tol=0.0)
    kf = pykalman_of(model, Q0, R0)
    kf.em(zm, n_iter=8, em_vars=["transition_covariance", "observation_covariance"])
    np.testing.assert_allclose(res.Q, kf.transition_covariance, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(res.R, kf.observation_covariance, rtol=1e-9, atol=1e-12)
    assert res.final_loglik == pytest.approx(kf.loglikelihood(zm), rel=1e-10)
    assert res.iterations == 8 and not res.converged


# ----------------------------------------------------------------------------------------------
# recovery of known noise


def test_em_recovers_known_q_and_r_diagonals_within_10_percent() -> None:
    """Identifiable by design: every state is measured (H = I) and A is known, stable and non-white
    (poles 0.8-0.9, a damped rotation), so each measurement's spectrum is a coloured part set by Q
    plus a white floor set by R; with R comparable to Q both show. A 12-seed Monte Carlo of this set-up
    at 20 000 steps gave errors of 2 % RMS, 7 % worst; seed 0 is used here."""
    A = np.array([[0.9, 0.1, 0, 0], [0, 0.8, 0, 0], [0, 0, 0.85, 0.1], [0, 0, -0.1, 0.85]])
    H = np.eye(4)
    q, r = np.array([1.0, 0.5, 2.0, 0.3]), np.array([1.0, 0.8, 1.5, 0.6])
    rng = np.random.default_rng(0)
    T = 20_000
    model = StateSpaceModel(A=A, H=H, x0=np.zeros(4), P0=10.0 * np.eye(4))
    z = simulate(rng, A[None], np.zeros(T - 1, dtype=np.int64), None, H, np.diag(q), np.diag(r),
                 np.zeros(4), np.eye(4), T)
    res = em(model, z, np.eye(4), np.eye(4), max_iter=300, tol=1e-3, q_structure="diagonal",
             r_structure="diagonal")
    assert res.converged
    np.testing.assert_allclose(np.diag(res.Q), q, rtol=0.10)  # seed 0: -2.6, +2.8, +1.1, -0.9 %
    np.testing.assert_allclose(np.diag(res.R), r, rtol=0.10)  # +3.8, -1.7, +2.9, +1.8 %
    assert np.count_nonzero(res.Q - np.diag(np.diag(res.Q))) == 0
    assert np.count_nonzero(res.R - np.diag(np.diag(res.R))) == 0
    assert np.all(np.diff(res.loglik_history) >= -1e-9 * abs(res.final_loglik))


# ----------------------------------------------------------------------------------------------
# monotonicity, masks, options


@pytest.mark.parametrize(
    ("mode", "q_structure", "r_structure", "partial"),
    [("joint", "full", "full", True), ("joint", "diagonal", "diagonal", True), ("staged", "full", "full", True),
     ("staged", "diagonal", "full", False), ("r_only", "full", "diagonal", True), ("q_only", "full", "full", True)],
)
def test_log_likelihood_never_decreases(mode: str, q_structure: str, r_structure: str, partial: bool) -> None:
    model, z, _, _ = small_model(np.random.default_rng(6), 600)
    mask = np.ones_like(z, dtype=bool)
    if partial:  # row 1 missing in stretches (a GPS-like row), row 0 missing at random
        mask[:, 1] = (np.arange(len(z)) // 50) % 3 == 0
        mask[np.random.default_rng(7).random(len(z)) < 0.1, 0] = False
    seen: list[EmProgress] = []
    res = em(model, z, 2.0 * np.eye(3), np.array([[1.0, 0.3], [0.3, 1.0]]), mask=mask, max_iter=15, tol=0.0,
             q_structure=q_structure, r_structure=r_structure, mode=mode, callback=seen.append)
    ll = np.array(res.loglik_history)
    assert np.all(np.diff(ll) >= -1e-9 * abs(ll[-1]))
    assert ll[-1] > ll[0] + 1.0  # it did improve on the poor guess
    assert len(seen) == len(ll) and [p.loglik for p in seen] == list(ll)
    assert res.iterations == sum(res.stage_iterations) == len(ll) - 1


@pytest.mark.portable  # bit for bit, one build
def test_nan_in_z_is_the_same_as_mask() -> None:
    model, z, Q, R = small_model(np.random.default_rng(8), 200)
    mask = np.random.default_rng(9).random(z.shape) > 0.2
    z_nan = np.where(mask, z, np.nan)
    a = em(model, z, Q, R, mask=mask, max_iter=3, tol=0.0)
    b = em(model, z_nan, Q, R, max_iter=3, tol=0.0)
    np.testing.assert_array_equal(a.Q, b.Q)
    np.testing.assert_array_equal(a.R, b.R)
    np.testing.assert_array_equal(a.n_observed, mask.sum(axis=0))


def _pattern_sums(model: StateSpaceModel, z: np.ndarray, mask: np.ndarray, Q: np.ndarray, R: np.ndarray):
    out = kalman_smoother(model, z, Q, R, mask=mask)
    per_step = []
    for t in range(len(z)):
        o = np.flatnonzero(mask[t])
        Ho = model.H[model.H_index[t]][o]
        r = z[t, o] - Ho @ out.x_smooth[t]
        per_step.append((o, np.outer(r, r) + Ho @ out.P_smooth[t] @ Ho.T))
    return per_step


@pytest.mark.parametrize("nested", [True, False])
def test_r_m_step_with_partial_masks_maximises_the_expected_log_likelihood(nested: bool) -> None:
    """Nested row sets (row 0 always, row 1 in stretches, like INS and GPS) take the closed form;
    crossing ones (row 0 also missing alone) the inner missing-data EM."""
    # GIVEN rows observed on different sets of steps, and correlated R
    model, z, Q, _ = small_model(np.random.default_rng(10), 300)
    mask = np.ones_like(z, dtype=bool)
    mask[:, 1] = (np.arange(len(z)) // 40) % 2 == 0
    if not nested:
        mask[::7, 0] = False
    R0 = np.array([[0.6, 0.2], [0.2, 0.9]])
    per_step = _pattern_sums(model, z, mask, Q, R0)

    def neg_q(theta: np.ndarray) -> float:
        L = np.array([[np.exp(theta[0]), 0.0], [theta[1], np.exp(theta[2])]])
        Rm = L @ L.T
        f = 0.0
        for o, S in per_step:
            if len(o):
                Ro = Rm[np.ix_(o, o)]
                f += 0.5 * (np.linalg.slogdet(Ro)[1] + np.trace(np.linalg.solve(Ro, S)))
        return f

    best = optimize.minimize(neg_q, np.zeros(3), method="BFGS", options={"gtol": 1e-10})
    Lb = np.array([[np.exp(best.x[0]), 0.0], [best.x[1], np.exp(best.x[2])]])
    # WHEN one R-only M-step runs
    res = em(model, z, Q, R0, mask=mask, max_iter=1, tol=0.0, mode="r_only")
    # THEN it lands on the maximiser; and the diagonal variant is the observed-rows-only mean
    np.testing.assert_allclose(res.R, Lb @ Lb.T, rtol=1e-6)
    res_d = em(model, z, Q, np.diag(np.diag(R0)), mask=mask, max_iter=1, tol=0.0, mode="r_only",
               r_structure="diagonal")
    per_step_d = _pattern_sums(model, z, mask, Q, np.diag(np.diag(R0)))
    for i in range(2):
        vals = [S[list(o).index(i), list(o).index(i)] for o, S in per_step_d if i in o]
        assert res_d.R[i, i] == pytest.approx(np.mean(vals), rel=1e-10)
    assert res_d.R[0, 1] == 0.0


@pytest.mark.portable  # bit for bit, one build
def test_index_stacks_equal_per_step_matrices() -> None:
    model, z, _, _ = small_model(np.random.default_rng(11), 150)
    per_step = StateSpaceModel(A=model.A[model.A_index], H=model.H[model.H_index], x0=model.x0, P0=model.P0,
                               b=model.b)
    a = em(model, z, np.eye(3), np.eye(2), max_iter=4, tol=0.0)
    b = em(per_step, z, np.eye(3), np.eye(2), max_iter=4, tol=0.0)
    np.testing.assert_allclose(a.Q, b.Q, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(a.R, b.R, rtol=1e-12, atol=1e-14)


def test_fixed_states_keep_their_q_and_the_rest_is_the_free_block() -> None:
    model, z, _, R = small_model(np.random.default_rng(12), 300)
    Q0 = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.2], [0.0, 0.2, 1.0]])  # state 0 deterministic
    res = em(model, z, Q0, R, max_iter=1, tol=0.0, mode="q_only", q_fixed=[0])
    free = em(model, z, Q0, R, max_iter=1, tol=0.0, mode="q_only")
    assert np.all(res.Q[0, :] == 0.0) and np.all(res.Q[:, 0] == 0.0)
    np.testing.assert_allclose(res.Q[1:, 1:], free.Q[1:, 1:], rtol=1e-12)
    more = em(model, z, Q0, R, max_iter=10, tol=0.0, q_fixed=np.array([True, False, False]))
    assert np.all(more.Q[0, :] == 0.0)
    assert np.all(np.diff(more.loglik_history) >= -1e-9 * abs(more.final_loglik))
    with pytest.raises(EmError, match="cross-covariance"):
        em(model, z, np.eye(3) + 0.1, R, q_fixed=[0])


@pytest.mark.portable  # bit for bit, one build
def test_staged_updates_r_then_q_and_stops_on_tolerance() -> None:
    model, z, Q, _ = small_model(np.random.default_rng(13), 400)
    Q0 = 2.0 * Q
    res = em(model, z, Q0, np.eye(2), max_iter=400, tol=1e-3, mode="staged")
    assert res.stages == ("R", "Q") and res.converged
    assert 0 < res.stage_iterations[0] < 400 and 0 < res.stage_iterations[1] < 400
    # the R stage alone, with the same tolerance, gives the R the Q stage then keeps
    r_stage = em(model, z, Q0, np.eye(2), max_iter=400, tol=1e-3, mode="r_only")
    np.testing.assert_array_equal(res.R, r_stage.R)
    np.testing.assert_array_equal(r_stage.Q, Q0)


def test_iteration_limit_and_log_likelihood_function() -> None:
    model, z, _, _ = small_model(np.random.default_rng(14), 120)
    res = em(model, z, np.eye(3), np.eye(2), max_iter=3, tol=0.0)
    assert res.iterations == 3 and len(res.loglik_history) == 4 and not res.converged
    assert log_likelihood(model, z, res.Q, res.R) == pytest.approx(res.final_loglik, rel=1e-13)
    none = em(model, z, np.eye(3), np.eye(2), max_iter=0)
    assert none.iterations == 0 and len(none.loglik_history) == 1


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda m, z: (StateSpaceModel(A=m.A, A_index=m.A_index + 5, H=m.H, H_index=m.H_index, x0=m.x0, P0=m.P0),
                       z), "A_index"),
        (lambda m, z: (StateSpaceModel(A=m.A, A_index=m.A_index, H=m.H, x0=m.x0, P0=m.P0), z), "H: 2 matrices"),
        (lambda m, z: (m, z[:, :1]), "z: shape"),
        (lambda m, z: (m, np.where(np.arange(len(z))[:, None] == 3, np.inf, z)), "infinite value at step 3"),
        (lambda m, z: (StateSpaceModel(A=m.A, A_index=m.A_index, H=m.H, H_index=m.H_index, x0=m.x0, P0=-m.P0), z),
         "P0"),
        (lambda m, z: (StateSpaceModel(A=m.A, A_index=m.A_index, H=m.H, H_index=m.H_index, x0=m.x0, P0=m.P0,
                                       b=np.ones(2)), z), "b: shape"),
        (lambda m, z: (m, z[:1]), "at least 2"),
    ],
)
def test_bad_input_is_refused_with_a_clear_error(change, message: str) -> None:
    model, z, Q, R = small_model(np.random.default_rng(15), 50)
    m2, z2 = change(model, z)
    with pytest.raises(EmError, match=message):
        em(m2, z2, Q, R)


def test_bad_options_are_refused() -> None:
    model, z, Q, R = small_model(np.random.default_rng(16), 50)
    with pytest.raises(EmError, match="mode"):
        em(model, z, Q, R, mode="both")  # type: ignore[arg-type]
    with pytest.raises(EmError, match="R0"):
        em(model, z, Q, -R)
    with pytest.raises(EmError, match="mask: dtype"):
        em(model, z, Q, R, mask=np.ones(z.shape))


# ----------------------------------------------------------------------------------------------
# calibration file


@pytest.mark.portable  # bit for bit, one build
def test_calibration_file_round_trips(tmp_path) -> None:
    model, z, _, _ = small_model(np.random.default_rng(17), 200)
    res = em(model, z, np.eye(3), np.eye(2), max_iter=3, tol=0.0, r_structure="diagonal")
    cal = calibration_from_result(res, source_log="runs/a \"b\".tlog", date="2025-06-01T12:00:00Z",
                                  mode="joint", state_names=("a", "b", "c"), measurement_names=("p", "q"))
    assert not cal.q_diagonal and cal.r_diagonal
    path = tmp_path / "calibration.toml"
    write_calibration(path, cal)
    back = read_calibration(path)
    np.testing.assert_array_equal(back.Q, res.Q)
    np.testing.assert_array_equal(back.R, res.R)
    assert back.final_loglik == res.final_loglik and back.iterations == 3 and not back.converged
    assert back.source_log == 'runs/a "b".tlog' and back.state_names == ("a", "b", "c")
    assert "diagonal = [" in path.read_text() and "matrix = [" in path.read_text()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda s: s.replace('format = "hrc-auv-noise-calibration"', 'format = "x"'), "format"),
        (lambda s: s.replace("iterations = 3\n", ""), "meta.iterations"),
        (lambda s: s.replace("[R]\ndiagonal = [", "[R]\ndiagonal = [-5.0, "), "R"),
        (lambda s: s.replace('state_names = ["a", "b", "c"]', 'state_names = ["a"]'), "state_names"),
        (lambda s: s + "\n[[[", "not valid TOML"),
    ],
)
def test_bad_calibration_text_is_refused(edit, message: str) -> None:
    res = em(*small_model(np.random.default_rng(18), 60)[:2], np.eye(3), np.eye(2), max_iter=3, tol=0.0,
             r_structure="diagonal")
    text = format_calibration(calibration_from_result(res, source_log="x.tlog", date="2025-01-01",
                                                      state_names=("a", "b", "c")))
    parse_calibration(text)
    with pytest.raises(CalibrationError, match=message):
        parse_calibration(edit(text), source="bad.toml")


def test_missing_calibration_file_is_a_clear_error(tmp_path) -> None:
    with pytest.raises(CalibrationError, match="cannot read"):
        read_calibration(tmp_path / "nope.toml")


def test_a_decreasing_log_likelihood_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    # GIVEN an M-step that (as a bug would) moves Q away from the maximiser
    import app.nav.offline.em as em_module

    model, z, Q, R = small_model(np.random.default_rng(19), 200)
    real = em_module._m_step_q
    monkeypatch.setattr(em_module, "_m_step_q", lambda *a: 50.0 * real(*a))
    # WHEN EM runs from the true Q, THEN the drop is caught, not written as a calibration
    with pytest.raises(EmError, match="log-likelihood decreased"):
        em(model, z, Q, R, max_iter=3, tol=0.0)
