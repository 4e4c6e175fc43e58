"""Two-sample two-dimensional Kolmogorov-Smirnov test (the paper's consistency test): Peacock's D with two p-values.

Statistic (Peacock 1983, as the paper's MATLAB ``kstest_2s_2d`` (Muir 2012) counts it): every pooled
point ``(x0, y0)`` is an origin; for each of the four quadrants

    Q1: x >= x0, y >= y0     Q2: x <= x0, y >= y0     Q3: x <= x0, y <= y0     Q4: x >= x0, y <= y0

(inclusive on both axes, so the origin and any point tied with it on an axis count in several
quadrants) the fractions ``F1 = c1 / n1`` and ``F2 = c2 / n2`` of each sample are compared, and

    D = max over origins and quadrants of |F1 - F2|.

p-values, with ``Ne = n1 n2 / (n1 + n2)``:

- Fasano-Franceschini as in Numerical Recipes (``ks2d2s``): ``r^2 = (r1^2 + r2^2) / 2`` with the
  Pearson correlation of each sample, ``p_ff = Q_KS(sqrt(Ne) D / (1 + sqrt(1 - r^2)(0.25 - 0.75/sqrt(Ne))))``,
  ``Q_KS`` the Kolmogorov distribution's survival function (``scipy.stats.kstwobign.sf``).
- MATLAB ``kstest_2s_2d``, the form the paper used: ``Z = sqrt(Ne) D / (1 - 0.53 Ne^-0.9)``,
  ``p_matlab = min(0.2, 2 exp(-2 (Z - 0.5)^2))``; the null hypothesis is rejected when ``p <= alpha``.

``reject`` follows the paper (``p_matlab <= alpha``); ``reject_ff`` is the same decision on ``p_ff``.

Speed: the brute force is O(N^2) for N = n1 + n2 pooled points. The fast statistic sweeps the points
in ascending x, one group of equal x at a time, with one Fenwick (binary indexed) tree of y ranks per
sample. Before a group is inserted the trees give the strict-x counts ``#{x < x0, y <= y0}`` and
``#{x < x0, y < y0}``; after it, the inclusive ``#{x <= x0, y <= y0}`` and ``#{x <= x0, y < y0}``.
With the one-axis counts those four give the four inclusive quadrants exactly, ties included:

    Q3 = #{x <= x0, y <= y0}                 Q2 = #{x <= x0} - #{x <= x0, y < y0}
    Q4 = #{y <= y0} - #{x < x0, y <= y0}     Q1 = n - #{x < x0} - #{y < y0} + #{x < x0, y < y0}

O(N log N) in all; the sweep is compiled with numba. The counts are integers and ``|c1/n1 - c2/n2|``
is evaluated the same way in both implementations, so the fast D equals the brute force bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numba
import numpy as np
from scipy.stats import kstwobign

DEFAULT_ALPHA = 0.05


class Ks2dError(ValueError):
    """A sample the test cannot use (wrong shape, empty, non-finite values)."""


@dataclass(frozen=True, slots=True)
class Ks2dResult:
    """Outcome of the two-sample 2D KS test."""

    D: float  # Peacock's statistic, in [0, 1]
    p_ff: float  # Fasano-Franceschini / Numerical Recipes p-value
    p_matlab: float  # kstest_2s_2d p-value (clipped to at most 0.2)
    n1: int
    n2: int
    reject: bool  # p_matlab <= alpha: the samples differ (the paper's decision)
    alpha: float = DEFAULT_ALPHA
    reject_ff: bool = False  # p_ff <= alpha

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _as_sample(a: Any, name: str) -> np.ndarray:
    try:
        arr = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise Ks2dError(f"{name}: not numeric: {e}") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise Ks2dError(f"{name}: expected an (n, 2) array of points, got shape {arr.shape}")
    if arr.shape[0] == 0:
        raise Ks2dError(f"{name}: empty sample")
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise Ks2dError(f"{name}: {int(bad.sum())} point(s) not finite, first at row {int(np.argmax(bad))}")
    return np.ascontiguousarray(arr)


# --------------------------------------------------------------------------------------------------
# The statistic: brute-force reference and the O(N log N) sweep
# --------------------------------------------------------------------------------------------------


def ks2d_statistic_brute(a: Any, b: Any) -> float:
    """Peacock's D by direct counting at every pooled origin, O(N^2): the reference for the fast one."""
    s1 = _as_sample(a, "sample 1")
    s2 = _as_sample(b, "sample 2")
    n1, n2 = s1.shape[0], s2.shape[0]
    origins = np.vstack([s1, s2])
    d = 0.0
    # blocks of origins bound the memory of the (origins x points) comparison matrices
    for k in range(0, origins.shape[0], 512):
        x0 = origins[k:k + 512, 0:1]
        y0 = origins[k:k + 512, 1:2]
        counts = []
        for s in (s1, s2):
            xge, xle = s[:, 0] >= x0, s[:, 0] <= x0
            yge, yle = s[:, 1] >= y0, s[:, 1] <= y0
            counts.append([(xge & yge).sum(1), (xle & yge).sum(1), (xle & yle).sum(1), (xge & yle).sum(1)])
        for c1, c2 in zip(counts[0], counts[1], strict=True):
            d = max(d, float(np.max(np.abs(c1 / n1 - c2 / n2))))
    return d


