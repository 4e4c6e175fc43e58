"""What an ideal estimator of the current speed could reach on a run's trajectory (S4's goals).

S4 asks the MA-INS for the current speed within 10 % of the truth in 60 s and a second-half mean within 2 %.
Whether the simulated sensors carry that much information is a question about the sensors, not the filter, and
this module answers it with an estimator that is better than any a vehicle can run:

- it knows the water-relative velocity exactly (the truth's ``ur``, ``vr`` turned by the true heading: no
  model error at all) and the current's direction ``beta_c`` exactly (or, with ``cross_current_std_mps``, not:
  a current across ``beta_c`` as a random walk from that std, as the MA-INS's error states carry it);
- it knows the error models exactly: the AHRS heading's first-order Gauss-Markov error (0.3 deg over
  300 s), the GPS's per-axis error (its correlated share a Gauss-Markov of ``correlation_time_s``, the rest
  white), the current speed as its unknown mean plus the simulator's Gauss-Markov wander;
- it observes each GPS fix against dead reckoning on the AHRS heading, once a second, as the run had them,
  and every second the AHRS's heading against the gyro's integral (the gyro's in-run bias a Gauss-Markov, its
  white noise and the AHRS's white heading noise averaged over the second): what the vehicle has to see a slow
  heading error with. The accelerometers are left out: they cannot see a steady current.

Linear and Gaussian, so the Kalman filter on these error states is the best causal estimator. What the vehicle
has and this estimator does not (the deviation curve's residual after its calibration, the model's error in the
water velocity) only makes the vehicle's task harder: the figures are a bound from below on its errors.
Its covariance gives the current's std at any time; the goals ("first within 10 %", "second-half mean within
2 %") are not Gaussian functionals, so they are counted over Monte Carlo draws of the errors on the same
trajectory (the gains are the same for every draw, so the draws run as one array).
The MA-INS cannot do better than this; when the bound itself misses a goal often, the goal asks for more than
the sensors give.

A seed's MA-INS error is one draw; ``ideal_on_run_errors`` runs the same estimator once on that seed's own errors
(its fixes, its AHRS heading error with the deviation curve taken out: ``run_heading_error_rad``), which says what
the seed allowed (``hrc-auv evaluate S4``'s ``ideal-own`` rows).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from app.config import Config
from app.nav.heading_cal import basis
from app.nav.metrics import wrap_rad

# the error states of the ideal estimator: position (truth less dead reckoning), the current's mean and wander, the
# AHRS heading error, the GPS error, the gyro-integrated heading's error and the gyro's bias
# and, when beta_c is not taken as known, the current across it (towards beta_c + 90 deg)
DN, DE, VBAR, VGM, EPSI, GN, GE, HG, BG, VX = range(10)
N_STATE = 10
DT_S = 1.0  # the GPS's period: the estimator runs at its fixes
DRAWS = 1000  # Monte Carlo draws per trajectory (the probabilities to about +-0.015)


@dataclass(frozen=True)
class CurrentBound:
    """The ideal estimator's figures on one trajectory (fractions of the true mean speed)."""

    std_60s_frac: float  # its std of the current speed at 60 s
    # the RMS of its error at 60 s over the draws: equals the above (the self-check), since the start's error
    # (the truth's mean less the start) is one of the start's stds when started as S4 is, 0.1 off with std 0.1
    err_rms_60s_frac: float
    std_2nd_half_frac: float  # its std averaged over the second half
    mean_err_std_2nd_half_frac: float  # std over the draws of the second half's mean error
    p_first_within: float  # share of draws within 10 % of the truth at or before 60 s
    p_mean_within: float  # share of draws with the second half's mean within 2 %
    p_both: float  # share of draws meeting both
    draws: int

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


def _ned_water_velocity(heading_rad: np.ndarray, ur_mps: np.ndarray, vr_mps: np.ndarray) -> np.ndarray:
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    return np.stack([c * ur_mps - s * vr_mps, s * ur_mps + c * vr_mps])


