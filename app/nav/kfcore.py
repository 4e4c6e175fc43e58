"""Compiled Kalman-filter building blocks shared by the MA-INS and the baseline EKF (no I/O, no clock).

- ``predict``: ``x <- Phi x + Gamma u + c``, ``P <- Phi P Phi^T + Q``, symmetrised. The model is one
  array ``M`` of shape (5, n, n): ``M[0] = Phi``, ``M[1] = Phi^T``, ``M[2] = Q``, ``M[3][:, :nu] = Gamma``,
  ``M[4][:, 0] = c``. Loops run in i-k-j order so the innermost loop is contiguous (LLVM vectorises it)
  and a zero multiplier skips a whole row operation: the VDNM's ``Phi`` has about 30 non-zeros of 81.
  (A CSR product with indirect indexing measured ten times slower here: it defeats the vectoriser.)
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

Work arrays: ``w1`` (>= 3, n) rows ``0`` scratch vector, ``1`` ``P h^T``, ``2`` gain; ``T`` (n, n).
"""

from __future__ import annotations

import math

import numba
import numpy as np

TWO_PI = 2.0 * math.pi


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


@numba.njit(cache=True)
def predict(x: np.ndarray, P: np.ndarray, M: np.ndarray, u: np.ndarray, w1: np.ndarray, T: np.ndarray) -> None:
    n = x.shape[0]
    nu = u.shape[0]
    for i in range(n):
        s = M[4, i, 0]
        for j in range(nu):
            s += M[3, i, j] * u[j]
        for k in range(n):
            s += M[0, i, k] * x[k]
        w1[0, i] = s
    for i in range(n):
        x[i] = w1[0, i]
    # T = Phi P
    for i in range(n):
        for j in range(n):
            T[i, j] = 0.0
        for k in range(n):
            a = M[0, i, k]
            if a != 0.0:
                for j in range(n):
                    T[i, j] += a * P[k, j]
    # P = T Phi^T + Q
    for i in range(n):
        for j in range(n):
            P[i, j] = M[2, i, j]
        for k in range(n):
            a = T[i, k]
            if a != 0.0:
                for j in range(n):
                    P[i, j] += a * M[1, k, j]
    symmetrise(P)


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
        w1[1, i] = 0.0
    for k in range(nnz):
        h = hv[row, k]
        j = hidx[row, k]
        for i in range(n):
            w1[1, i] += P[j, i] * h  # P h^T through rows of the symmetric P (contiguous)
    S = r
    for k in range(nnz):
        S += hv[row, k] * w1[1, hidx[row, k]]
    for i in range(n):
        w1[2, i] = w1[1, i] / S
        x[i] += w1[2, i] * y
    for i in range(n):
        ki = w1[2, i]
        pi = w1[1, i]
        ski = S * ki
        for j in range(i, n):
            v = P[i, j] - ki * w1[1, j] - pi * w1[2, j] + ski * w1[2, j]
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
    zeros, ``Phi = M[0]`` as in ``predict``. ``bz`` rows: ``0`` z, ``1`` innovations (out), ``2`` their
    variances (out), ``3`` ``reps``. Work ``wb`` (4, m, n) holds ``C^T``, ``K^T``, ``(Pprev D^T)^T`` and
    ``(K S)^T`` (transposed, so the inner loops run along contiguous rows); ``ws`` (2, m, m) holds ``S`` and
    its Cholesky factor. Returns False (state untouched) if ``S`` is not positive definite.
    """
    n = x.shape[0]
    m = gstate.shape[0]
    # wb[2] = (Pprev D^T)^T, through the non-zeros of D
    for a in range(m):
        for i in range(n):
            wb[2, a, i] = 0.0
        for j in range(n):
            dj = D[a, j]
            if dj != 0.0:
                for i in range(n):
                    wb[2, a, i] += Pprev[j, i] * dj
    # C^T = (P G^T)^T + M^T,  M^T = -(Phi Pprev D^T)^T = -(Phi wb[2]^T)^T
    for a in range(m):
        g = gstate[a]
        for i in range(n):
            wb[0, a, i] = P[g, i]
        for i in range(n):
            s = 0.0
            for k in range(n):
                f = M[0, i, k]
                if f != 0.0:
                    s += f * wb[2, a, k]
            wb[3, a, i] = -s  # M^T, kept to form S
            wb[0, a, i] -= s
    # S = G C + (G M)^T + D Pprev D^T + diag(reps)
    for a in range(m):
        for b in range(m):
            s = wb[0, b, gstate[a]] + wb[3, a, gstate[b]]
            for j in range(n):
                dj = D[a, j]
                if dj != 0.0:
                    s += dj * wb[2, b, j]
            ws[0, a, b] = s
        ws[0, a, a] += bz[3, a]
    for a in range(m):
        for b in range(a + 1, m):
            v = 0.5 * (ws[0, a, b] + ws[0, b, a])
            ws[0, a, b] = v
            ws[0, b, a] = v
    # Cholesky of S into ws[1]
    for j in range(m):
        s = ws[0, j, j]
        for k in range(j):
            s -= ws[1, j, k] * ws[1, j, k]
        if not s > 0.0 or not math.isfinite(s):
            return False
        d = math.sqrt(s)
        ws[1, j, j] = d
        for i in range(j + 1, m):
            t = ws[0, i, j]
            for k in range(j):
                t -= ws[1, i, k] * ws[1, j, k]
            ws[1, i, j] = t / d
    for a in range(m):
        bz[1, a] = bz[0, a] - x[gstate[a]]
        bz[2, a] = ws[0, a, a]
    # K^T = S^-1 C^T (wb[1]): forward and back substitution on whole rows
    for a in range(m):
        for i in range(n):
            t = wb[0, a, i]
            for b in range(a):
                t -= ws[1, a, b] * wb[1, b, i]
            wb[1, a, i] = t / ws[1, a, a]
    for a in range(m - 1, -1, -1):
        for i in range(n):
            t = wb[1, a, i]
            for b in range(a + 1, m):
                t -= ws[1, b, a] * wb[1, b, i]
            wb[1, a, i] = t / ws[1, a, a]
    for a in range(m):
        y = bz[1, a]
        for i in range(n):
            x[i] += wb[1, a, i] * y
    # (K S)^T = S K^T into wb[3]
    for a in range(m):
        for i in range(n):
            s = 0.0
            for b in range(m):
                s += ws[0, a, b] * wb[1, b, i]
            wb[3, a, i] = s
    # P <- P - K C^T - C K^T + K S K^T
    for i in range(n):
        for a in range(m):
            kia, cia, ksia = wb[1, a, i], wb[0, a, i], wb[3, a, i]
            for j in range(n):
                P[i, j] += -kia * wb[0, a, j] - cia * wb[1, a, j] + ksia * wb[1, a, j]
    symmetrise(P)
    return True
