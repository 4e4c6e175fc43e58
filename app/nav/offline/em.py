"""EM calibration of the noise covariances Q and R of a linear Gaussian state-space model (the paper's EM).

Model (``t = 0 .. T-1``; the transition ``t -> t+1`` uses ``A_t``, ``b_t``)::

    x_{t+1} = A_t x_t + b_t + w_t,    w_t ~ N(0, Q)
    z_t     = H_t x_t + v_t,          v_t ~ N(0, R),     x_0 ~ N(x0, P0)

``A_t`` is ``A[A_index[t]]`` and ``H_t`` is ``H[H_index[t]]``: the VDNM is rebuilt at operating-point
changes, so a run holds a few distinct matrices, not one per step. Q and R are constant over the run
(Q is the *discrete* process noise of one step). Measurements are masked per element (``mask[t, i]``
false or ``z[t, i]`` NaN: row ``i`` missing at ``t``; GPS rows are present only at the surface). A step's
(observed row set, ``H_t``) pair takes only a few values, the *patterns*; whitening ``L_p^-1``
(``R_oo = L_p L_p^T``), the whitened ``H`` and ``log det R_oo`` are computed once per pattern and
iteration, and the filter processes the whitened rows as scalar updates (exact for any R, no matrix
inverse per step).

E-step: Kalman filter (log-likelihood in innovation form over the observed rows) and
Rauch-Tung-Striebel smoother with lag-one covariances ``P_{t+1,t|N} = P_{t+1|N} J_t^T`` (de Jong's
identity; equal to the Shumway-Stoffer recursion). The smoother never stores ``P_{t|N}``: it
accumulates the M-step sums on the fly, per distinct ``A`` and per mask pattern, so the memory is two
packed covariances per step (65 MB each at 180 000 steps and 9 states).

M-steps (Shumway and Stoffer 1982; Ghahramani and Hinton 1996)::

    Q = 1/(T-1) sum_t [ e e^T + A P_t|N A^T + P_t+1|N - P_t+1,t|N A^T - A P_t+1,t|N^T ],
        e = x_t+1|N - A x_t|N - b_t
    R: per observed row set o,  S_o = sum_t [ (z_o - H_o x_t|N)(z_o - H_o x_t|N)^T + H_o P_t|N H_o^T ]

- diagonal R: ``R_ii = sum of S_ii over the steps where row i is observed / their number`` (exact
  M-step when only observed rows belong to the complete data: observed rows only).
- full R: when every step observes all rows or none, ``R = sum S / N_obs`` (pykalman's rule). When the
  row sets are nested (INS rows always, GPS rows sometimes) the exact maximiser is in closed form
  (marginal of the always-observed rows, regression of the others on them: monotone missing data).
  Otherwise it is found by the inner EM of a Gaussian covariance with missing entries on the sums
  ``S_o`` (cheap: row sets, not steps); every inner step raises the expected log-likelihood, so the
  outer iteration still cannot lower the likelihood. Rows never observed keep their variance and get
  zero cross-covariances (they do not enter the likelihood).
- diagonal Q or R keeps the diagonal of the full update (the exact maximiser over diagonal matrices);
  a non-diagonal initial guess is reduced to its diagonal before the first E-step, so the first step
  cannot decrease the likelihood.
- ``q_fixed`` states (e.g. deterministic kinematics) keep their rows and columns of Q; their initial
  cross-covariances with the free states must be zero, which makes the block update exact.
- ``gauss_markov`` groups (first-order Gauss-Markov error states, ``x_t+1 = phi x_t + w``): their ``phi`` (a
  diagonal entry of every ``A``) and ``q`` are learnt too, in closed form from the smoother's second moments
  (``S00 = sum E[x_t^2]``, ``S10 = sum E[x_t+1 x_t]``, ``S11 = sum E[x_t+1^2]``; the smoothed means' part
  accumulated beside the covariance sums): ``phi = S10 / S00``, ``q = (S11 - 2 phi S10 + phi^2 S00) / N``, held
  to bounds on the correlation time and the stationary std (``_m_step_gm``: a generalised M-step when a bound
  binds). ``q_tied`` groups share one variance (the mean of their updates, the exact maximiser).

Modes: ``joint`` (Q and R from the same E-step, as pykalman), ``staged`` (R with Q fixed, then Q with R
fixed: the paper's second step; ``max_iter`` per stage), ``r_only``, ``q_only``. The initial state
``x0``, ``P0``, ``A``, ``b`` and ``H`` are known and not estimated. The log-likelihood is non-decreasing
by construction; a decrease beyond rounding raises ``EmError`` instead of writing a bad calibration.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

Structure = Literal["full", "diagonal"]
Mode = Literal["joint", "staged", "r_only", "q_only"]

_LOG_2PI = math.log(2.0 * math.pi)
# a decrease smaller than this (relative to |log-likelihood|) is rounding, not a bug
_DECREASE_RTOL = 1e-9
_INNER_R_ITER = 2000
_INNER_R_TOL = 1e-13
_MAX_MEAS = 30  # a step's observed row set is packed into one integer with its H index


class EmError(ValueError):
    """Refused input (named field, value, what was expected) or a numerical breakdown of the EM."""


# ----------------------------------------------------------------------------------------------
# inputs


@dataclass(frozen=True)
class StateSpaceModel:
    """The known part of the model: transition matrices, offsets, measurement matrix, initial state.

    ``A``: ``(n, n)`` for a constant transition, or a stack ``(K, n, n)`` with ``A_index`` ``(T-1,)``
    choosing the matrix of each transition (a stack of ``T-1`` matrices without ``A_index`` is taken
    step by step; it costs memory). ``b``: ``None``, ``(n,)`` constant or ``(T-1, n)`` per transition.
    ``H``: ``(m, n)``, or a stack ``(K_H, m, n)`` with ``H_index`` ``(T,)`` choosing the matrix of each
    step (the VDNM's ``u_ins`` row depends on the operating point).
    """

    A: NDArray[np.float64]
    H: NDArray[np.float64]
    x0: NDArray[np.float64]
    P0: NDArray[np.float64]
    b: NDArray[np.float64] | None = None
    A_index: NDArray[np.int64] | None = None
    H_index: NDArray[np.int64] | None = None

    @property
    def n_states(self) -> int:
        return int(np.shape(self.H)[-1])

    @property
    def n_meas(self) -> int:
        return int(np.shape(self.H)[-2])


@dataclass(frozen=True)
class EmProgress:
    """What the callback gets after every log-likelihood evaluation (a progress bar's input)."""

    stage: str  # "QR", "R" or "Q": what the M-steps of this stage update
    iteration: int  # M-steps applied so far, all stages
    stage_iteration: int  # M-steps applied so far in this stage
    max_iterations: int  # per stage
    loglik: float  # of the current Q, R
    gain: float  # loglik minus the previous one (inf at the first evaluation)


@dataclass(frozen=True)
class GaussMarkov:
    """States that are first-order Gauss-Markov processes whose parameters EM learns: ``x_t+1 = phi x_t + w``,
    ``var w = q``, one ``phi`` and one ``q`` for the whole group (the GPS error north and east share them, as the
    filter's model does). ``phi`` is the diagonal entry of these states in every ``A`` (their rows must have no
    other entry and no offset ``b``), ``q`` their diagonal entry of ``Q`` (no cross-covariances).

    Bounds, as the parameters are declared: the correlation time ``tau = -dt / ln(phi)`` in ``time_s_bounds``
    and the stationary std ``sqrt(q / (1 - phi^2))`` in ``std_bounds`` (the state's unit)."""

    name: str
    states: tuple[int, ...]
    dt_s: float
    time_s_bounds: tuple[float, float]
    std_bounds: tuple[float, float]
    learn_time: bool = True  # False: phi (the correlation time) is held where A has it and only q is learnt

    def phi_bounds(self) -> tuple[float, float]:
        lo, hi = self.time_s_bounds
        return math.exp(-self.dt_s / lo), math.exp(-self.dt_s / hi)


@dataclass(frozen=True)
class GaussMarkovEstimate:
    """A Gauss-Markov group's parameters after EM; ``bound``: which bound binds ('' when none)."""

    name: str
    phi: float
    q: float
    dt_s: float
    bound: str = ""

    @property
    def time_s(self) -> float:
        return -self.dt_s / math.log(self.phi) if 0.0 < self.phi < 1.0 else math.inf

    @property
    def std(self) -> float:
        return math.sqrt(self.q / (1.0 - self.phi * self.phi)) if self.phi < 1.0 else math.inf


@dataclass(frozen=True)
class EmResult:
    """Calibrated covariances and the record of how they were reached."""

    Q: NDArray[np.float64]
    R: NDArray[np.float64]
    loglik_history: tuple[float, ...]  # log-likelihood of the initial guess, then after each M-step
    iterations: int  # M-steps applied, all stages
    converged: bool  # every stage stopped on the tolerance, not on the iteration limit
    stage_iterations: tuple[int, ...]  # M-steps per stage, in the order of ``stages``
    stages: tuple[str, ...]
    n_steps: int
    n_observed: NDArray[np.int64] = field(repr=False)  # per measurement row: steps where observed
    gauss_markov: tuple[GaussMarkovEstimate, ...] = ()  # learnt error-state parameters (``em(gauss_markov=)``)

    @property
    def final_loglik(self) -> float:
        return self.loglik_history[-1]


@dataclass(frozen=True)
class SmootherOutput:
    """Everything the E-step computes, stored (for tests and diagnostics at moderate ``T``)."""

    x_pred: NDArray[np.float64]  # (T, n) x_t|t-1 (x_0|-1 = x0)
    P_pred: NDArray[np.float64]  # (T, n, n)
    x_filt: NDArray[np.float64]  # (T, n) x_t|t
    P_filt: NDArray[np.float64]  # (T, n, n)
    x_smooth: NDArray[np.float64]  # (T, n) x_t|T-1
    P_smooth: NDArray[np.float64]  # (T, n, n)
    P_lag1: NDArray[np.float64]  # (T, n, n): P_lag1[t] = Cov(x_t, x_t-1 | all), P_lag1[0] = 0 (pykalman)
    loglik: float


# ----------------------------------------------------------------------------------------------
# compiled kernels (packed symmetric storage: upper triangle row by row, n(n+1)/2 numbers)


class _Trans(NamedTuple):
    """The transitions: ``A_stack[A_index[t]]`` and the offsets ``b`` (per step when ``b_step``)."""

    A_stack: np.ndarray
    A_index: np.ndarray
    b: np.ndarray
    b_step: bool


class _Pats(NamedTuple):
    """Per step its pattern (``pat_index``); per pattern its row count, rows and H (``_Problem``)."""

    pat_index: np.ndarray
    m_pat: np.ndarray
    idx_pat: np.ndarray
    h_pat: np.ndarray


class _Whitened(NamedTuple):
    """Per pattern: ``W = L^-1``, ``W H_o`` and ``log det R_oo`` (``_whitening``)."""

    W: np.ndarray
    Hw: np.ndarray
    logdet: np.ndarray


class _Track(NamedTuple):
    """The filter's predicted and filtered means and packed covariances, per step."""

    xp: np.ndarray
    Pp: np.ndarray
    xf: np.ndarray
    Pf: np.ndarray


class _Sums(NamedTuple):
    """The M-step sums the smoother accumulates (``_Stats``; ``Srr``, ``SPpat`` per pattern; ``Sm0``, ``Sm10``,
    ``Sm1`` the smoothed means' own second moments per state, which the Gauss-Markov M-step needs)."""

    SP0: np.ndarray
    SL: np.ndarray
    SP1: np.ndarray
    See: np.ndarray
    Srr: np.ndarray
    SPpat: np.ndarray
    Sm0: np.ndarray
    Sm10: np.ndarray
    Sm1: np.ndarray


class _Stored(NamedTuple):
    """The smoothed means, packed covariances and lag-one covariances, when stored."""

    xs: np.ndarray
    Ps: np.ndarray
    Plag: np.ndarray


@numba.njit(cache=True, fastmath=True)
def _unpack(pk: np.ndarray, out: np.ndarray) -> None:
    n = out.shape[0]
    k = 0
    for i in range(n):
        for j in range(i, n):
            out[i, j] = pk[k]
            out[j, i] = pk[k]
            k += 1


@numba.njit(cache=True, fastmath=True)
def _pack(m: np.ndarray, pk: np.ndarray) -> None:
    n = m.shape[0]
    k = 0
    for i in range(n):
        for j in range(i, n):
            pk[k] = m[i, j]
            k += 1


@numba.njit(cache=True, fastmath=True, inline="always")
def _em_predict(A, b, bi, Q, x, xn, P, AP):  # pragma: no cover - compiled
    """``x <- A x + b``, ``P <- Q + A P A^T`` (one triangle, mirrored)."""
    n = x.shape[0]
    for i in range(n):
        s = b[bi, i]
        for j in range(n):
            s += A[i, j] * x[j]
        xn[i] = s
    for i in range(n):
        x[i] = xn[i]
    # loops in axpy order (innermost over contiguous j): they vectorise
    for i in range(n):
        for j in range(n):
            AP[i, j] = 0.0
        for k in range(n):
            aik = A[i, k]
            for j in range(n):
                AP[i, j] += aik * P[k, j]
    for i in range(n):
        for j in range(i, n):
            s = Q[i, j]
            for k in range(n):
                s += AP[i, k] * A[j, k]
            P[i, j] = s
            P[j, i] = s


@numba.njit(cache=True, fastmath=True, inline="always")
def _em_update(ll, t, p, pats, wh, zf, x, P, ph, zw):  # pragma: no cover - compiled
    """The whitened rows of step ``t`` (pattern ``p``) as scalar updates; returns ``ll`` with their
    log-likelihood added."""
    n = x.shape[0]
    mp = pats.m_pat[p]
    for i in range(mp):
        s = 0.0
        for j in range(i + 1):
            s += wh.W[p, i, j] * zf[t, pats.idx_pat[p, j]]
        zw[i] = s
    for r in range(mp):
        h = wh.Hw[p, r]
        nu = zw[r]
        for j in range(n):
            nu -= h[j] * x[j]
        s = 1.0
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += P[i, j] * h[j]
            ph[i] = acc
            s += h[i] * acc
        inv = 1.0 / s
        g = nu * inv
        for i in range(n):
            x[i] += ph[i] * g
        for i in range(n):
            ci = ph[i] * inv
            for j in range(i, n):
                v = P[i, j] - ci * ph[j]
                P[i, j] = v
                P[j, i] = v
        ll -= 0.5 * (_LOG_2PI + math.log(s) + nu * g)
    return ll - 0.5 * wh.logdet[p]


@numba.njit(cache=True, fastmath=True)
def _filter_kernel(tr, pats, wh, Q, x0, P0, zf, trk):  # pragma: no cover - compiled
    """Kalman filter over all steps; stores predicted/filtered means and packed covariances."""
    T = zf.shape[0]
    n = x0.shape[0]
    x = np.empty(n)
    xn = np.empty(n)
    P = np.empty((n, n))
    AP = np.empty((n, n))
    ph = np.empty(n)
    zw = np.empty(zf.shape[1])
    ll = 0.0
    for t in range(T):
        if t == 0:
            for i in range(n):
                x[i] = x0[i]
                for j in range(n):
                    P[i, j] = P0[i, j]
        else:
            _em_predict(tr.A_stack[tr.A_index[t - 1]], tr.b, t - 1 if tr.b_step else 0, Q, x, xn, P, AP)
        for i in range(n):
            trk.xp[t, i] = x[i]
        _pack(P, trk.Pp[t])
        p = pats.pat_index[t]
        if pats.m_pat[p] > 0:
            ll = _em_update(ll, t, p, pats, wh, zf, x, P, ph, zw)
        for i in range(n):
            trk.xf[t, i] = x[i]
        _pack(P, trk.Pf[t])
    return ll


@numba.njit(cache=True, fastmath=True, inline="always")
def _smoother_gain(A, Pt, L, G, X):  # pragma: no cover - compiled
    """``G = A P_t|t`` and ``X = P_t+1|t^-1 G = J_t^T`` (the Cholesky of ``P_t+1|t``, given in ``L``, in place);
    False when ``P_t+1|t`` is not positive definite."""
    n = Pt.shape[0]
    for i in range(n):
        for j in range(n):
            G[i, j] = 0.0
        for k in range(n):
            aik = A[i, k]
            for j in range(n):
                G[i, j] += aik * Pt[k, j]
        for j in range(n):
            X[i, j] = G[i, j]
    for j in range(n):
        s = L[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        ljj = math.sqrt(s)
        L[j, j] = ljj
        for i in range(j + 1, n):
            s = L[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / ljj
    for i in range(n):
        linv = 1.0 / L[i, i]
        for k in range(i):
            lik = L[i, k]
            for c in range(n):
                X[i, c] -= lik * X[k, c]
        for c in range(n):
            X[i, c] *= linv
    for i in range(n - 1, -1, -1):
        linv = 1.0 / L[i, i]
        for k in range(i + 1, n):
            lki = L[k, i]
            for c in range(n):
                X[i, c] -= lki * X[k, c]
        for c in range(n):
            X[i, c] *= linv
    return True


@numba.njit(cache=True, fastmath=True, inline="always")
def _smoothed(t, trk, X, Pt, xs_next, Ps_next, xs, Ps, d, DX, L):  # pragma: no cover - compiled
    """``x_t|N = x_t|t + J (x_t+1|N - x_t+1|t)`` and ``P_t|N = P_t|t + J D J^T``, ``D = P_t+1|N - P_t+1|t``;
    leaves ``D J^T`` in ``L``."""
    n = Pt.shape[0]
    for i in range(n):
        d[i] = xs_next[i] - trk.xp[t + 1, i]
    for i in range(n):
        s = trk.xf[t, i]
        for j in range(n):
            s += X[j, i] * d[j]
        xs[i] = s
    _unpack(trk.Pp[t + 1], DX)
    for i in range(n):
        for j in range(n):
            DX[i, j] = Ps_next[i, j] - DX[i, j]
    for i in range(n):
        for j in range(n):
            L[i, j] = 0.0
        for k in range(n):
            dik = DX[i, k]
            for j in range(n):
                L[i, j] += dik * X[k, j]  # D J^T; L is free again
    for i in range(n):
        for j in range(n):
            Ps[i, j] = Pt[i, j]
    for k in range(n):
        for i in range(n):
            xki = X[k, i]
            for j in range(n):
                Ps[i, j] += xki * L[k, j]
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (Ps[i, j] + Ps[j, i])
            Ps[i, j] = v
            Ps[j, i] = v


@numba.njit(cache=True, fastmath=True, inline="always")
def _accumulate_q(t, tr, sums, store, out, L, G, xs_next, Ps_next, xs, Ps, e):  # pragma: no cover - compiled
    """The Q sums of transition ``t``: lag one ``P_t+1|N J^T = D J^T + A P_t|t``, ``P_t|N``, ``P_t+1|N``, e e^T."""
    n = xs.shape[0]
    k_a = tr.A_index[t]
    A = tr.A_stack[k_a]
    sl = sums.SL[k_a]
    for i in range(n):
        for j in range(n):
            s = L[i, j] + G[i, j]
            sl[i, j] += s
            if store:
                out.Plag[t + 1, i, j] = s
    sp0 = sums.SP0[k_a]
    bi = t if tr.b_step else 0
    for i in range(n):
        s = xs_next[i] - tr.b[bi, i]
        for j in range(n):
            s -= A[i, j] * xs[j]
        e[i] = s
    for i in range(n):
        for j in range(n):
            sp0[i, j] += Ps[i, j]
            sums.SP1[i, j] += Ps_next[i, j]
            sums.See[i, j] += e[i] * e[j]
        sums.Sm0[i] += xs[i] * xs[i]
        sums.Sm10[i] += xs_next[i] * xs[i]
        sums.Sm1[i] += xs_next[i] * xs_next[i]


@numba.njit(cache=True, fastmath=True)
def _smoother_kernel(tr, H_stack, pats, zf, trk, sums, store, out):  # pragma: no cover - compiled
    """RTS smoother with lag-one covariances; accumulates the M-step sums. Returns 0, or 1+t when the
    predicted covariance at t+1 is not positive definite (the caller names the step)."""
    T = zf.shape[0]
    n = trk.xf.shape[1]
    xs_next = np.empty(n)
    xs = np.empty(n)
    Ps_next = np.empty((n, n))
    Ps = np.empty((n, n))
    Pt = np.empty((n, n))
    L = np.empty((n, n))
    X = np.empty((n, n))
    G = np.empty((n, n))
    DX = np.empty((n, n))
    d = np.empty(n)
    e = np.empty(n)
    r = np.empty(H_stack.shape[1])
    for i in range(n):
        xs_next[i] = trk.xf[T - 1, i]
    _unpack(trk.Pf[T - 1], Ps_next)
    _accumulate_r(T - 1, xs_next, Ps_next, H_stack, pats, zf, sums, r)
    if store:
        for i in range(n):
            out.xs[T - 1, i] = xs_next[i]
        _pack(Ps_next, out.Ps[T - 1])
    for t in range(T - 2, -1, -1):
        _unpack(trk.Pf[t], Pt)
        _unpack(trk.Pp[t + 1], L)
        if not _smoother_gain(tr.A_stack[tr.A_index[t]], Pt, L, G, X):
            return t + 1
        _smoothed(t, trk, X, Pt, xs_next, Ps_next, xs, Ps, d, DX, L)
        _accumulate_q(t, tr, sums, store, out, L, G, xs_next, Ps_next, xs, Ps, e)
        _accumulate_r(t, xs, Ps, H_stack, pats, zf, sums, r)
        if store:
            for i in range(n):
                out.xs[t, i] = xs[i]
            _pack(Ps, out.Ps[t])
        for i in range(n):
            xs_next[i] = xs[i]
            for j in range(n):
                Ps_next[i, j] = Ps[i, j]
    return 0


@numba.njit(cache=True, fastmath=True)
def _accumulate_r(t, xs, Ps, H_stack, pats, zf, sums, r):  # pragma: no cover - compiled
    p = pats.pat_index[t]
    mp = pats.m_pat[p]
    if mp == 0:
        return
    n = xs.shape[0]
    H = H_stack[pats.h_pat[p]]
    for i in range(mp):
        row = pats.idx_pat[p, i]
        s = zf[t, row]
        for j in range(n):
            s -= H[row, j] * xs[j]
        r[i] = s
    srr = sums.Srr[p]
    for i in range(mp):
        for j in range(mp):
            srr[i, j] += r[i] * r[j]
    sp = sums.SPpat[p]
    for i in range(n):
        for j in range(n):
            sp[i, j] += Ps[i, j]


# ----------------------------------------------------------------------------------------------
# preparation (validation with clear errors, mask patterns)


@dataclass
class _Problem:
    A_stack: np.ndarray
    A_index: np.ndarray
    b: np.ndarray
    b_step: bool
    H_stack: np.ndarray  # (K_H, m, n)
    x0: np.ndarray
    P0: np.ndarray
    zf: np.ndarray  # z with missing entries set to 0
    obs: np.ndarray  # (T, m) bool
    # a "pattern" is one (observed row set, H matrix) pair: everything per step is looked up by it
    pat_index: np.ndarray  # (T,) int64
    pat_count: np.ndarray  # (n_pat,) int64
    m_pat: np.ndarray  # (n_pat,) int64
    idx_pat: np.ndarray  # (n_pat, m) int64, observed rows first
    h_pat: np.ndarray  # (n_pat,) int64 index into H_stack
    T: int
    n: int
    m: int


def _as_matrix(name: str, value: ArrayLike, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.shape != shape:
        raise EmError(f"{name}: shape {a.shape}, expected {shape}")
    if not np.all(np.isfinite(a)):
        raise EmError(f"{name}: contains non-finite values")
    return np.ascontiguousarray(a)


def _check_covariance(name: str, c: np.ndarray, definite: bool) -> None:
    if not np.allclose(c, c.T, rtol=1e-10, atol=1e-12 * max(1.0, float(np.max(np.abs(c))))):
        raise EmError(f"{name}: not symmetric")
    w = np.linalg.eigvalsh(0.5 * (c + c.T))
    scale = max(float(np.max(np.abs(w))), 1e-300)
    if definite and w[0] <= 0.0:
        raise EmError(f"{name}: not positive definite (smallest eigenvalue {w[0]:.3g})")
    if w[0] < -1e-12 * scale:
        raise EmError(f"{name}: not positive semi-definite (smallest eigenvalue {w[0]:.3g})")


def _prepare(model: StateSpaceModel, z: ArrayLike, mask: ArrayLike | None) -> _Problem:
    H = np.asarray(model.H, dtype=np.float64)
    if H.ndim not in (2, 3) or min(H.shape) < 1:
        raise EmError(f"H: shape {H.shape}, expected (n_meas, n_states) or (K_H, n_meas, n_states)")
    m, n = H.shape[-2:]
    if m > _MAX_MEAS:
        raise EmError(f"H: {m} measurement rows, at most {_MAX_MEAS} are supported")
    za = np.asarray(z, dtype=np.float64)
    if za.ndim != 2 or za.shape[1] != m:
        raise EmError(f"z: shape {za.shape}, expected (T, {m}) to match H")
    T = za.shape[0]
    if T < 2:
        raise EmError(f"z: {T} time steps, at least 2 are needed to estimate Q")
    if H.ndim == 2:
        H_stack = _as_matrix("H", H, (m, n))[None, :, :]
        if model.H_index is not None:
            raise EmError("H_index: given for a single H; pass H as a stack (K_H, m, n)")
        H_index = np.zeros(T, dtype=np.int64)
    else:
        H_stack = _as_matrix("H", H, H.shape)
        if model.H_index is None:
            if H.shape[0] != T:
                raise EmError(f"H: {H.shape[0]} matrices without H_index, expected T = {T} or an H_index")
            H_index = np.arange(T, dtype=np.int64)
        else:
            hi = np.asarray(model.H_index)
            if hi.shape != (T,) or not np.issubdtype(hi.dtype, np.integer):
                raise EmError(f"H_index: shape {hi.shape} dtype {hi.dtype}, expected ({T},) integers")
            if hi.min() < 0 or hi.max() >= H.shape[0]:
                raise EmError(f"H_index: values in [{hi.min()}, {hi.max()}], expected [0, {H.shape[0] - 1}]")
            H_index = hi.astype(np.int64)
    if np.any(np.isinf(za)):
        t_bad = int(np.argwhere(np.isinf(za))[0, 0])
        raise EmError(f"z: infinite value at step {t_bad} (use NaN or the mask for a missing measurement)")
    obs = np.isfinite(za)
    if mask is not None:
        mk = np.asarray(mask)
        if mk.shape != za.shape:
            raise EmError(f"mask: shape {mk.shape}, expected {za.shape} like z")
        if mk.dtype != np.bool_:
            raise EmError(f"mask: dtype {mk.dtype}, expected bool (True = observed)")
        obs &= mk
    zf = np.ascontiguousarray(np.where(obs, za, 0.0))

    A = np.asarray(model.A, dtype=np.float64)
    if A.ndim == 2:
        A_stack = _as_matrix("A", A, (n, n))[None, :, :]
        if model.A_index is not None:
            raise EmError("A_index: given for a single A; pass A as a stack (K, n, n)")
        A_index = np.zeros(T - 1, dtype=np.int64)
    elif A.ndim == 3:
        A_stack = _as_matrix("A", A, (A.shape[0], n, n))
        if model.A_index is None:
            if A.shape[0] != T - 1:
                raise EmError(f"A: {A.shape[0]} matrices without A_index, expected T-1 = {T - 1} or an A_index")
            A_index = np.arange(T - 1, dtype=np.int64)
        else:
            ai = np.asarray(model.A_index)
            if ai.shape != (T - 1,) or not np.issubdtype(ai.dtype, np.integer):
                raise EmError(f"A_index: shape {ai.shape} dtype {ai.dtype}, expected ({T - 1},) integers")
            if ai.size and (ai.min() < 0 or ai.max() >= A.shape[0]):
                raise EmError(f"A_index: values in [{ai.min()}, {ai.max()}], expected [0, {A.shape[0] - 1}]")
            A_index = np.ascontiguousarray(ai, dtype=np.int64)
    else:
        raise EmError(f"A: shape {A.shape}, expected ({n}, {n}) or (K, {n}, {n})")

    if model.b is None:
        b = np.zeros((1, n))
        b_step = False
    else:
        ba = np.asarray(model.b, dtype=np.float64)
        if ba.shape == (n,):
            b, b_step = ba[None, :].copy(), False
        elif ba.shape == (T - 1, n):
            b, b_step = ba, True
        else:
            raise EmError(f"b: shape {ba.shape}, expected ({n},) or ({T - 1}, {n})")
        if not np.all(np.isfinite(b)):
            raise EmError("b: contains non-finite values")
        b = np.ascontiguousarray(b)

    x0 = _as_matrix("x0", model.x0, (n,))
    P0 = _as_matrix("P0", model.P0, (n, n))
    _check_covariance("P0", P0, definite=False)

    # patterns: (observed row set, H matrix) pairs, encoded as one integer per step
    codes = obs.astype(np.int64) @ (np.int64(1) << np.arange(m, dtype=np.int64))
    key = H_index * (np.int64(1) << np.int64(m)) + codes
    uniq, pat_index, pat_count = np.unique(key, return_inverse=True, return_counts=True)
    observed = ((uniq[:, None] >> np.arange(m)) & 1).astype(bool)
    h_pat = (uniq >> np.int64(m)).astype(np.int64)
    n_pat = len(uniq)
    m_pat = observed.sum(axis=1).astype(np.int64)
    idx_pat = np.zeros((n_pat, m), dtype=np.int64)
    for p in range(n_pat):
        rows = np.flatnonzero(observed[p])
        idx_pat[p, : len(rows)] = rows
    return _Problem(A_stack=A_stack, A_index=A_index, b=b, b_step=b_step, H_stack=H_stack, x0=x0, P0=P0, zf=zf,
                    obs=obs, pat_index=np.ascontiguousarray(pat_index.ravel(), dtype=np.int64),
                    pat_count=pat_count.astype(np.int64), m_pat=m_pat, idx_pat=idx_pat, h_pat=h_pat, T=T, n=n,
                    m=m)


def _whitening(pb: _Problem, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per pattern: W = L^-1 (R_oo = L L^T), W H_o, log det R_oo."""
    n_pat = len(pb.m_pat)
    W = np.zeros((n_pat, pb.m, pb.m))
    Hw = np.zeros((n_pat, pb.m, pb.n))
    logdet = np.zeros(n_pat)
    for p in range(n_pat):
        mp = int(pb.m_pat[p])
        if mp == 0:
            continue
        rows = pb.idx_pat[p, :mp]
        try:
            Lc = np.linalg.cholesky(R[np.ix_(rows, rows)])
        except np.linalg.LinAlgError:
            raise EmError(f"R: the block of the observed rows {rows.tolist()} is not positive definite") from None
        Wp = np.linalg.solve(Lc, np.eye(mp))
        W[p, :mp, :mp] = np.tril(Wp)
        Hw[p, :mp, :] = Wp @ pb.H_stack[pb.h_pat[p]][rows, :]
        logdet[p] = 2.0 * float(np.sum(np.log(np.diag(Lc))))
    return W, Hw, logdet


# ----------------------------------------------------------------------------------------------
# E-step


@dataclass
class _Workspace:
    xp: np.ndarray
    Pp: np.ndarray
    xf: np.ndarray
    Pf: np.ndarray


def _workspace(pb: _Problem) -> _Workspace:
    npk = pb.n * (pb.n + 1) // 2
    return _Workspace(xp=np.empty((pb.T, pb.n)), Pp=np.empty((pb.T, npk)), xf=np.empty((pb.T, pb.n)),
                      Pf=np.empty((pb.T, npk)))


def _trans(pb: _Problem) -> _Trans:
    return _Trans(pb.A_stack, pb.A_index, pb.b, bool(pb.b_step))


def _pats(pb: _Problem) -> _Pats:
    return _Pats(pb.pat_index, pb.m_pat, pb.idx_pat, pb.h_pat)


def _run_filter(pb: _Problem, ws: _Workspace, Q: np.ndarray, R: np.ndarray) -> float:
    W, Hw, logdet = _whitening(pb, R)
    ll = _filter_kernel(_trans(pb), _pats(pb), _Whitened(W, Hw, logdet), np.ascontiguousarray(Q), pb.x0, pb.P0,
                        pb.zf, _Track(ws.xp, ws.Pp, ws.xf, ws.Pf))
    if not math.isfinite(ll):
        raise EmError("log-likelihood is not finite: the filter broke down (check Q, R, P0 and the data scale)")
    return float(ll)


@dataclass
class _Stats:
    SP0: np.ndarray  # (K, n, n) sum of P_t|N over transitions using A_k
    SL: np.ndarray  # (K, n, n) sum of P_t+1,t|N over transitions using A_k
    SP1: np.ndarray  # (n, n) sum of P_t+1|N, t = 0..T-2
    See: np.ndarray  # (n, n) sum of e e^T
    S_pat: list[np.ndarray]  # per pattern: (m_p, m_p) sum of residual outer products + H P H^T
    M0: np.ndarray  # (n,) sum of E[x_t,i^2 | all], t = 0..T-2
    M10: np.ndarray  # (n,) sum of E[x_t+1,i x_t,i | all]
    M1: np.ndarray  # (n,) sum of E[x_t+1,i^2 | all]


def _run_smoother(pb: _Problem, ws: _Workspace, store: bool = False
                  ) -> tuple[_Stats, tuple[np.ndarray, np.ndarray, np.ndarray] | None]:
    K = pb.A_stack.shape[0]
    n, m = pb.n, pb.m
    n_pat = len(pb.m_pat)
    SP0 = np.zeros((K, n, n))
    SL = np.zeros((K, n, n))
    SP1 = np.zeros((n, n))
    See = np.zeros((n, n))
    Srr = np.zeros((n_pat, m, m))
    SPpat = np.zeros((n_pat, n, n))
    Sm0, Sm10, Sm1 = np.zeros(n), np.zeros(n), np.zeros(n)
    if store:
        xs_out = np.empty((pb.T, n))
        Ps_out = np.empty((pb.T, n * (n + 1) // 2))
        Plag_out = np.zeros((pb.T, n, n))
    else:
        xs_out = np.empty((1, n))
        Ps_out = np.empty((1, n * (n + 1) // 2))
        Plag_out = np.empty((1, n, n))
    bad = _smoother_kernel(_trans(pb), pb.H_stack, _pats(pb), pb.zf, _Track(ws.xp, ws.Pp, ws.xf, ws.Pf),
                           _Sums(SP0, SL, SP1, See, Srr, SPpat, Sm0, Sm10, Sm1), store,
                           _Stored(xs_out, Ps_out, Plag_out))
    if bad:
        raise EmError(f"predicted covariance P_t|t-1 at step {bad} is not positive definite: "
                      "the smoother cannot invert it (Q too small for an unobserved state, or P0 singular)")
    S_pat = []
    for p in range(n_pat):
        mp = int(pb.m_pat[p])
        rows = pb.idx_pat[p, :mp]
        Ho = pb.H_stack[pb.h_pat[p]][rows, :]
        S_pat.append(Srr[p, :mp, :mp] + Ho @ SPpat[p] @ Ho.T)
    stats = _Stats(SP0=SP0, SL=SL, SP1=SP1, See=See, S_pat=S_pat,
                   M0=Sm0 + np.einsum("kii->i", SP0), M10=Sm10 + np.einsum("kii->i", SL), M1=Sm1 + np.diag(SP1))
    return stats, ((xs_out, Ps_out, Plag_out) if store else None)


# ----------------------------------------------------------------------------------------------
# M-steps


def _m_step_q(pb: _Problem, st: _Stats, Q_old: np.ndarray, structure: Structure, fixed: np.ndarray
              ) -> np.ndarray:
    S = st.See + st.SP1
    for k in range(pb.A_stack.shape[0]):
        A = pb.A_stack[k]
        AL = A @ st.SL[k].T
        S += A @ st.SP0[k] @ A.T - AL - AL.T
    Qn = S / (pb.T - 1)
    Qn = 0.5 * (Qn + Qn.T)
    if structure == "diagonal":
        Qn = np.diag(np.diag(Qn))
    if np.any(fixed):
        free = ~fixed
        out = Q_old.copy()
        out[np.ix_(free, free)] = Qn[np.ix_(free, free)]
        Qn = out
    return Qn


_GM_GRID = 97  # profile points over the allowed range of log tau, when a bound binds


def _gm_ell(phi: float, q: float, n: float, s00: float, s10: float, s11: float) -> float:
    """A Gauss-Markov group's term of EM's expected complete-data log-likelihood (constants dropped)."""
    c = max(s11 - 2.0 * phi * s10 + phi * phi * s00, 0.0)
    return -0.5 * n * math.log(q) - 0.5 * c / q


def _m_step_gm(pb: _Problem, st: _Stats, g: GaussMarkov, phi_old: float, q_old: float
               ) -> tuple[float, float, str]:
    """The M-step of one Gauss-Markov group: the AR(1) maximiser ``phi = sum E[x_t+1 x_t] / sum E[x_t^2]``,
    ``q = mean E[(x_t+1 - phi x_t)^2]`` (the expected complete-data log-likelihood's terms of these states are
    ``-N/2 log q - c(phi) / 2q``, ``c`` the quadratic of the sums), within the bounds.

    For fixed ``q`` the term is a concave quadratic in ``phi`` and for fixed ``phi`` unimodal in ``q``; when
    either bound binds the maximiser is searched on the profile over the allowed ``log tau`` (``_GM_GRID``
    points and the clamped closed form), and the old parameters are kept if they are better (a generalised
    M-step: the likelihood still cannot fall). Returns (phi, q, the bound that binds or '')."""
    idx = list(g.states)
    n = float(len(idx) * (pb.T - 1))
    s00, s10, s11 = (float(np.sum(a[idx])) for a in (st.M0, st.M10, st.M1))
    plo, phi_hi = g.phi_bounds()
    vlo, vhi = g.std_bounds[0] ** 2, g.std_bounds[1] ** 2

    def best_q(phi: float) -> tuple[float, bool]:
        c = max(s11 - 2.0 * phi * s10 + phi * phi * s00, 0.0)
        w = 1.0 - phi * phi
        q = c / n
        qc = min(max(q, vlo * w), vhi * w)
        return max(qc, 1e-300), qc != q

    free = s10 / s00 if s00 > 0.0 and g.learn_time else phi_old
    phi = min(max(free, plo), phi_hi)
    q, q_bound = best_q(phi)
    cands = [(phi, q)]
    if g.learn_time and (phi != free or q_bound):
        tlo, thi = g.time_s_bounds
        for tau in np.exp(np.linspace(math.log(tlo), math.log(thi), _GM_GRID)):
            ph = math.exp(-g.dt_s / float(tau))
            cands.append((ph, best_q(ph)[0]))
    cands.append((phi_old, q_old))
    phi, q = max(cands, key=lambda c: _gm_ell(c[0], c[1], n, s00, s10, s11))
    bound = []
    w = 1.0 - phi * phi
    if g.learn_time and (math.isclose(phi, plo, rel_tol=1e-12) or math.isclose(phi, phi_hi, rel_tol=1e-12)):
        bound.append(f"time at its {'lower' if math.isclose(phi, plo, rel_tol=1e-12) else 'upper'} bound "
                     f"{g.time_s_bounds[0 if math.isclose(phi, plo, rel_tol=1e-12) else 1]:g} s")
    if math.isclose(q, vlo * w, rel_tol=1e-9) or math.isclose(q, vhi * w, rel_tol=1e-9):
        lower = math.isclose(q, vlo * w, rel_tol=1e-9)
        bound.append(f"std at its {'lower' if lower else 'upper'} bound {g.std_bounds[0 if lower else 1]:g}")
    return phi, q, "; ".join(bound)


def _check_gauss_markov(pb: _Problem, groups: Sequence[GaussMarkov], fixed: np.ndarray
                        ) -> list[tuple[float, float]]:
    """Refuse groups the closed form does not apply to; their phi at the start (the diagonal entry of the first A;
    q is set from the initial Q by the caller)."""
    seen: set[int] = set()
    out = []
    for g in groups:
        if not g.states or any(not 0 <= i < pb.n for i in g.states):
            raise EmError(f"gauss_markov {g.name}: states {g.states}, expected indices in [0, {pb.n - 1}]")
        if seen & set(g.states) or np.any(fixed[list(g.states)]):
            raise EmError(f"gauss_markov {g.name}: a state in two groups or in q_fixed")
        seen |= set(g.states)
        lo, hi = g.time_s_bounds
        if not (0.0 < lo <= hi and g.dt_s > 0.0 and 0.0 <= g.std_bounds[0] <= g.std_bounds[1]
                and g.std_bounds[1] > 0.0):
            raise EmError(f"gauss_markov {g.name}: bounds time {g.time_s_bounds} s, std {g.std_bounds}: "
                          "expected 0 < lo <= hi")
        phi0 = float(pb.A_stack[0, g.states[0], g.states[0]])
        for i in g.states:
            rows = pb.A_stack[:, i, :].copy()
            rows[:, i] = 0.0
            if np.any(rows != 0.0) or np.any(pb.A_stack[:, i, i] != phi0) or np.any(pb.b[:, i] != 0.0):
                raise EmError(f"gauss_markov {g.name}: state {i}'s rows of A must be phi on the diagonal only, the "
                              "same in every A, and its offset b zero")
        out.append((phi0, 0.0))
    return out


def _apply_ties(Qn: np.ndarray, ties: Sequence[Sequence[int]]) -> np.ndarray:
    """States whose process-noise variances are one parameter (the filter's current across beta_c takes the
    current speed's): the exact maximiser of a diagonal Q under the tie is the mean of their updates."""
    for grp in ties:
        idx = list(grp)
        Qn[idx, idx] = float(np.mean(np.diag(Qn)[idx]))
    return Qn


def _row_sets(pb: _Problem, st: _Stats) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """(observed rows, S summed over the steps observing exactly those rows, number of steps)."""
    merged: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray, int]] = {}
    for p in range(len(pb.m_pat)):
        mp = int(pb.m_pat[p])
        if mp == 0:
            continue
        rows = pb.idx_pat[p, :mp]
        k = tuple(int(r) for r in rows)
        if k in merged:
            _, S, c = merged[k]
            merged[k] = (rows, S + st.S_pat[p], c + int(pb.pat_count[p]))
        else:
            merged[k] = (rows, st.S_pat[p].copy(), int(pb.pat_count[p]))
    return list(merged.values())


def _m_step_r(pb: _Problem, st: _Stats, R_old: np.ndarray, structure: Structure) -> np.ndarray:
    m = pb.m
    sets = _row_sets(pb, st)
    ever = np.zeros(m, dtype=bool)
    for rows, _, _ in sets:
        ever[rows] = True
    if structure == "diagonal":
        num = np.zeros(m)
        cnt = np.zeros(m)
        for rows, S, c in sets:
            num[rows] += np.diag(S)
            cnt[rows] += c
        d = np.diag(R_old).copy()
        d[ever] = num[ever] / cnt[ever]
        return np.diag(d)
    # full
    if len(sets) == 1 and len(sets[0][0]) == m:
        Rn = sets[0][1] / sets[0][2]
    elif not sets:
        Rn = R_old.copy()
    else:
        Rn = _m_step_r_nested(sets, R_old)
        if Rn is None:
            Rn = _m_step_r_partial(sets, R_old, ever)
    Rn = 0.5 * (Rn + Rn.T)
    if not np.all(ever):
        # rows never observed do not enter the likelihood: keep their variance, no cross terms
        keep = ~ever
        Rn[keep, :] = 0.0
        Rn[:, keep] = 0.0
        Rn[keep, keep] = np.diag(R_old)[keep]
    return Rn


def _m_step_r_nested(sets: list[tuple[np.ndarray, np.ndarray, int]], R_old: np.ndarray) -> np.ndarray | None:
    """Closed-form full R when the observed row sets are nested (O_1 in O_2 in ...: INS rows always, GPS
    rows sometimes), or None when they are not. The expected log-likelihood then factorises into the
    marginal of O_1 and regressions of each O_i minus O_i-1 on O_i-1 (Anderson 1957, monotone missing
    data), each fitted on the steps that observe it; the factors' parameters are variation-independent,
    so fitting them one by one is the exact maximiser."""
    chain = sorted(sets, key=lambda s: len(s[0]))
    for (a, _, _), (b, _, _) in itertools.pairwise(chain):
        if len(a) == len(b) or not set(a.tolist()) <= set(b.tolist()):
            return None
    out = R_old.copy()
    prev = np.zeros(0, dtype=np.int64)
    for i, (rows, _, _) in enumerate(chain):
        # sums over every step observing at least these rows (that is, sets i, i+1, ...)
        T_i = np.zeros((len(rows), len(rows)))
        n_i = 0
        for big, S, c in chain[i:]:
            sel = np.searchsorted(big, rows)
            T_i += S[np.ix_(sel, sel)]
            n_i += c
        new = np.setdiff1d(rows, prev)
        d = np.searchsorted(rows, new)
        if len(prev) == 0:
            out[np.ix_(rows, rows)] = T_i / n_i
        else:
            p = np.searchsorted(rows, prev)
            Tpp, Tdp, Tdd = T_i[np.ix_(p, p)], T_i[np.ix_(d, p)], T_i[np.ix_(d, d)]
            B = np.linalg.solve(Tpp, Tdp.T).T  # regression of the new rows on the previous ones
            cond = (Tdd - B @ Tdp.T) / n_i
            Rpp = out[np.ix_(prev, prev)]
            out[np.ix_(new, prev)] = B @ Rpp
            out[np.ix_(prev, new)] = (B @ Rpp).T
            out[np.ix_(new, new)] = cond + B @ Rpp @ B.T
        prev = rows
    return out


def _m_step_r_partial(sets: list[tuple[np.ndarray, np.ndarray, int]], R_old: np.ndarray, ever: np.ndarray
                      ) -> np.ndarray:
    """Full R from the per-row-set sums when steps observe different row sets: the inner EM of a
    zero-mean Gaussian covariance with missing entries, run on the rows ever observed."""
    rows_ever = np.flatnonzero(ever)
    pos = {int(r): i for i, r in enumerate(rows_ever)}
    me = len(rows_ever)
    groups = []
    n_tot = 0
    for rows, S, c in sets:
        o = np.array([pos[int(r)] for r in rows])
        u = np.setdiff1d(np.arange(me), o)
        groups.append((o, u, S, c))
        n_tot += c
    R = R_old[np.ix_(rows_ever, rows_ever)].copy()
    for _ in range(_INNER_R_ITER):
        acc = np.zeros((me, me))
        for o, u, S, cnt in groups:
            if len(u) == 0:
                acc += S
                continue
            Roo = R[np.ix_(o, o)]
            B = np.linalg.solve(Roo, R[np.ix_(o, u)]).T  # R_uo R_oo^-1
            SB = S @ B.T
            acc[np.ix_(o, o)] += S
            acc[np.ix_(o, u)] += SB
            acc[np.ix_(u, o)] += SB.T
            acc[np.ix_(u, u)] += B @ SB + cnt * (R[np.ix_(u, u)] - B @ R[np.ix_(o, u)])
        Rn = acc / n_tot
        Rn = 0.5 * (Rn + Rn.T)
        change = float(np.max(np.abs(Rn - R))) / max(float(np.max(np.abs(Rn))), 1e-300)
        R = Rn
        if change < _INNER_R_TOL:
            break
    out = R_old.copy()
    out[np.ix_(rows_ever, rows_ever)] = R
    return out


# ----------------------------------------------------------------------------------------------
# public API


def _initial_covariances(pb: _Problem, Q0: ArrayLike, R0: ArrayLike, q_structure: Structure,
                         r_structure: Structure, q_fixed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    Q = _as_matrix("Q0", Q0, (pb.n, pb.n))
    R = _as_matrix("R0", R0, (pb.m, pb.m))
    _check_covariance("Q0", Q, definite=False)
    _check_covariance("R0", R, definite=False)
    if q_structure == "diagonal":
        Q = np.diag(np.diag(Q))
    if r_structure == "diagonal":
        R = np.diag(np.diag(R))
    if np.any(q_fixed):
        cross = Q[np.ix_(q_fixed, ~q_fixed)]
        if np.any(cross != 0.0):
            raise EmError("Q0: fixed states (q_fixed) must have zero cross-covariance with the free states")
    return Q, R


def _fixed_mask(q_fixed: Sequence[int] | NDArray[np.bool_] | None, n: int) -> np.ndarray:
    if q_fixed is None:
        return np.zeros(n, dtype=bool)
    a = np.asarray(q_fixed)
    if a.dtype == np.bool_:
        if a.shape != (n,):
            raise EmError(f"q_fixed: boolean shape {a.shape}, expected ({n},)")
        return a.copy()
    if a.size and (not np.issubdtype(a.dtype, np.integer) or a.min() < 0 or a.max() >= n):
        raise EmError(f"q_fixed: {a.tolist()}, expected state indices in [0, {n - 1}]")
    out = np.zeros(n, dtype=bool)
    out[a.astype(np.int64)] = True
    return out


def log_likelihood(model: StateSpaceModel, z: ArrayLike, Q: ArrayLike, R: ArrayLike,
                   mask: ArrayLike | None = None) -> float:
    """Log-likelihood of the observed measurements (innovation form, observed rows only)."""
    pb = _prepare(model, z, mask)
    Qa = _as_matrix("Q", Q, (pb.n, pb.n))
    Ra = _as_matrix("R", R, (pb.m, pb.m))
    return _run_filter(pb, _workspace(pb), Qa, Ra)


def kalman_smoother(model: StateSpaceModel, z: ArrayLike, Q: ArrayLike, R: ArrayLike,
                    mask: ArrayLike | None = None) -> SmootherOutput:
    """Filter and RTS smoother with everything stored (the E-step of ``em``, same compiled code)."""
    pb = _prepare(model, z, mask)
    Qa = _as_matrix("Q", Q, (pb.n, pb.n))
    Ra = _as_matrix("R", R, (pb.m, pb.m))
    ws = _workspace(pb)
    ll = _run_filter(pb, ws, Qa, Ra)
    _, stored = _run_smoother(pb, ws, store=True)
    assert stored is not None
    xs, Ps_pk, Plag = stored

    def unpack_all(pk: np.ndarray) -> np.ndarray:
        iu = np.triu_indices(pb.n)
        out = np.zeros((pk.shape[0], pb.n, pb.n))
        out[:, iu[0], iu[1]] = pk
        out[:, iu[1], iu[0]] = pk
        return out

    return SmootherOutput(x_pred=ws.xp.copy(), P_pred=unpack_all(ws.Pp), x_filt=ws.xf.copy(),
                          P_filt=unpack_all(ws.Pf), x_smooth=xs, P_smooth=unpack_all(Ps_pk), P_lag1=Plag,
                          loglik=ll)


def em(model: StateSpaceModel, z: ArrayLike, Q0: ArrayLike, R0: ArrayLike, *,
       mask: ArrayLike | None = None, max_iter: int = 20, tol: float = 1e-3,
       q_structure: Structure = "full", r_structure: Structure = "full", mode: Mode = "joint",
       q_fixed: Sequence[int] | NDArray[np.bool_] | None = None,
       gauss_markov: Sequence[GaussMarkov] = (), q_tied: Sequence[Sequence[int]] = (),
       callback: Callable[[EmProgress], None] | None = None) -> EmResult:
    """Calibrate Q and R by EM over one recorded run.

    ``z``: ``(T, m)`` measurements, NaN where missing; ``mask``: optional ``(T, m)`` bool, True where
    observed. ``max_iter``: M-steps per stage. ``tol``: a stage stops when one M-step gains less than
    ``tol`` nats of log-likelihood. ``callback`` gets an ``EmProgress`` after every evaluation.

    ``gauss_markov``: groups of first-order Gauss-Markov states whose ``phi`` (in ``A``) and ``q`` (in ``Q``) are
    learnt with ``Q`` (``_m_step_gm``; with the Q stage); ``q_tied``: groups of states whose ``Q`` variances are
    one parameter. Both need a diagonal ``Q``.
    """
    if q_structure not in ("full", "diagonal"):
        raise EmError(f"q_structure: {q_structure!r}, expected 'full' or 'diagonal'")
    if r_structure not in ("full", "diagonal"):
        raise EmError(f"r_structure: {r_structure!r}, expected 'full' or 'diagonal'")
    stages_of = {"joint": ("QR",), "staged": ("R", "Q"), "r_only": ("R",), "q_only": ("Q",)}
    if mode not in stages_of:
        raise EmError(f"mode: {mode!r}, expected one of {sorted(stages_of)}")
    if not (isinstance(max_iter, int | np.integer) and max_iter >= 0):
        raise EmError(f"max_iter: {max_iter!r}, expected an integer >= 0")
    if not (tol >= 0.0 and math.isfinite(tol)):
        raise EmError(f"tol: {tol!r}, expected a finite value >= 0")
    pb = _prepare(model, z, mask)
    fixed = _fixed_mask(q_fixed, pb.n)
    Q, R = _initial_covariances(pb, Q0, R0, q_structure, r_structure, fixed)
    if (gauss_markov or q_tied) and q_structure != "diagonal":
        raise EmError("gauss_markov and q_tied need q_structure='diagonal' (the filter's error states have no "
                      "cross-covariances)")
    gm_state = _check_gauss_markov(pb, gauss_markov, fixed)
    if gauss_markov:
        pb.A_stack = pb.A_stack.copy()  # its Gauss-Markov diagonal is a parameter now: never the caller's array
    for k, g in enumerate(gauss_markov):
        # the start held to the bounds (before the first E-step, so the likelihood is that of a feasible point)
        lo, hi = g.phi_bounds()
        phi = min(max(gm_state[k][0], lo), hi) if g.learn_time else gm_state[k][0]
        w = 1.0 - phi * phi
        q = min(max(float(np.mean(np.diag(Q)[list(g.states)])), g.std_bounds[0] ** 2 * w), g.std_bounds[1] ** 2 * w)
        gm_state[k] = (phi, q)
        for i in g.states:
            pb.A_stack[:, i, i] = phi
            Q[i, i] = q
    Q = _apply_ties(Q, q_tied)
    gm_bound = [""] * len(gauss_markov)
    stages = stages_of[mode]
    ws = _workspace(pb)

    history: list[float] = []
    stage_iters = [0] * len(stages)
    stage_converged = [False] * len(stages)
    si = 0
    total = 0
    stage_start_ll = -math.inf
    while True:
        ll = _run_filter(pb, ws, Q, R)
        gain = ll - history[-1] if history else math.inf
        if history and gain < -_DECREASE_RTOL * max(abs(ll), 1.0):
            raise EmError(f"log-likelihood decreased from {history[-1]:.10g} to {ll:.10g} at iteration {total} "
                          f"(stage {stages[si]}): numerical breakdown, calibration refused")
        history.append(ll)
        if callback is not None:
            callback(EmProgress(stage=stages[si], iteration=total, stage_iteration=stage_iters[si],
                                max_iterations=max_iter, loglik=ll, gain=gain))
        # a stage ends on the tolerance (after at least one of its own M-steps) or on its limit
        while si < len(stages):
            if stage_iters[si] > 0 and ll - stage_start_ll < tol:
                stage_converged[si] = True
            elif stage_iters[si] < max_iter:
                break
            si += 1
            stage_start_ll = -math.inf
        if si == len(stages):
            break
        stats, _ = _run_smoother(pb, ws)
        stage = stages[si]
        R_new = _m_step_r(pb, stats, R, r_structure) if "R" in stage else R
        Q_new = _m_step_q(pb, stats, Q, q_structure, fixed) if "Q" in stage else Q
        if "Q" in stage:
            Q_new = _apply_ties(Q_new, q_tied)
            for k, g in enumerate(gauss_markov):
                phi, q, gm_bound[k] = _m_step_gm(pb, stats, g, *gm_state[k])
                gm_state[k] = (phi, q)
                for i in g.states:
                    pb.A_stack[:, i, i] = phi
                    Q_new[i, i] = q
        Q, R = Q_new, R_new
        stage_start_ll = ll
        stage_iters[si] += 1
        total += 1

    n_observed = pb.obs.sum(axis=0).astype(np.int64)
    return EmResult(Q=Q, R=R, loglik_history=tuple(history), iterations=total,
                    converged=all(stage_converged), stage_iterations=tuple(stage_iters), stages=stages,
                    n_steps=pb.T, n_observed=n_observed,
                    gauss_markov=tuple(GaussMarkovEstimate(name=g.name, phi=p, q=q, dt_s=g.dt_s, bound=b)
                                       for g, (p, q), b in zip(gauss_markov, gm_state, gm_bound, strict=True)))
