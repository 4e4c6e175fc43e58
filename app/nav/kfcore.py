"""Compiled Kalman-filter building blocks shared by the MA-INS and the baseline EKF (no I/O, no clock).

- ``predict``: ``x <- Phi x + Gamma u + c``, ``P <- Phi P Phi^T + Q``, symmetrised. The model is one
  array ``M`` of shape (5, n, n), its layers named by ``Mdl``: ``Phi``, ``Phi^T``, ``Q``, ``Gamma`` (the
  first ``nu`` columns), ``c`` (column ``OFFSET_COL``). Loops run in i-k-j order so the innermost loop is
  contiguous (LLVM vectorises it) and a zero multiplier skips a whole row operation: the VDNM's ``Phi``
  has about 30 non-zeros of 81. (A CSR product with indirect indexing measured ten times slower here: it
  defeats the vectoriser.) ``predict_upper`` is the same prediction with ``Q`` added after the product
  and one triangle mirrored instead of both averaged (the baseline EKF's order); the two agree to
  rounding, and each keeps its filter's estimates bit for bit.
- ``update_scalar_joseph``: one scalar measurement ``z = h x + v``, ``var(v) = r``, with a sparse ``h``
  given as row ``row`` of ``hidx`` (state indices, the count in the last column) and ``hv`` (values), in
  Joseph form ``P <- (I - K h) P (I - K h)^T + K r K^T``, expanded as ``P - K p^T - p K^T + S K K^T``
  (``p = P h^T``, ``S = h p + r``): the same matrix for any gain, so round-off in ``K`` cannot break
  definiteness the way ``(I - K h) P`` can, computed on one triangle and mirrored (exactly symmetric).
  A diagonal ``R`` makes the sequential scalar updates exactly the batch update (Bar-Shalom et al.,
  section 3.4), at O(n^2) each.
- ``update_block_correlated``: measurements whose noise is correlated with the prior (a fed-back INS).
- ``is_spd`` (Cholesky test) and ``spd_repair`` (symmetric eigenvalue floor).

Hot-path rule: no array slicing and no views inside these loops; every array is indexed in place.
numba reference-counts each view it creates (tens of nanoseconds apiece), which measured more than
the arithmetic of a scalar update.

Work arrays: ``w1`` (>= 3, n), rows ``W1``: scratch vector, ``P h^T``, gain; ``T`` (n, n).
"""

from __future__ import annotations

import math
from enum import IntEnum

import numba
import numpy as np

from app.nav.base import EST_WIDTH, H_COV_RESET, H_NO_GPS, H_NO_IMU, H_REJECTED, N_COV, Est

TWO_PI = 2.0 * math.pi


class Mdl(IntEnum):
    """Layers of a linear model ``M`` (5, n, n)."""

    PHI = 0
    PHI_T = 1
    Q = 2
    GAMMA = 3  # its first nu columns
    C = 4  # in column OFFSET_COL


OFFSET_COL = 0


class W1(IntEnum):
    """Rows of the vector work array ``w1``."""

    SCRATCH = 0
    PH = 1  # P h^T
    GAIN = 2


class Wb(IntEnum):
    """Layers of the correlated block's work ``wb`` (4, m, n); every one transposed (rows contiguous)."""

    CT = 0  # C^T
    KT = 1  # K^T
    PDT = 2  # (P_prev D^T)^T
    KST = 3  # (K S)^T; M^T before the gain is known


class Ws(IntEnum):
    """Layers of the correlated block's small matrices ``ws`` (2, m, m)."""

    S = 0
    CHOL = 1  # S's Cholesky factor


class Bz(IntEnum):
    """Rows of the correlated block's vectors ``bz`` (4, m)."""

    Z = 0
    INNOV = 1  # out
    VAR = 2  # out: the innovations' variances
    REPS = 3  # the increments' variances


@numba.njit(cache=True, inline="always")
def finish_estimate_row(o: np.ndarray, P: np.ndarray, rejected: bool, imu_rejected: bool, repaired: bool,
                        gps_age_s: float, gps_timeout_s: float) -> None:
    """The part of an estimate row (``Est``) every Kalman strategy fills alike after its step: the health bits
    (a NaN age, no fix yet, counts as no GPS) and, on a row ``EST_WIDTH`` wide, the first ``N_COV`` states'
    covariance."""
    h = 0
    if rejected:
        h |= H_REJECTED
    if imu_rejected:
        h |= H_NO_IMU
    if repaired:
        h |= H_COV_RESET
    if not gps_age_s <= gps_timeout_s:
        h |= H_NO_GPS
    o[Est.HEALTH] = h
    if o.shape[0] >= EST_WIDTH:
        for i in range(N_COV):
            for k in range(N_COV):
                o[Est.COV + i * N_COV + k] = P[i, k]