# columns of the (N, 2) one-axis y counts ``ny_le``/``ny_lt``: one per sample
SAMPLE_1, SAMPLE_2 = 0, 1


@numba.njit(cache=True)
def _fenwick_add(tree: np.ndarray, i: int) -> None:
    m = tree.shape[0] - 1
    while i <= m:
        tree[i] += 1
        i += i & (-i)


@numba.njit(cache=True)
def _fenwick_prefix(tree: np.ndarray, i: int) -> int:
    s = 0
    while i > 0:
        s += tree[i]
        i -= i & (-i)
    return s


@numba.njit(cache=True)
def _sweep_d(x: np.ndarray, lab: np.ndarray, order: np.ndarray, ins: np.ndarray, k_le: np.ndarray,
             k_lt: np.ndarray, ny_le: np.ndarray, ny_lt: np.ndarray, n_y: int, n1: int, n2: int) -> float:
    """The x sweep. Per pooled point: ``ins`` its 1-based y rank, ``k_le``/``k_lt`` the prefix lengths for
    y <= y0 and y < y0, ``ny_le``/``ny_lt`` (N, 2) the one-axis y counts of each sample."""
    N = x.shape[0]
    t1 = np.zeros(n_y + 1, np.int64)
    t2 = np.zeros(n_y + 1, np.int64)
    # strict-x counts of the current group's origins, taken before the group is inserted
    c_lt1 = np.empty(N, np.int64)
    c_lt2 = np.empty(N, np.int64)
    e_lt1 = np.empty(N, np.int64)
    e_lt2 = np.empty(N, np.int64)
    nx1 = 0
    nx2 = 0
    d = 0.0
    i = 0
    while i < N:
        j = i
        xg = x[order[i]]
        while j < N and x[order[j]] == xg:
            j += 1
        nx_lt1 = nx1
        nx_lt2 = nx2
        for k in range(i, j):
            p = order[k]
            c_lt1[k] = _fenwick_prefix(t1, k_le[p])
            c_lt2[k] = _fenwick_prefix(t2, k_le[p])
            e_lt1[k] = _fenwick_prefix(t1, k_lt[p])
            e_lt2[k] = _fenwick_prefix(t2, k_lt[p])
        for k in range(i, j):
            p = order[k]
            if lab[p] == 0:
                _fenwick_add(t1, ins[p])
                nx1 += 1
            else:
                _fenwick_add(t2, ins[p])
                nx2 += 1
        for k in range(i, j):
            p = order[k]
            a1 = _fenwick_prefix(t1, k_le[p])
            a2 = _fenwick_prefix(t2, k_le[p])
            b1 = _fenwick_prefix(t1, k_lt[p])
            b2 = _fenwick_prefix(t2, k_lt[p])
            q3_1, q3_2 = a1, a2
            q2_1, q2_2 = nx1 - b1, nx2 - b2
            q4_1, q4_2 = ny_le[p, SAMPLE_1] - c_lt1[k], ny_le[p, SAMPLE_2] - c_lt2[k]
            q1_1 = n1 - nx_lt1 - ny_lt[p, SAMPLE_1] + e_lt1[k]
            q1_2 = n2 - nx_lt2 - ny_lt[p, SAMPLE_2] + e_lt2[k]
            for f in (abs(q1_1 / n1 - q1_2 / n2), abs(q2_1 / n1 - q2_2 / n2),
                      abs(q3_1 / n1 - q3_2 / n2), abs(q4_1 / n1 - q4_2 / n2)):
                if f > d:
                    d = f
        i = j
    return d


