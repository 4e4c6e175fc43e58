"""Navigation accuracy against truth, per strategy: errors over time, final, RMS, CEP, current errors.

Definitions (horizontal error ``e_k = |p_est,k - p_true,k|`` on the samples given, all equally weighted):

- final error ``e_N``; as a percentage of the distance travelled (truth path length over ground);
- RMS ``sqrt(mean e_k^2)``; max;
- CEP50 and CEP95: the radii holding 50 % and 95 % of the error samples (empirical quantiles of ``e_k``);
- current: speed error ``V_c,est - V_c,true`` and direction error ``ssa(beta_est - beta_true)``, final and RMS,
  the mean estimated speed over the second half of the run (the S4 goal: within 2 %), and the settling
  time: the first time after which the speed estimate stays within a tolerance of the truth.
  Samples where a strategy has no current estimate (NaN) are left out; all NaN gives NaN.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


def horizontal_error_m(est_north_m: np.ndarray, est_east_m: np.ndarray, true_north_m: np.ndarray,
                       true_east_m: np.ndarray) -> np.ndarray:
    """``|p_est - p_true|`` per sample."""
    return np.hypot(np.asarray(est_north_m, float) - true_north_m, np.asarray(est_east_m, float) - true_east_m)


def distance_travelled_m(north_m: np.ndarray, east_m: np.ndarray) -> float:
    return float(np.sum(np.hypot(np.diff(north_m), np.diff(east_m))))


def wrap_rad(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a, float) + math.pi) % (2.0 * math.pi) - math.pi


def settling_time_s(t_s: np.ndarray, est: np.ndarray, truth: np.ndarray, tol_frac: float) -> float:
    """First time after which ``|est - truth| <= tol_frac |truth|`` holds to the end (inf: never)."""
    t_s, est, truth = (np.asarray(a, float) for a in (t_s, est, truth))
    ok = np.abs(est - truth) <= tol_frac * np.abs(truth)
    if not ok.size or not ok[-1]:
        return math.inf
    bad = np.flatnonzero(~ok)
    return float(t_s[0] if bad.size == 0 else t_s[bad[-1] + 1])


@dataclass(frozen=True, slots=True)
class StrategyMetrics:
    strategy: str
    samples: int
    duration_s: float
    distance_m: float
    final_error_m: float
    final_error_pct_distance: float
    rms_error_m: float
    max_error_m: float
    cep50_m: float
    cep95_m: float
    current_speed_error_final_mps: float
    current_speed_error_rms_mps: float
    current_speed_mean_second_half_mps: float
    current_speed_true_mean_second_half_mps: float
    current_dir_error_final_deg: float
    current_dir_error_rms_deg: float
    current_speed_settling_10pct_s: float
    # the first time within 10 % (S4's 10 % goal read the lenient way; the settling above is the strict one)
    current_speed_first_10pct_s: float = math.nan

    def to_dict(self) -> dict[str, float | int | str | None]:
        """JSON-ready (non-finite numbers become None)."""
        out: dict[str, float | int | str | None] = {}
        for k, v in asdict(self).items():
            out[k] = None if isinstance(v, float) and not math.isfinite(v) else v
        return out


def _nan_rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def _last_finite(x: np.ndarray) -> float:
    f = np.flatnonzero(np.isfinite(x))
    return float(x[f[-1]]) if f.size else math.nan


def strategy_metrics(strategy: str, t_s: np.ndarray, est_north_m: np.ndarray, est_east_m: np.ndarray,
                     true_north_m: np.ndarray, true_east_m: np.ndarray,
                     est_current_speed_mps: np.ndarray | None = None, est_current_dir_rad: np.ndarray | None = None,
                     true_current_speed_mps: np.ndarray | None = None,
                     true_current_dir_rad: np.ndarray | None = None) -> StrategyMetrics:
    """All the figures of one strategy against the truth sampled at the same times."""
    t = np.asarray(t_s, float)
    arrays = [np.asarray(a, float) for a in (est_north_m, est_east_m, true_north_m, true_east_m)]
    n = t.size
    if n == 0:
        raise ValueError(f"{strategy}: no samples to evaluate")
    for name, a in zip(("est_north_m", "est_east_m", "true_north_m", "true_east_m"), arrays, strict=True):
        if a.shape != t.shape:
            raise ValueError(f"{strategy}: {name} has shape {a.shape}, t_s has {t.shape}")
    en, ee, tn, te = arrays
    err = horizontal_error_m(en, ee, tn, te)
    dist = distance_travelled_m(tn, te)
    finite = err[np.isfinite(err)]
    nan = math.nan
    cs_err_final = cs_err_rms = cs_mean = cs_true_mean = cd_final = cd_rms = settle = first = nan
    if est_current_speed_mps is not None and true_current_speed_mps is not None:
        cs = np.asarray(est_current_speed_mps, float)
        ct = np.asarray(true_current_speed_mps, float)
        d = cs - ct
        cs_err_final = _last_finite(d)
        cs_err_rms = _nan_rms(d)
        half = slice(n // 2, None)
        sec = cs[half][np.isfinite(cs[half])]
        cs_mean = float(np.mean(sec)) if sec.size else nan
        cs_true_mean = float(np.mean(ct[half]))
        if np.all(np.isfinite(cs)):
            settle = settling_time_s(t - t[0], cs, ct, 0.10)
            within = np.flatnonzero(np.abs(cs - ct) <= 0.10 * np.abs(ct))
            first = float(t[within[0]] - t[0]) if within.size else math.inf
    if est_current_dir_rad is not None and true_current_dir_rad is not None:
        dd = np.degrees(wrap_rad(np.asarray(est_current_dir_rad, float) - np.asarray(true_current_dir_rad, float)))
        cd_final = _last_finite(dd)
        cd_rms = _nan_rms(dd)
    return StrategyMetrics(
        strategy=strategy, samples=n, duration_s=float(t[-1] - t[0]), distance_m=dist,
        final_error_m=float(err[-1]),
        final_error_pct_distance=100.0 * float(err[-1]) / dist if dist > 0.0 else nan,
        rms_error_m=float(np.sqrt(np.mean(finite**2))) if finite.size else nan,
        max_error_m=float(finite.max()) if finite.size else nan,
        cep50_m=float(np.quantile(finite, 0.50)) if finite.size else nan,
        cep95_m=float(np.quantile(finite, 0.95)) if finite.size else nan,
        current_speed_error_final_mps=cs_err_final, current_speed_error_rms_mps=cs_err_rms,
        current_speed_mean_second_half_mps=cs_mean, current_speed_true_mean_second_half_mps=cs_true_mean,
        current_dir_error_final_deg=cd_final, current_dir_error_rms_deg=cd_rms,
        current_speed_settling_10pct_s=settle, current_speed_first_10pct_s=first,
    )


_TABLE_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("final m", "final_error_m", "{:.1f}"),
    ("% dist", "final_error_pct_distance", "{:.2f}"),
    ("RMS m", "rms_error_m", "{:.1f}"),
    ("CEP50 m", "cep50_m", "{:.1f}"),
    ("CEP95 m", "cep95_m", "{:.1f}"),
    ("max m", "max_error_m", "{:.1f}"),
    ("Vc err m/s", "current_speed_error_final_mps", "{:+.4f}"),
    ("Vc 2nd half", "current_speed_mean_second_half_mps", "{:.4f}"),
    ("Vc 10% s", "current_speed_settling_10pct_s", "{:.0f}"),
    ("dir err deg", "current_dir_error_final_deg", "{:+.1f}"),
)


def metrics_table(metrics: list[StrategyMetrics]) -> str:
    """A plain-text table, one row per strategy (``-`` where a figure does not apply)."""
    head = ["strategy"] + [c[0] for c in _TABLE_COLUMNS]
    rows = [head]
    for m in metrics:
        row = [m.strategy]
        for _, attr, fmt in _TABLE_COLUMNS:
            v = getattr(m, attr)
            row.append(fmt.format(v) if isinstance(v, float) and math.isfinite(v) else "-")
        rows.append(row)
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True)))
             for r in rows]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------------
# Consistency: the normalised estimation error squared (NEES) against its chi-square band
# --------------------------------------------------------------------------------------------------


def position_nees(est_north_m: np.ndarray, est_east_m: np.ndarray, true_north_m: np.ndarray,
                  true_east_m: np.ndarray, var_north_m2: np.ndarray, var_east_m2: np.ndarray,
                  cov_ne_m2: np.ndarray | None = None) -> np.ndarray:
    """``e^T P^-1 e`` of the horizontal position per sample (2 degrees of freedom; NaN where P is not
    positive definite). A consistent filter's NEES averages 2 over time and over runs."""
    en = np.asarray(est_north_m, float) - np.asarray(true_north_m, float)
    ee = np.asarray(est_east_m, float) - np.asarray(true_east_m, float)
    a, d = np.asarray(var_north_m2, float), np.asarray(var_east_m2, float)
    b = np.zeros_like(a) if cov_ne_m2 is None else np.asarray(cov_ne_m2, float)
    det = a * d - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        out = (d * en * en - 2.0 * b * en * ee + a * ee * ee) / det
    out[~(det > 0.0) | ~(a > 0.0)] = math.nan
    return out


def nees_band(dof: int, runs: int, confidence: float = 0.95) -> tuple[float, float]:
    """The two-sided ``confidence`` band of the NEES averaged over ``runs`` independent runs:
    ``runs * mean ~ chi2(dof * runs)`` (Bar-Shalom, Li, Kirubarajan 2001, section 5.4)."""
    from scipy.stats import chi2  # scipy.stats takes about a second to load: only for the NEES band

    k = dof * runs
    lo, hi = chi2.ppf([(1.0 - confidence) / 2.0, (1.0 + confidence) / 2.0], k)
    return float(lo) / runs, float(hi) / runs