@numba.njit(cache=True, inline="always")
def wrap_pi(a: float) -> float:
    """Smallest signed angle in [-pi, pi) (the compiled twin of ``drivers.vocab.messages.ssa``)."""
    return (a + math.pi) % TWO_PI - math.pi


@numba.njit(cache=True)
def symmetrise(P: np.ndarray) -> None:
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = v
            P[j, i] = v


@numba.njit(cache=True, inline="always")
def predict_mean(x: np.ndarray, M: np.ndarray, u: np.ndarray, w1: np.ndarray) -> None:
    """``x <- Phi x + Gamma u + c`` (through ``w1``'s scratch row)."""
    n = x.shape[0]
    nu = u.shape[0]
    for i in range(n):
        s = M[Mdl.C, i, OFFSET_COL]
        for j in range(nu):
            s += M[Mdl.GAMMA, i, j] * u[j]
        for k in range(n):
            s += M[Mdl.PHI, i, k] * x[k]
        w1[W1.SCRATCH, i] = s
    for i in range(n):
        x[i] = w1[W1.SCRATCH, i]


@numba.njit(cache=True, inline="always")
def phi_times(P: np.ndarray, M: np.ndarray, T: np.ndarray) -> None:
    """``T <- Phi P``, skipping Phi's zeros."""
    n = P.shape[0]
    for i in range(n):
        for j in range(n):
            T[i, j] = 0.0
        for k in range(n):
            a = M[Mdl.PHI, i, k]
            if a != 0.0:
                for j in range(n):
                    T[i, j] += a * P[k, j]


@numba.njit(cache=True)
def predict(x: np.ndarray, P: np.ndarray, M: np.ndarray, u: np.ndarray, w1: np.ndarray, T: np.ndarray) -> None:
    """``x <- Phi x + Gamma u + c``, ``P <- Q + Phi P Phi^T``, symmetrised by averaging."""
    predict_mean(x, M, u, w1)
    phi_times(P, M, T)
    n = x.shape[0]
    for i in range(n):
        for j in range(n):
            P[i, j] = M[Mdl.Q, i, j]
        for k in range(n):
            a = T[i, k]
            if a != 0.0:
                for j in range(n):
                    P[i, j] += a * M[Mdl.PHI_T, k, j]
    symmetrise(P)


@numba.njit(cache=True)
def predict_upper(x: np.ndarray, P: np.ndarray, M: np.ndarray, u: np.ndarray, w1: np.ndarray,
                  T: np.ndarray) -> None:
    """``predict`` with ``P <- (Phi P Phi^T) + Q`` on the upper triangle, mirrored (exactly symmetric)."""
    predict_mean(x, M, u, w1)
    phi_times(P, M, T)
    n = x.shape[0]
    for i in range(n):
        for j in range(i, n):
            acc = 0.0
            for k in range(n):
                acc += T[i, k] * M[Mdl.PHI, j, k]
            acc += M[Mdl.Q, i, j]
            P[i, j] = acc
            P[j, i] = acc


@numba.njit(cache=True)
def update_scalar_joseph(x: np.ndarray, P: np.ndarray, hidx: np.ndarray, hv: np.ndarray, row: int, z: float,
                         r: float, wrap: bool, w1: np.ndarray) -> tuple[float, float]:
    """Returns (innovation, innovation variance)."""
    n = x.shape[0]
    nnz = hidx[row, hidx.shape[1] - 1]
    hx = 0.0
    for k in range(nnz):
        hx += hv[row, k] * x[hidx[row, k]]
    y = z - hx
    if wrap:
        y = wrap_pi(y)
    for i in range(n):
        w1[W1.PH, i] = 0.0
    for k in range(nnz):
        h = hv[row, k]
        j = hidx[row, k]
        for i in range(n):
            w1[W1.PH, i] += P[j, i] * h  # P h^T through rows of the symmetric P (contiguous)
    S = r
    for k in range(nnz):
        S += hv[row, k] * w1[W1.PH, hidx[row, k]]
    for i in range(n):
        w1[W1.GAIN, i] = w1[W1.PH, i] / S
        x[i] += w1[W1.GAIN, i] * y
    for i in range(n):
        ki = w1[W1.GAIN, i]
        pi = w1[W1.PH, i]
        ski = S * ki
        for j in range(i, n):
            v = P[i, j] - ki * w1[W1.PH, j] - pi * w1[W1.GAIN, j] + ski * w1[W1.GAIN, j]
            P[i, j] = v
            P[j, i] = v
    return y, S