def ks2d_statistic(a: Any, b: Any) -> float:
    """Peacock's D in O(N log N): sort, rank y, sweep x with a Fenwick tree per sample (module docstring)."""
    s1 = _as_sample(a, "sample 1")
    s2 = _as_sample(b, "sample 2")
    n1, n2 = s1.shape[0], s2.shape[0]
    pooled = np.vstack([s1, s2])
    x = np.ascontiguousarray(pooled[:, 0])
    y = np.ascontiguousarray(pooled[:, 1])
    lab = np.concatenate([np.zeros(n1, np.int8), np.ones(n2, np.int8)])
    yu = np.unique(y)
    k_lt = np.searchsorted(yu, y, side="left").astype(np.int64)
    k_le = np.searchsorted(yu, y, side="right").astype(np.int64)
    ins = k_lt + 1
    y1 = np.sort(s1[:, 1])
    y2 = np.sort(s2[:, 1])
    ny_le = np.column_stack([np.searchsorted(y1, y, "right"), np.searchsorted(y2, y, "right")])
    ny_lt = np.column_stack([np.searchsorted(y1, y, "left"), np.searchsorted(y2, y, "left")])
    order = np.argsort(x, kind="stable").astype(np.int64)
    return float(_sweep_d(x, lab, order, ins, k_le, k_lt, ny_le.astype(np.int64), ny_lt.astype(np.int64),
                          yu.shape[0], n1, n2))


# --------------------------------------------------------------------------------------------------
# p-values and the test
# --------------------------------------------------------------------------------------------------


def _pearson_r(s: np.ndarray) -> float:
    """Pearson correlation of a sample's two coordinates; 0 when either has no spread (as NR's TINY does)."""
    dx = s[:, 0] - s[:, 0].mean()
    dy = s[:, 1] - s[:, 1].mean()
    sxx, syy = float(dx @ dx), float(dy @ dy)
    if sxx <= 0.0 or syy <= 0.0:
        return 0.0
    return float(np.clip((dx @ dy) / math.sqrt(sxx * syy), -1.0, 1.0))


def effective_n(n1: int, n2: int) -> float:
    return n1 * n2 / (n1 + n2)


def p_value_ff(D: float, r1: float, r2: float, n1: int, n2: int) -> float:
    """Fasano-Franceschini p-value (Numerical Recipes ks2d2s) from D and each sample's Pearson r."""
    ne = effective_n(n1, n2)
    rr = math.sqrt(max(0.0, 1.0 - 0.5 * (r1 * r1 + r2 * r2)))
    sq = math.sqrt(ne)
    lam = sq * D / (1.0 + rr * (0.25 - 0.75 / sq))
    return float(kstwobign.sf(lam))


def p_value_matlab(D: float, n1: int, n2: int) -> float:
    """kstest_2s_2d p-value: 2 exp(-2 (Z - 0.5)^2) with Z = sqrt(Ne) D / (1 - 0.53 Ne^-0.9), at most 0.2."""
    ne = effective_n(n1, n2)
    z = math.sqrt(ne) * D / (1.0 - 0.53 * ne ** -0.9)
    return min(0.2, 2.0 * math.exp(-2.0 * (z - 0.5) ** 2))


def ks2d_test(a: Any, b: Any, alpha: float = DEFAULT_ALPHA) -> Ks2dResult:
    """Two-sample 2D KS test of (n1, 2) against (n2, 2) points: D, both p-values, the decision at alpha."""
    if not 0.0 < alpha < 1.0:
        raise Ks2dError(f"alpha {alpha!r} outside (0, 1)")
    s1 = _as_sample(a, "sample 1")
    s2 = _as_sample(b, "sample 2")
    n1, n2 = s1.shape[0], s2.shape[0]
    D = ks2d_statistic(s1, s2)
    p_ff = p_value_ff(D, _pearson_r(s1), _pearson_r(s2), n1, n2)
    p_m = p_value_matlab(D, n1, n2)
    return Ks2dResult(D=D, p_ff=p_ff, p_matlab=p_m, n1=n1, n2=n2, reject=p_m <= alpha, alpha=alpha,
                      reject_ff=p_ff <= alpha)
