"""The clock offset between the MTi's recording and a UTC-stamped one, estimated from the data.

The MTi's heading and a reference heading (the GPS course over ground, or the autopilot's logged yaw) turn
together: over each interval between two reference samples (UTC ``u_k``, ``u_k+1``) the reference heading
changes by ``dh_k``, and the MTi's by ``dpsi_k(d) = psi(u_k+1 - d) - psi(u_k - d)`` when ``d`` is the shift
between the clocks (the UTC of day at which the MTi's clock read zero). Constant differences (magnetic
declination, the AHRS's heading reference, a steady crab angle) cancel in the increments.

- **Coarse:** the centred correlation of ``dh`` with ``dpsi(d)`` at every shift on a grid of ``grid_s``, by FFT
  over all shifts at which the streams overlap by at least half of what they can;
- **fine:** around the peak, the correlation with the MTi's heading interpolated at the exact interval
  ends, on a grid of ``fine_step_s``, the peak placed by a parabola fitted over ``peak_periods`` MTi sample
  periods either side of the best point (``_peak``: not biased toward half-sample shifts);
- **standard error:** of the least-squares fit ``dh = a dpsi(d) + b``, from the residuals and the
  sensitivity of ``dpsi`` to ``d`` (the heading rate's change over each interval); independent residuals
  assumed, so it is a lower bound when the reference's errors are correlated from one interval to the next.

Refused (``OffsetError``) when the peak is not clear: a correlation under ``min_correlation``; another
peak too close to it (the best shift beyond the main lobe, which runs over half the peak and on down its
flanks, less than ``z_margin`` standard errors below it in Fisher's z: a repeated pattern); too few
intervals or turns; or a standard error over ``max_std_error_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tools.trials.readers import TrialInputError


class OffsetError(TrialInputError):
    """The offset cannot be estimated from these recordings: the message says why and what would do."""


@dataclass(frozen=True)
class OffsetEstimate:
    shift_s: float  # reference UTC - MTi clock at which the headings turn together
    std_error_s: float
    correlation: float  # at the peak, of the fine fit
    runner_up: float  # the best coarse correlation away from the peak
    intervals: int  # reference intervals used at the peak
    source: str  # what the reference heading was ("gps course", "autopilot ATTITUDE yaw")
    searched_s: tuple[float, float]  # the shifts searched


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _corr(x: np.ndarray, y: np.ndarray) -> float:
    xc, yc = x - x.mean(), y - y.mean()
    den = math.sqrt(float(xc @ xc) * float(yc @ yc))
    return float(xc @ yc) / den if den > 0 else 0.0


def _peak(ds: np.ndarray, rs: np.ndarray, half_width_s: float) -> float:
    """The shift at the top of the correlation ``rs`` over ``ds``: the vertex of a parabola fitted by least
    squares to the points within ``half_width_s`` of the best one, recentred on the vertex once. Not the
    parabola through the best point's two neighbours: the MTi's heading interpolated between two samples has
    less of their noise half-way between them, so with reference records in step with the samples (a SITL's,
    a logger on the same clock) the correlation bumps up at every half sample, and the top of three points
    sat on the bump (5 ms off on all five of the SITL's seeds); a fit over whole sample periods of it does
    not see the bumps. A top the fit cannot place (not concave, or outside its points) is the best point."""
    i = int(np.argmax(rs))
    centre = float(ds[i])
    for _ in range(2):
        near = np.abs(ds - centre) <= half_width_s
        if int(near.sum()) < 3:
            return float(ds[i])
        a, b, _c = np.polyfit(ds[near] - centre, rs[near], 2)
        if not a < 0.0:
            return float(ds[i])
        vertex = centre - b / (2.0 * a)
        if abs(vertex - centre) > half_width_s:
            return float(ds[i])
        centre = float(vertex)
    return centre


def estimate_shift(mti_t_s: np.ndarray, mti_heading_rad: np.ndarray, ref_t_s: np.ndarray,
                   ref_heading_rad: np.ndarray, *, source: str, ref_ok: np.ndarray | None = None,
                   mti_max_gap_s: float = 0.1, grid_s: float = 0.02, fine_half_width_s: float = 0.3,
                   fine_step_s: float = 0.002, min_intervals: int = 20, min_correlation: float = 0.6,
                   z_margin: float = 5.0, max_std_error_s: float = 0.2,
                   max_rate_radps: float = 1.0, peak_periods: float = 5.0) -> OffsetEstimate:
    """The shift ``d`` with the MTi's heading at ``t`` matching the reference's at ``t + d`` (module
    docstring). ``ref_ok``: the reference samples whose heading is meaningful (a course at speed)."""
    t = np.asarray(mti_t_s, dtype=float)
    keep = np.concatenate(([True], np.diff(t) > 0))  # the driver's timeline may step back on a clock jump
    t = t[keep]
    psi = np.unwrap(np.asarray(mti_heading_rad, dtype=float)[keep])
    u = np.asarray(ref_t_s, dtype=float)
    h = np.asarray(ref_heading_rad, dtype=float)
    ok = np.isfinite(u) & np.isfinite(h) & (np.ones(len(u), bool) if ref_ok is None else np.asarray(ref_ok, bool))
    if len(t) < 2 or len(u) < 2:
        raise OffsetError(f"{source}: too short to estimate the offset ({len(t)} MTi samples, {len(u)} reference)")
    # the reference intervals: both ends usable, not across a gap, a plausible turn rate
    du = np.diff(u)
    dh = _wrap(np.diff(h))
    nominal = float(np.median(du[du > 0])) if np.any(du > 0) else math.nan
    use = ok[:-1] & ok[1:] & (du > 0) & (du <= 1.5 * nominal) & (np.abs(dh) <= max_rate_radps * du)
    k = np.flatnonzero(use)
    if len(k) < min_intervals:
        raise OffsetError(f"{source}: {len(k)} usable intervals (both ends valid, at speed, no gap), "
                          f"{min_intervals} needed to estimate the offset")
    ua, ub, y = u[k], u[k + 1], dh[k]
    if float(np.std(y)) < 1e-3 * nominal:
        raise OffsetError(f"{source}: the reference heading hardly turns (rate sd {np.std(y) / nominal:.2g} rad/s): "
                          "the offset cannot be found without turns; give offset_s")

    # coarse: every shift by FFT on a grid of grid_s
    g = grid_s
    tau = np.arange(t[0], t[-1] - nominal, g)  # MTi grid: increments over the nominal interval
    m = np.interp(tau + nominal, t, psi) - np.interp(tau, t, psi)
    gap = np.diff(t) > mti_max_gap_s
    idx = np.searchsorted(t, np.concatenate((tau, tau + nominal)), side="right") - 1
    idx = np.clip(idx, 0, len(t) - 2)
    in_gap = gap[idx].reshape(2, -1).any(axis=0)
    v = (~in_gap).astype(float)
    if not np.any(v) or float(np.std(m[v > 0])) < 1e-3 * nominal:
        raise OffsetError(f"{source}: the MTi's heading hardly turns: the offset cannot be found without turns; "
                          "give offset_s")
    j = np.rint((ua - ua[0]) / g).astype(int)
    nom = np.abs((ub - ua) - nominal) <= 0.1 * nominal  # the FFT pass takes the nominal intervals
    w = np.zeros(j[-1] + 1)
    yw = np.zeros_like(w)
    w[j[nom]] = 1.0
    yw[j[nom]] = y[nom]
    vm = v * m
    from scipy.signal import correlate, correlation_lags  # scipy: only for an estimate (hrc-auv import's load)

    def xc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return correlate(a, b, mode="full", method="fft")

    n = xc(w, v)
    sy, syy = xc(yw, v), xc(yw * yw, v)
    sx, sxx = xc(w, vm), xc(w, vm * m)
    sxy = xc(yw, vm)
    lags = correlation_lags(len(w), len(v), mode="full")
    shifts = ua[0] - tau[0] + lags * g  # reference UTC - MTi time of a pair
    enough = n >= max(min_intervals, 0.5 * float(n.max()))
    with np.errstate(invalid="ignore", divide="ignore"):
        cov = sxy - sx * sy / n
        r = cov / np.sqrt((sxx - sx * sx / n) * (syy - sy * sy / n))
    r = np.where(enough & np.isfinite(r), r, -np.inf)
    best = int(np.argmax(r))
    r_best = float(r[best])
    searched = (float(shifts[enough].min()), float(shifts[enough].max()))
    if not math.isfinite(r_best):
        raise OffsetError(f"{source}: the recordings do not overlap by {min_intervals} intervals in turns at any "
                          "offset")
    lo, hi = best, best  # the main lobe: over half the peak, then on down its flanks to the first rise
    while lo > 0 and (r[lo - 1] >= 0.5 * r_best or r[lo - 1] <= r[lo]):
        lo -= 1
    while hi < len(r) - 1 and (r[hi + 1] >= 0.5 * r_best or r[hi + 1] <= r[hi]):
        hi += 1
    away = np.ones(len(r), bool)
    away[lo:hi + 1] = False
    runner = float(r[away & enough].max()) if np.any(away & enough) else -1.0

    # fine: exact interval ends around the coarse peak
    def x_at(d: float) -> np.ndarray:
        return np.interp(ub - d, t, psi) - np.interp(ua - d, t, psi)

    inside = (ua - shifts[best] - fine_half_width_s >= t[0]) & (ub - shifts[best] + fine_half_width_s <= t[-1])
    ia = np.clip(np.searchsorted(t, ua - shifts[best], side="right") - 1, 0, len(t) - 2)
    ib = np.clip(np.searchsorted(t, ub - shifts[best], side="right") - 1, 0, len(t) - 2)
    sel = inside & ~gap[ia] & ~gap[ib]
    ua, ub, y = ua[sel], ub[sel], y[sel]
    if len(y) < min_intervals:
        raise OffsetError(f"{source}: {len(y)} intervals within the MTi's samples at the best offset, "
                          f"{min_intervals} needed")
    ds = shifts[best] + np.arange(-fine_half_width_s, fine_half_width_s + fine_step_s / 2, fine_step_s)
    rs = np.array([_corr(x_at(float(d)), y) for d in ds])
    d_hat = _peak(ds, rs, max(peak_periods * float(np.median(np.diff(t))), 3.0 * fine_step_s))
    x = x_at(d_hat)
    r_fine = _corr(x, y)
    # the least-squares fit dh = a dpsi + b, and d's standard error from the residuals
    A = np.column_stack((x, np.ones_like(x)))
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    resid = y - A @ coef
    eps = 0.005
    jac = coef[0] * (x_at(d_hat + eps) - x_at(d_hat - eps)) / (2 * eps)
    jac = jac - jac.mean()
    dof = max(len(y) - 3, 1)
    sj = float(jac @ jac)
    se = math.sqrt(float(resid @ resid) / dof / sj) if sj > 0 else math.inf
    est = OffsetEstimate(shift_s=d_hat, std_error_s=se, correlation=r_fine, runner_up=runner, intervals=len(y),
                         source=source, searched_s=searched)
    if r_fine < min_correlation:
        raise OffsetError(f"{source}: no clear correlation of the MTi's heading with the reference at any offset "
                          f"(best {r_fine:.2f} at {d_hat:.3f} s, {min_correlation:.2f} needed): give offset_s")
    margin = z_margin * math.sqrt(2.0 / max(len(y) - 3, 1))
    if math.atanh(min(r_best, 0.999999)) - math.atanh(min(max(runner, 0.0), 0.999999)) < margin:
        raise OffsetError(f"{source}: the correlation is ambiguous: {r_best:.2f} at {shifts[best]:.2f} s, "
                          f"{runner:.2f} at another peak (a repeated pattern?): "
                          "give offset_s")
    if se > max_std_error_s:
        raise OffsetError(f"{source}: offset {d_hat:.3f} s with a standard error of {se:.3f} s, over "
                          f"{max_std_error_s:g} s (too few turns?): give offset_s")
    return est