@numba.njit(cache=True)
def is_spd(P: np.ndarray, L: np.ndarray) -> bool:
    """Cholesky test (no allocation): True when P is symmetric positive definite to working precision."""
    n = P.shape[0]
    for j in range(n):
        s = P[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0 or not math.isfinite(s):
            return False
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            t = P[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
    return True


@numba.njit(cache=True)
def spd_repair(P: np.ndarray, floor: float) -> None:
    """Symmetrise and floor the eigenvalues at ``floor`` times the largest one (and an absolute tiny)."""
    n = P.shape[0]
    symmetrise(P)
    w, V = np.linalg.eigh(P)
    top = 0.0
    for i in range(n):
        if math.isfinite(w[i]) and w[i] > top:
            top = w[i]
    lo = max(floor * top, 1e-12)
    for i in range(n):
        if not w[i] > lo:
            w[i] = lo
    for i in range(n):
        for j in range(i, n):
            s = 0.0
            for k in range(n):
                s += V[i, k] * w[k] * V[j, k]
            P[i, j] = s
            P[j, i] = s


@numba.njit(cache=True, inline="always")
def _block_cross(P: np.ndarray, Pprev: np.ndarray, M: np.ndarray, gstate: np.ndarray, D: np.ndarray,
                 wb: np.ndarray) -> None:
    """``(Pprev D^T)^T``, ``M^T = -(Phi Pprev D^T)^T`` and ``C^T = (P G^T)^T + M^T`` into ``wb``."""
    n = P.shape[0]
    m = gstate.shape[0]
    # (Pprev D^T)^T, through the non-zeros of D
    for a in range(m):
        for i in range(n):
            wb[Wb.PDT, a, i] = 0.0
        for j in range(n):
            dj = D[a, j]
            if dj != 0.0:
                for i in range(n):
                    wb[Wb.PDT, a, i] += Pprev[j, i] * dj
    for a in range(m):
        g = gstate[a]
        for i in range(n):
            wb[Wb.CT, a, i] = P[g, i]
        for i in range(n):
            s = 0.0
            for k in range(n):
                f = M[Mdl.PHI, i, k]
                if f != 0.0:
                    s += f * wb[Wb.PDT, a, k]
            wb[Wb.KST, a, i] = -s  # M^T, kept to form S
            wb[Wb.CT, a, i] -= s


@numba.njit(cache=True, inline="always")
def _block_innovation_cov(gstate: np.ndarray, D: np.ndarray, bz: np.ndarray, wb: np.ndarray, ws: np.ndarray,
                          n: int) -> None:
    """``S = G C + (G M)^T + D Pprev D^T + diag(reps)``, symmetrised, into ``ws[Ws.S]``."""
    m = gstate.shape[0]
    for a in range(m):
        for b in range(m):
            s = wb[Wb.CT, b, gstate[a]] + wb[Wb.KST, a, gstate[b]]
            for j in range(n):
                dj = D[a, j]
                if dj != 0.0:
                    s += dj * wb[Wb.PDT, b, j]
            ws[Ws.S, a, b] = s
        ws[Ws.S, a, a] += bz[Bz.REPS, a]
    for a in range(m):
        for b in range(a + 1, m):
            v = 0.5 * (ws[Ws.S, a, b] + ws[Ws.S, b, a])
            ws[Ws.S, a, b] = v
            ws[Ws.S, b, a] = v


@numba.njit(cache=True, inline="always")
def _block_cholesky(ws: np.ndarray, m: int) -> bool:
    """Cholesky factor of ``ws[Ws.S]`` into ``ws[Ws.CHOL]``; False if ``S`` is not positive definite."""
    for j in range(m):
        s = ws[Ws.S, j, j]
        for k in range(j):
            s -= ws[Ws.CHOL, j, k] * ws[Ws.CHOL, j, k]
        if not s > 0.0 or not math.isfinite(s):
            return False
        d = math.sqrt(s)
        ws[Ws.CHOL, j, j] = d
        for i in range(j + 1, m):
            t = ws[Ws.S, i, j]
            for k in range(j):
                t -= ws[Ws.CHOL, i, k] * ws[Ws.CHOL, j, k]
            ws[Ws.CHOL, i, j] = t / d
    return True


@numba.njit(cache=True, inline="always")
def _block_gain(wb: np.ndarray, ws: np.ndarray, m: int, n: int) -> None:
    """``K^T = S^-1 C^T`` into ``wb[Wb.KT]``: forward and back substitution on whole rows."""
    for a in range(m):
        for i in range(n):
            t = wb[Wb.CT, a, i]
            for b in range(a):
                t -= ws[Ws.CHOL, a, b] * wb[Wb.KT, b, i]
            wb[Wb.KT, a, i] = t / ws[Ws.CHOL, a, a]
    for a in range(m - 1, -1, -1):
        for i in range(n):
            t = wb[Wb.KT, a, i]
            for b in range(a + 1, m):
                t -= ws[Ws.CHOL, b, a] * wb[Wb.KT, b, i]
            wb[Wb.KT, a, i] = t / ws[Ws.CHOL, a, a]


@numba.njit(cache=True, inline="always")
def _block_apply(x: np.ndarray, P: np.ndarray, bz: np.ndarray, wb: np.ndarray, ws: np.ndarray, m: int) -> None:
    """``x += K y``; ``P <- P - K C^T - C K^T + K S K^T``, symmetrised."""
    n = x.shape[0]
    for a in range(m):
        y = bz[Bz.INNOV, a]
        for i in range(n):
            x[i] += wb[Wb.KT, a, i] * y
    # (K S)^T = S K^T
    for a in range(m):
        for i in range(n):
            s = 0.0
            for b in range(m):
                s += ws[Ws.S, a, b] * wb[Wb.KT, b, i]
            wb[Wb.KST, a, i] = s
    for i in range(n):
        for a in range(m):
            kia, cia, ksia = wb[Wb.KT, a, i], wb[Wb.CT, a, i], wb[Wb.KST, a, i]
            for j in range(n):
                P[i, j] += -kia * wb[Wb.CT, a, j] - cia * wb[Wb.KT, a, j] + ksia * wb[Wb.KT, a, j]
    symmetrise(P)


@numba.njit(cache=True)
def update_block_correlated(x: np.ndarray, P: np.ndarray, Pprev: np.ndarray, M: np.ndarray, gstate: np.ndarray,
                            D: np.ndarray, bz: np.ndarray, wb: np.ndarray, ws: np.ndarray) -> bool:
    """Update with ``m`` measurements whose noise is correlated with the prior error.

    An aiding sensor reset to the previous posterior (INS feedback) measures ``z = D x_{k-1|k-1} + d``,
    where ``d`` is its own increment over the step; so ``z = G x_k + v`` with ``v = -D e_{k-1} + eps``
    (``e`` the estimation error, ``eps`` the increment's error, ``var = diag(reps)``). With the prior
    ``P = Phi Pprev Phi^T + Q`` this gives ``M = cov(prior error, v) = -Phi Pprev D^T`` and
    ``R_v = D Pprev D^T + diag(reps)``, and the update (filterpy's ``update_correlated``)::

        S = G P G^T + G M + M^T G^T + R_v,   C = P G^T + M,   K = C S^-1
        P <- P - K C^T - C K^T + K S K^T      (the Joseph form for correlated noise: valid for any K)

    ``G`` selects states: row ``a`` of ``G`` is the unit vector of state ``gstate[a]``. ``D`` is (m, n), mostly
    zeros, ``Phi = M[Mdl.PHI]`` as in ``predict``. ``bz`` rows are ``Bz``, work ``wb`` (4, m, n) layers ``Wb``
    (transposed, so the inner loops run along contiguous rows), ``ws`` (2, m, m) layers ``Ws``. Returns False
    (state untouched) if ``S`` is not positive definite.
    """
    n = x.shape[0]
    m = gstate.shape[0]
    _block_cross(P, Pprev, M, gstate, D, wb)
    _block_innovation_cov(gstate, D, bz, wb, ws, n)
    if not _block_cholesky(ws, m):
        return False
    for a in range(m):
        bz[Bz.INNOV, a] = bz[Bz.Z, a] - x[gstate[a]]
        bz[Bz.VAR, a] = ws[Ws.S, a, a]
    _block_gain(wb, ws, m, n)
    _block_apply(x, P, bz, wb, ws, m)
    return True