def _grid(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The estimator's times, every ``DT_S`` over ``t_s``, and the index of the sample at or after each."""
    grid = np.arange(t_s[0], t_s[-1] + 1e-9, DT_S)
    return grid, np.clip(np.searchsorted(t_s, grid), 0, t_s.size - 1)


def _update(xh: np.ndarray, P: np.ndarray, H: np.ndarray, y: np.ndarray, r_var: float) -> tuple[np.ndarray, np.ndarray]:
    """Kalman update of every draw's estimate (one gain: the covariance is the draws' common one), Joseph form."""
    S = H @ P @ H.T + r_var * np.eye(H.shape[0])
    K = np.linalg.solve(S, H @ P).T
    IKH = np.eye(P.shape[0]) - K @ H
    return xh + K @ (y - H @ xh), IKH @ P @ IKH.T + r_var * K @ K.T


@dataclass(frozen=True)
class _Model:
    """The ideal estimator's error-state model (module docstring), at its step ``DT_S``; ``F``'s heading-error
    columns on the position rows are the caller's, step by step (they follow the water velocity)."""

    F: np.ndarray
    Qd: np.ndarray  # the estimator's process noise
    q_truth: np.ndarray  # the truth's (no current across beta_c)
    P0: np.ndarray
    H: np.ndarray  # a fix: position error plus the GPS's correlated error
    Hh: np.ndarray  # the AHRS less the gyro's integral
    r_var: float  # a fix's white variance per axis
    h_var: float  # the AHRS-less-gyro row's
    e_var: float
    g_var: float
    v_var: float
    b_var: float


def _model(cfg: Config, beta_c_rad: float, vc0_std_mps: float, cross_current_std_mps: float) -> _Model:
    ahrs, gps, cur = cfg.sensors.ahrs, cfg.sensors.gps, cfg.environment.current
    bn, be = math.cos(beta_c_rad), math.sin(beta_c_rad)
    e_var = math.radians(ahrs.heading_gm_rms_deg) ** 2
    a_e = math.exp(-DT_S / ahrs.heading_gm_time_s)
    g_var = gps.correlated_fraction * gps.horizontal_variance_m2
    a_g = math.exp(-DT_S / gps.correlation_time_s)
    r_var = max((1.0 - gps.correlated_fraction) * gps.horizontal_variance_m2, 1e-6)
    v_var = cur.gauss_markov_sigma_mps**2
    a_v = math.exp(-DT_S * cur.gauss_markov_mu_per_s)
    b_var = math.radians(ahrs.gyro_bias_instability_degph / 3600.0) ** 2
    a_b = math.exp(-DT_S / ahrs.gyro_bias_time_s)
    # the AHRS against the gyro over one second: the AHRS's white heading noise averaged over its samples, the
    # gyro's angle random walk over the second
    h_var = max(math.radians(ahrs.heading_white_deg) ** 2 / (ahrs.rate_hz * DT_S), 1e-12)
    q = np.zeros(N_STATE)
    q[VGM] = (1.0 - a_v**2) * v_var
    q[EPSI] = (1.0 - a_e**2) * e_var
    q[GN] = q[GE] = (1.0 - a_g**2) * g_var
    q[HG] = math.radians(ahrs.gyro_noise_degps_rthz) ** 2 * DT_S
    q[BG] = (1.0 - a_b**2) * b_var
    q_truth = q.copy()
    if cross_current_std_mps > 0.0:  # the estimator's: it lets the current across wander as the speed does
        q[VX] = q[VGM]
    # the gyro's integral starts at the AHRS heading: its error is the AHRS's then
    P = np.diag([1e-4, 1e-4, vc0_std_mps**2, v_var, e_var, g_var, g_var, 0.0, b_var, cross_current_std_mps**2])
    P[HG, HG] = P[EPSI, EPSI] = P[HG, EPSI] = P[EPSI, HG] = e_var
    H = np.zeros((2, N_STATE))
    H[0, DN] = H[0, GN] = H[1, DE] = H[1, GE] = 1.0
    Hh = np.zeros((1, N_STATE))  # AHRS less gyro integral: e - h
    Hh[0, EPSI], Hh[0, HG] = 1.0, -1.0
    F = np.eye(N_STATE)
    F[VGM, VGM], F[EPSI, EPSI], F[GN, GN], F[GE, GE], F[BG, BG] = a_v, a_e, a_g, a_g, a_b
    F[HG, BG] = DT_S
    # the current moves the position error along beta_c (and, when a state, across it); constant over the run
    F[DN, VBAR] = F[DN, VGM] = DT_S * bn
    F[DE, VBAR] = F[DE, VGM] = DT_S * be
    F[DN, VX], F[DE, VX] = -DT_S * be, DT_S * bn
    return _Model(F=F, Qd=np.diag(q), q_truth=q_truth, P0=P, H=H, Hh=Hh, r_var=r_var, h_var=h_var, e_var=e_var,
                  g_var=g_var, v_var=v_var, b_var=b_var)


def ideal_current_bound(cfg: Config, t_s: np.ndarray, heading_rad: np.ndarray, ur_mps: np.ndarray,
                        vr_mps: np.ndarray, gps_t_s: np.ndarray, *, beta_c_rad: float, vc_mean_mps: float,
                        vc0_mps: float, vc0_std_mps: float, first_within_s: float, within_frac: float,
                        mean_within_frac: float, draws: int = DRAWS, seed: int = 0,
                        cross_current_std_mps: float = 0.0) -> CurrentBound:
    """The ideal estimator (module docstring) over the truth ``t_s``, ``heading_rad``, ``ur_mps``, ``vr_mps`` (any
    rate; sampled each ``DT_S``), with fixes in the seconds of ``gps_t_s``. The truth of each draw: the mean
    ``vc_mean_mps`` plus the simulator's wander, none across ``beta_c``; the estimator starts at ``vc0_mps`` with
    std ``vc0_std_mps`` (and at no current across ``beta_c`` with std ``cross_current_std_mps``, 0: known)."""
    if t_s.size < 2 or draws < 2:
        raise ValueError("ideal_current_bound: at least two samples and two draws")
    grid, idx = _grid(t_s)
    w = _ned_water_velocity(heading_rad[idx], ur_mps[idx], vr_mps[idx])
    fix = np.zeros(grid.size, bool)
    fix[np.clip(np.searchsorted(grid, np.asarray(gps_t_s, float) - 0.5 * DT_S), 0, grid.size - 1)] = True
    m = _model(cfg, beta_c_rad, vc0_std_mps, cross_current_std_mps)
    F, P, Qd, H, Hh, r_var, h_var = m.F, m.P0, m.Qd, m.H, m.Hh, m.r_var, m.h_var
    sq = np.sqrt(m.q_truth)  # the truth's driving noise: the water does not flow across beta_c

    rng = np.random.default_rng(seed)
    x = np.zeros((N_STATE, draws))  # the truth of each draw
    x[VBAR] = vc_mean_mps
    x[VGM] = math.sqrt(m.v_var) * rng.standard_normal(draws)
    x[EPSI] = math.sqrt(m.e_var) * rng.standard_normal(draws)
    x[GN:GE + 1] = math.sqrt(m.g_var) * rng.standard_normal((2, draws))
    x[BG] = math.sqrt(m.b_var) * rng.standard_normal(draws)
    x[HG] = x[EPSI]  # the gyro's integral starts at the AHRS heading: its error is the AHRS's then
    xh = np.zeros((N_STATE, draws))
    xh[VBAR] = vc0_mps
    est = np.empty((grid.size, draws))
    tru = np.empty((grid.size, draws))
    std = np.empty(grid.size)
    for k in range(grid.size):
        if k > 0:
            # the position error (truth less the dead reckoning on the AHRS heading) grows with the current and
            # with the heading error turning the water velocity: d/dt dp = V_c b - J w e, J w = [-w_E, w_N]
            F[DN, EPSI] = DT_S * w[1, k - 1]
            F[DE, EPSI] = -DT_S * w[0, k - 1]
            x = F @ x + sq[:, None] * rng.standard_normal((N_STATE, draws))
            xh = F @ xh
            P = F @ P @ F.T + Qd
            xh, P = _update(xh, P, Hh, Hh @ x + math.sqrt(h_var) * rng.standard_normal((1, draws)), h_var)
        if fix[k]:
            xh, P = _update(xh, P, H, H @ x + math.sqrt(r_var) * rng.standard_normal((2, draws)), r_var)
        est[k] = xh[VBAR] + xh[VGM]
        tru[k] = x[VBAR] + x[VGM]
        std[k] = math.sqrt(P[VBAR, VBAR] + P[VGM, VGM] + 2.0 * P[VBAR, VGM])
    half = grid.size // 2
    mean_err = est[half:].mean(0) / tru[half:].mean(0) - 1.0
    early = grid - grid[0] <= first_within_s
    first_ok = (np.abs(est[early] - tru[early]) <= within_frac * np.abs(tru[early])).any(0)
    mean_ok = np.abs(mean_err) <= mean_within_frac
    k60 = min(round(first_within_s / DT_S), grid.size - 1)
    return CurrentBound(std_60s_frac=float(std[k60] / vc_mean_mps),
                        err_rms_60s_frac=float(np.sqrt(np.mean((est[k60] - tru[k60]) ** 2)) / vc_mean_mps),
                        std_2nd_half_frac=float(std[half:].mean() / vc_mean_mps),
                        mean_err_std_2nd_half_frac=float(mean_err.std()), p_first_within=float(first_ok.mean()),
                        p_mean_within=float(mean_ok.mean()), p_both=float((first_ok & mean_ok).mean()), draws=draws)


@dataclass(frozen=True)
class RunIdeal:
    """The ideal estimator run once, on one run's own errors (fractions of the truth's mean speed)."""

    mean_err_2nd_half_frac: float  # the second half's mean estimate against the truth's mean there, less 1
    first_within_s: float  # first time within ``within_frac`` of the truth (NaN: never)

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def ideal_on_run_errors(cfg: Config, t_s: np.ndarray, heading_rad: np.ndarray, heading_err_rad: np.ndarray,
                        ur_mps: np.ndarray, vr_mps: np.ndarray, start_ne_m: tuple[float, float],
                        fix_t_s: np.ndarray, fix_ne_m: np.ndarray, vc_true_mps: np.ndarray, *, beta_c_rad: float,
                        vc0_mps: float, vc0_std_mps: float, within_frac: float,
                        cross_current_std_mps: float = 0.0) -> RunIdeal:
    """The same ideal estimator on the errors a run actually had, not on draws of them: the run's own fixes
    ``fix_ne_m`` (N x 2, at ``fix_t_s``) against dead reckoning from ``start_ne_m`` on the true water velocity
    turned by the true heading plus ``heading_err_rad`` (the AHRS's error once its deviation curve is taken out,
    which this estimator knows exactly), at the run's own rate. The AHRS-against-gyro row is left out: it moves
    the bound by under 0.1 point on S4 (its gyro's angle random walk, 0.5 deg over 300 s, is wider than the
    heading error it would see). What a seed's MA-INS error is to be read against: the Monte Carlo bound gives
    the spread over seeds, this the figure the seed's own errors allowed."""
    if t_s.size < 2:
        raise ValueError("ideal_on_run_errors: at least two samples")
    dt = np.diff(t_s, append=t_s[-1])
    w_run = _ned_water_velocity(heading_rad + heading_err_rad, ur_mps, vr_mps)
    dr_n = start_ne_m[0] + np.concatenate(([0.0], np.cumsum(w_run[0, :-1] * dt[:-1])))
    dr_e = start_ne_m[1] + np.concatenate(([0.0], np.cumsum(w_run[1, :-1] * dt[:-1])))
    grid, idx = _grid(t_s)
    w = w_run[:, idx]
    y_at: dict[int, np.ndarray] = {}
    for ft, (fn, fe) in zip(np.asarray(fix_t_s, float), np.asarray(fix_ne_m, float), strict=True):
        k = int(np.clip(np.searchsorted(grid, ft - 0.5 * DT_S), 0, grid.size - 1))
        j = int(np.clip(np.searchsorted(t_s, ft), 0, t_s.size - 1))
        y_at[k] = np.array([[fn - dr_n[j]], [fe - dr_e[j]]])
    m = _model(cfg, beta_c_rad, vc0_std_mps, cross_current_std_mps)
    F, P = m.F, m.P0
    xh = np.zeros((N_STATE, 1))
    xh[VBAR] = vc0_mps
    est = np.empty(grid.size)
    for k in range(grid.size):
        if k > 0:
            F[DN, EPSI] = DT_S * w[1, k - 1]
            F[DE, EPSI] = -DT_S * w[0, k - 1]
            xh = F @ xh
            P = F @ P @ F.T + m.Qd
        if k in y_at:
            xh, P = _update(xh, P, m.H, y_at[k], m.r_var)
        est[k] = xh[VBAR, 0] + xh[VGM, 0]
    tv = np.asarray(vc_true_mps, float)[idx]
    half = grid.size // 2
    within = np.flatnonzero(np.abs(est - tv) <= within_frac * np.abs(tv))
    return RunIdeal(mean_err_2nd_half_frac=float(est[half:].mean() / tv[half:].mean() - 1.0),
                    first_within_s=float(grid[within[0]] - grid[0]) if within.size else math.nan)


def run_heading_error_rad(heading_meas_rad: np.ndarray, heading_rad: np.ndarray, wave_heading_rad: np.ndarray,
                          deviation_coeffs_rad: np.ndarray) -> np.ndarray:
    """The AHRS's heading error of a simulated run once its deviation curve and the waves' heading are taken
    out (sim/sensors.py ``AhrsModel.sample``): its Gauss-Markov and white parts, what the ideal estimator
    models."""
    dev = basis(heading_rad) @ np.asarray(deviation_coeffs_rad, float)
    return wrap_rad(heading_meas_rad - heading_rad - wave_heading_rad - dev)
