"""Sea-current identification from the circle manoeuvre (the paper's method): circumcentres of sliding circles.

With a constant rudder and shaft speed the vehicle turns at a constant rate relative to the water; an
irrotational current ``v_c`` constant in NED carries the whole circle, so the ground track is

    p(t) = c0 + v_c t + R (cos theta(t), sin theta(t)),      theta_dot = const,

and the circle's centre moves on the line ``c(t) = c0 + v_c t``. From positions ``p`` (north, east)
on a timeline ``t``:

1. Triplets ``(p(t_i), p(t_i + dt), p(t_i + 2 dt))`` are taken every ``centre_step_s``, ``dt`` the
   spacing (paper: 10-20 s), each from the samples nearest to the target times (no interpolation;
   a triplet whose samples miss the targets by more than half the median sample period, a gap, is
   skipped). Each triplet's circumcentre ``c_i`` is placed at the middle sample's time.
2. Near-collinear triplets are rejected with the triangle's shape factor
   ``q = 4 sqrt(3) K / (a^2 + b^2 + c^2)`` (K the area, a, b, c the sides): 1 for an equilateral
   triangle, 0 for collinear or coincident points, independent of scale. The circumcentre's error
   grows like ``1/q`` as the points line up, and ``q`` also catches triplets that span nearly a whole
   turn (points almost coincide). Rejected when ``q < min_shape``.
3. (i) The paper: a least-squares line through the centres. Orthogonal (total) least squares, the
   principal axis of the centres, so a current towards north (a vertical line in north-east) is as
   well posed as any other; oriented by time (the projection of the centres on it increases with
   time); ``beta_c`` is its direction clockwise from north.
4. (ii) Beyond the paper: the regression ``c(t) = c0 + v_c t`` by Huber IRLS on the 2D residual
   norm (scale from the median residual with the Rayleigh law, threshold ``huber_k`` sigma), giving
   ``V_c = |v_c|`` and ``beta_c = atan2(v_e, v_n)``. Three points of a trochoid have a circumcentre
   that is not the moving centre: it wobbles with the turn phase and biases a fit over a non-integer
   number of turns (about 0.4 deg on noise-free circles). So the fit is iterated on drift-corrected
   positions ``p(t) - v_c (t - t_ref)``, which are a circle when ``v_c`` is right: their centres then
   have no slope, and the slope left is the correction to ``v_c``.

Standard errors. Successive centres share points and GPS errors are correlated over tens of seconds,
so the centres' residuals are far from independent, and a residual-based sandwich (HAC) estimate is
badly biased low on a manoeuvre only a few correlation times long (it was 2.5 times too small on
400 s circles). Instead the estimator is linearised in the position errors: each centre through its
circumcentre Jacobian (central differences), the Huber weights held fixed, and the drift-corrected
fixed point through its implicit derivative. The position errors are modelled as white plus a
first-order Gauss-Markov process, identical and independent on both axes, fitted to the variogram
of the position residuals about the fitted sliding circle. ``beta_c``'s and ``V_c``'s errors follow
from the 2x2 covariance of ``v_c`` to first order. They are as good as that noise model: on synthetic
circles with the sensor model's GPS error the errors over their standard errors had a spread of 1.2 on
400 s and 0.8-0.9 on 1200 s (40 seeds each); for an INS, whose error is not of that form, approximate.

The input is agnostic to the source (GPS fixes, INS positions). For measured-minus-modelled
positions (a VDNM run with the same commands and no current, ``model_residual_positions``) the
circle cancels: the residual *is* the centre track, so ``identify_current_from_residual`` regresses
it directly (no circumcentres), with the same result type.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.config import CurrentIdConfig

# median of the Rayleigh law in units of its sigma: sqrt(2 ln 2)
_RAYLEIGH_MEDIAN = math.sqrt(2.0 * math.log(2.0))


class CurrentIdError(ValueError):
    """The positions cannot identify a current: too short, too few valid centres, not a turning path."""


@dataclass(frozen=True, slots=True)
class NoiseModel:
    """Position error per axis: white plus first-order Gauss-Markov, fitted to the residuals."""

    white_var_m2: float
    gm_var_m2: float
    gm_time_s: float

    def apply(self, t: np.ndarray, u: np.ndarray) -> np.ndarray:
        """K u for the covariance K_ij = gm exp(-|t_i - t_j| / tau) + white delta_ij; u (n, k)."""
        out = self.white_var_m2 * u
        if self.gm_var_m2 <= 0.0 or t.size == 0:
            return out
        dts = np.diff(t)
        if dts.size and np.allclose(dts, dts[0], rtol=1e-9, atol=0.0):
            from scipy.signal import lfilter  # scipy: not at import (the app, hrc-auv import: a second's load)

            a = math.exp(-dts[0] / self.gm_time_s)
            fwd = lfilter([1.0], [1.0, -a], u, axis=0)
            bwd = lfilter([1.0], [1.0, -a], u[::-1], axis=0)[::-1]
        else:
            a_k = np.exp(-dts / self.gm_time_s)
            fwd = np.empty_like(u)
            bwd = np.empty_like(u)
            fwd[0] = u[0]
            for k in range(1, t.size):
                fwd[k] = u[k] + a_k[k - 1] * fwd[k - 1]
            bwd[-1] = u[-1]
            for k in range(t.size - 2, -1, -1):
                bwd[k] = u[k] + a_k[k] * bwd[k + 1]
        return out + self.gm_var_m2 * (fwd + bwd - u)


@dataclass(frozen=True, slots=True, eq=False)
class CurrentIdResult:
    """The identified current and what it was computed from."""

    beta_c_deg: float  # direction the water flows to, clockwise from north, [0, 360): regression (ii)
    V_c_mps: float  # current speed: regression (ii)
    beta_c_se_deg: float
    V_c_se_mps: float
    beta_c_line_deg: float  # the paper's least-squares line through the raw centres (i)
    beta_c_line_se_deg: float
    v_c_north_mps: float
    v_c_east_mps: float
    n_centres_used: int  # centres that passed the shape test (and entered the fits)
    n_centres_rejected: int  # near-collinear triplets
    n_centres_downweighted: int  # centres the Huber fit gave a weight below 1
    n_triplets_skipped: int  # triplets whose samples missed the target times (gaps)
    turns: float  # signed total turn of the track (positive clockwise, to starboard)
    radius_m: float  # median circumradius of the used centres
    t_ref_s: float  # time at which the fitted centre is c0
    c0_north_m: float
    c0_east_m: float
    noise: NoiseModel  # the position-error model behind the standard errors
    centres_t_s: np.ndarray  # (n,) times of the raw circumcentres that passed the shape test
    centres_m: np.ndarray  # (n, 2) raw circumcentres [north_m, east_m] of the positions: the paper's line
    fit_centres_t_s: np.ndarray  # (m,) times of the centres regression (ii) used
    fit_centres_m: np.ndarray  # (m, 2) those centres on the ground: drift-corrected centre + v_c (t - t_ref)
    fit_weights: np.ndarray  # (m,) their final Huber weights
    iterations: int  # drift-correction iterations done
    method: str  # "circumcentres" or "residual"

    def to_dict(self) -> dict[str, Any]:
        """The scalar results (no arrays), for JSON."""
        out: dict[str, Any] = {}
        for name in self.__slots__:  # type: ignore[attr-defined]
            v = getattr(self, name)
            if isinstance(v, NoiseModel):
                out["noise_white_var_m2"] = v.white_var_m2
                out["noise_gm_var_m2"] = v.gm_var_m2
                out["noise_gm_time_s"] = v.gm_time_s
            elif not isinstance(v, np.ndarray):
                out[name] = v
        return out

    def fitted_centre_m(self, t_s: np.ndarray) -> np.ndarray:
        """The fitted centre track ``c0 + v_c (t - t_ref)`` at the given times, (n, 2)."""
        dt = np.asarray(t_s, dtype=np.float64) - self.t_ref_s
        return np.column_stack([self.c0_north_m + self.v_c_north_mps * dt,
                                self.c0_east_m + self.v_c_east_mps * dt])


# --------------------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------------------


def circumcentres(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Circumcentres (n, 2), circumradii (n,) and shape factors q (n,) of triangles with vertices (n, 2).

    Degenerate triangles (q = 0) get NaN centres and radii."""
    ab = b - a
    ac = c - a
    cross = ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0]
    ab2 = (ab * ab).sum(1)
    ac2 = (ac * ac).sum(1)
    bc = c - b
    sides2 = ab2 + ac2 + (bc * bc).sum(1)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.where(sides2 > 0.0, 2.0 * math.sqrt(3.0) * np.abs(cross) / sides2, 0.0)
        ux = (ac[:, 1] * ab2 - ab[:, 1] * ac2) / (2.0 * cross)
        uy = (ab[:, 0] * ac2 - ac[:, 0] * ab2) / (2.0 * cross)
    centre = a + np.column_stack([ux, uy])
    radius = np.hypot(ux, uy)
    bad = q <= 0.0
    centre[bad] = np.nan
    radius[bad] = np.nan
    return centre, radius, q


def _circumcentre_jacobian(a: np.ndarray, b: np.ndarray, c: np.ndarray, h_m: float = 1e-3) -> np.ndarray:
    """d centre / d (a_n, a_e, b_n, b_e, c_n, c_e) by central differences, (n, 2, 6)."""
    pts = np.stack([a, b, c], axis=1)
    jac = np.empty((a.shape[0], 2, 6))
    for slot in range(3):
        for ax in range(2):
            plus = pts.copy()
            minus = pts.copy()
            plus[:, slot, ax] += h_m
            minus[:, slot, ax] -= h_m
            cp = circumcentres(plus[:, 0], plus[:, 1], plus[:, 2])[0]
            cm = circumcentres(minus[:, 0], minus[:, 1], minus[:, 2])[0]
            jac[:, :, 2 * slot + ax] = (cp - cm) / (2.0 * h_m)
    return jac


def _check_inputs(t_s: Any, north_m: Any, east_m: Any) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t_s, dtype=np.float64)
    n = np.asarray(north_m, dtype=np.float64)
    e = np.asarray(east_m, dtype=np.float64)
    for name, arr in (("t_s", t), ("north_m", n), ("east_m", e)):
        if arr.ndim != 1:
            raise CurrentIdError(f"{name}: expected a 1-D array, got shape {arr.shape}")
        bad = ~np.isfinite(arr)
        if bad.any():
            i = int(np.argmax(bad))
            raise CurrentIdError(f"{name}[{i}] is {arr[i]}: drop missing samples before identification")
    if not (t.shape == n.shape == e.shape):
        raise CurrentIdError(f"t_s, north_m, east_m differ in length: {t.size}, {n.size}, {e.size}")
    if t.size < 3:
        raise CurrentIdError(f"manoeuvre too short: {t.size} sample(s), need at least 3")
    dt = np.diff(t)
    if (dt <= 0.0).any():
        i = int(np.argmax(dt <= 0.0))
        raise CurrentIdError(f"t_s not strictly increasing at index {i + 1} ({t[i]} then {t[i + 1]})")
    return t, np.column_stack([n, e])


def _total_turn_rad(t: np.ndarray, p: np.ndarray, spacing_s: float) -> tuple[float, float]:
    """Signed total turn of the track (positive clockwise in NED) and the share of chord-to-chord
    turns with the majority sign, from points every ``spacing_s / 2`` (interpolated). The turns
    between chords cover the time from the first chord's middle to the last one's: the total is
    scaled to the whole record."""
    h = 0.5 * spacing_s
    grid = np.arange(t[0], t[-1] + 1e-9, h)
    if grid.size < 4:
        return 0.0, 0.0
    q = np.column_stack([np.interp(grid, t, p[:, 0]), np.interp(grid, t, p[:, 1])])
    ch = np.diff(q, axis=0)
    cross = ch[:-1, 0] * ch[1:, 1] - ch[:-1, 1] * ch[1:, 0]  # north x east: positive turning to east
    ang = np.arctan2(cross, (ch[:-1] * ch[1:]).sum(1))
    total = float(ang.sum()) * float(t[-1] - t[0]) / float(grid[-1] - grid[0] - h)
    moving = np.abs(ang) > 1e-12
    if not moving.any():
        return 0.0, 0.0
    share = float(np.mean(np.sign(ang[moving]) == (1.0 if total >= 0.0 else -1.0)))
    return total, share


def _triplets(t: np.ndarray, cfg: CurrentIdConfig) -> tuple[np.ndarray, int]:
    """Index triplets (m, 3) of the samples nearest to t0, t0 + dt, t0 + 2 dt, t0 every centre_step_s;
    and the number skipped because a sample missed its target time (a gap)."""
    dt = cfg.spacing_s
    starts = np.arange(t[0], t[-1] - 2.0 * dt + 1e-9, cfg.centre_step_s)
    if starts.size == 0:
        return np.zeros((0, 3), np.int64), 0
    tol = 0.5 * float(np.median(np.diff(t))) * (1.0 + 1e-6)

    def nearest(target: np.ndarray) -> np.ndarray:
        k = np.clip(np.searchsorted(t, target), 1, t.size - 1)
        return np.where((target - t[k - 1]) <= (t[k] - target), k - 1, k)

    i = np.unique(nearest(starts))
    j = nearest(t[i] + dt)
    k = nearest(t[i] + 2.0 * dt)
    ok = (np.abs(t[j] - (t[i] + dt)) <= tol) & (np.abs(t[k] - (t[i] + 2.0 * dt)) <= tol) & (i < j) & (j < k)
    return np.column_stack([i, j, k])[ok], int((~ok).sum())


# --------------------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _LineFit:
    c0: np.ndarray  # (2,) centre at t_ref
    v: np.ndarray  # (2,) velocity
    slope_weights: np.ndarray  # (n,) g_i: v = sum_i g_i c_i (Huber weights held fixed)
    weights: np.ndarray  # (n,) Huber weights


def _huber_drift_fit(t: np.ndarray, c: np.ndarray, t_ref: float, k: float) -> _LineFit:
    """Huber IRLS of the centres c (n, 2) on time, jointly on the 2D residual norm."""
    n = t.size
    X = np.column_stack([np.ones(n), t - t_ref])
    w = np.ones(n)
    for _ in range(100):
        Xw = X * w[:, None]
        B = np.linalg.solve(X.T @ Xw, Xw.T @ c)  # (2, 2): rows intercept, slope; columns north, east
        rho = np.hypot(*(c - X @ B).T)
        scale = float(np.median(rho)) / _RAYLEIGH_MEDIAN
        if scale <= 1e-12:
            w_new = np.ones(n)
        else:
            u = rho / scale
            w_new = np.where(u <= k, 1.0, k / np.maximum(u, 1e-300))
        done = float(np.max(np.abs(w_new - w))) < 1e-6
        w = w_new
        if done:
            break
    Xw = X * w[:, None]
    bread = np.linalg.inv(X.T @ Xw)
    B = bread @ (Xw.T @ c)
    return _LineFit(c0=B[0], v=B[1], slope_weights=(X @ bread[1]) * w, weights=w)


def _principal_axis(t: np.ndarray, c: np.ndarray) -> tuple[float, np.ndarray]:
    """The paper's line: orthogonal least squares through the centres, oriented by time. Returns its
    direction (rad, clockwise from north) and d angle / d c_i, (n, 1, 2), to first order."""
    d = c - c.mean(0)
    evals, evecs = np.linalg.eigh(d.T @ d)
    u = evecs[:, 1]  # principal axis (largest eigenvalue)
    if float(np.dot(d @ u, t - t.mean())) < 0.0:
        u = -u
    nrm = np.array([-u[1], u[0]])  # d u / d angle
    s = d @ u
    e = d @ nrm
    gap = float(evals[1] - evals[0])
    if gap <= 1e-12 * max(float(evals[1]), 1e-300):
        grad = np.full((t.size, 1, 2), np.inf)
    else:
        grad = ((s[:, None] * nrm + e[:, None] * u) / gap)[:, None, :]
    return math.atan2(u[1], u[0]), grad


def fit_noise_model(t: np.ndarray, r: np.ndarray) -> NoiseModel:
    """White plus Gauss-Markov error model of residuals r (n, 2) on times t, both axes pooled.

    Fitted to the variogram ``V(lag) = white + gm (1 - exp(-lag / tau))`` (lags 1 .. a quarter of the
    record, on a regular grid at the sample period, at least 0.2 s) rather than the autocovariance,
    which removing the mean biases low over a record a few correlation times long. ``tau`` is bounded
    by a quarter of the record: a longer correlation cannot be told from this record."""
    step = max(float(np.median(np.diff(t))), 0.2)
    grid = np.arange(t[0], t[-1] + 1e-9, step)
    var = float(np.mean(r * r)) if r.size else 0.0
    if grid.size < 12 or var <= 0.0:
        return NoiseModel(white_var_m2=var, gm_var_m2=0.0, gm_time_s=step)
    rg = np.column_stack([np.interp(grid, t, r[:, 0]), np.interp(grid, t, r[:, 1])])
    kmax = grid.size // 4
    lags = np.arange(1, kmax + 1)
    vario = np.array([0.25 * float(np.mean(((rg[k:] - rg[:-k]) ** 2).sum(1))) for k in lags])
    tau_max = max(kmax * step, 2.0 * step)

    def model(k: np.ndarray, w: float, g: float, tau: float) -> np.ndarray:
        return w + g * (1.0 - np.exp(-k * step / tau))

    from scipy.optimize import curve_fit  # scipy: not at import (as lfilter above)

    p0 = [float(vario[0]), max(float(vario[-1] - vario[0]), 1e-9 * var), 0.25 * tau_max]
    try:
        (w, g, tau), _ = curve_fit(model, lags, vario, p0=p0,
                                   bounds=([0.0, 0.0, step], [np.inf, np.inf, tau_max]))
    except (RuntimeError, ValueError):
        return NoiseModel(white_var_m2=var, gm_var_m2=0.0, gm_time_s=step)
    return NoiseModel(white_var_m2=float(w), gm_var_m2=float(g), gm_time_s=float(tau))


def _propagate(t: np.ndarray, idx: np.ndarray, dout: np.ndarray, noise: NoiseModel) -> np.ndarray:
    """Covariance of outputs y = sum_i dout_i . (errors of the points idx_i), dout (n, k, 2 * m) for
    triplets idx (n, m), under the noise model, independent identical axes."""
    used, pos = np.unique(idx, return_inverse=True)
    pos = pos.reshape(idx.shape)
    k = dout.shape[1]
    cov = np.zeros((k, k))
    for ax in range(2):
        L = np.zeros((used.size, k))
        for slot in range(idx.shape[1]):
            np.add.at(L, pos[:, slot], dout[:, :, 2 * slot + ax])
        cov += L.T @ noise.apply(t[used], L)
    return cov


def _speed_direction(v: np.ndarray, cov: np.ndarray) -> tuple[float, float, float, float]:
    """|v|, atan2(v_e, v_n) in [0, 2 pi), and their first-order standard errors."""
    speed = float(math.hypot(v[0], v[1]))
    beta = math.atan2(v[1], v[0]) % (2.0 * math.pi)
    if speed <= 1e-12:
        return speed, beta, float(math.sqrt(max(np.trace(cov) / 2.0, 0.0))), math.pi
    along = v / speed
    across = np.array([-along[1], along[0]])
    se_speed = math.sqrt(max(float(along @ cov @ along), 0.0))
    se_beta = math.sqrt(max(float(across @ cov @ across), 0.0)) / speed
    return speed, beta, se_speed, min(se_beta, math.pi)


def _circle_residuals(t: np.ndarray, pc: np.ndarray, c0: np.ndarray) -> np.ndarray:
    """Residuals of drift-corrected positions about a circle at c0 turning at a fitted constant rate."""
    d = pc - c0
    theta = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    rate, theta0 = np.polyfit(t - t[0], theta, 1)
    th = theta0 + rate * (t - t[0])
    radius = float(np.mean(np.hypot(d[:, 0], d[:, 1])))
    return d - radius * np.column_stack([np.cos(th), np.sin(th)])


# --------------------------------------------------------------------------------------------------
# Public functions
# --------------------------------------------------------------------------------------------------


def identify_current(t_s: Any, north_m: Any, east_m: Any,
                     cfg: CurrentIdConfig | None = None) -> CurrentIdResult:
    """Identify the current from the positions of a circle manoeuvre (module docstring).

    ``t_s``, ``north_m``, ``east_m``: 1-D arrays of equal length, strictly increasing times, finite.
    Raises ``CurrentIdError`` when the manoeuvre is too short, the track does not turn, or too few
    triplets give valid centres."""
    cfg = cfg or CurrentIdConfig()
    t, p = _check_inputs(t_s, north_m, east_m)
    duration = float(t[-1] - t[0])
    need_s = 2.0 * cfg.spacing_s + (cfg.min_centres - 1) * cfg.centre_step_s
    if duration < need_s:
        raise CurrentIdError(
            f"manoeuvre too short: {duration:.1f} s of positions; need at least {need_s:.1f} s "
            f"(two triplet spacings of {cfg.spacing_s:g} s plus {cfg.min_centres} centres every "
            f"{cfg.centre_step_s:g} s)")
    turn, share = _total_turn_rad(t, p, cfg.spacing_s)
    turns = turn / (2.0 * math.pi)
    if abs(turns) < cfg.min_turns or share < 0.8:
        why = (f"it turns {abs(turns):.2f} turn(s) in {duration:.0f} s, need at least {cfg.min_turns:g}"
               if abs(turns) < cfg.min_turns else f"only {100 * share:.0f} % of its turning is one way")
        raise CurrentIdError(
            f"positions are not a turning path: {why} (a circle manoeuvre holds a constant rudder for "
            f"several turns; measured-minus-modelled positions are the centre track itself: "
            f"identify_current_from_residual)")
    idx, n_skipped = _triplets(t, cfg)
    if idx.shape[0] < cfg.min_centres:
        raise CurrentIdError(
            f"too few triplets: {idx.shape[0]} with samples {cfg.spacing_s:g} s apart "
            f"({n_skipped} skipped at gaps in the positions), need {cfg.min_centres}")
    t_c = t[idx[:, 1]]
    t_ref = float(0.5 * (t_c[0] + t_c[-1]))

    def centres_of(pp: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cc, rr, q = circumcentres(pp[idx[:, 0]], pp[idx[:, 1]], pp[idx[:, 2]])
        valid = q >= max(cfg.min_shape, 1e-12)
        if int(valid.sum()) < cfg.min_centres:
            span = abs(turn) / duration * 2.0 * cfg.spacing_s
            raise CurrentIdError(
                f"too few valid centres: {int(valid.sum())} of {valid.size} triplets pass the shape test "
                f"(q >= {cfg.min_shape:g}), need {cfg.min_centres}; a triplet spans "
                f"{math.degrees(span):.0f} deg of turn at {cfg.spacing_s:g} s spacing: choose a spacing "
                f"for which three points cover well under a whole turn and more than a few degrees")
        return cc, rr, valid

    raw_c, raw_r, raw_valid = centres_of(p)
    # (i) the paper's line through the raw centres
    line_beta, line_grad = _principal_axis(t_c[raw_valid], raw_c[raw_valid])

    # (ii) the regression, then re-fits on drift-corrected positions
    fit = _huber_drift_fit(t_c[raw_valid], raw_c[raw_valid], t_ref, cfg.huber_k)
    v = fit.v.copy()
    pc, valid, radius = p, raw_valid, raw_r
    iterations = 0
    for _ in range(cfg.drift_iterations):
        pc = p - np.outer(t - t_ref, v)
        cc, radius, valid = centres_of(pc)
        fit = _huber_drift_fit(t_c[valid], cc[valid], t_ref, cfg.huber_k)
        v = v + fit.v
        iterations += 1
        if float(math.hypot(*fit.v)) < 1e-7:
            break
    drift_free = p - np.outer(t - t_ref, v)
    pc = drift_free if iterations else p  # the positions the final fit's centres came from

    # standard errors: the estimator linearised in the position errors (module docstring)
    span = slice(int(idx[0, 0]), int(idx[-1, 2]) + 1)
    noise = fit_noise_model(t[span], _circle_residuals(t[span], drift_free[span], fit.c0))
    vi = idx[valid]
    jac = _circumcentre_jacobian(pc[vi[:, 0]], pc[vi[:, 1]], pc[vi[:, 2]])
    d_slope = fit.slope_weights[:, None, None] * jac  # d v / d point errors, (n, 2, 6)
    cov_g = _propagate(t, vi, d_slope, noise)
    if iterations:
        # fixed point S(p - v (t - t_ref)) = 0: d v = M^-1 G eps, M = d S / d drift
        tt = (t[vi] - t_ref)  # (n, 3)
        M = np.zeros((2, 2))
        for slot in range(3):
            for ax in range(2):
                M[:, ax] += (d_slope[:, :, 2 * slot + ax] * tt[:, slot, None]).sum(0)
        Minv = np.linalg.inv(M)
        cov_v = Minv @ cov_g @ Minv.T
    else:
        cov_v = cov_g
    speed, beta, se_speed, se_beta = _speed_direction(v, cov_v)

    ri = idx[raw_valid]
    raw_jac = _circumcentre_jacobian(p[ri[:, 0]], p[ri[:, 1]], p[ri[:, 2]])
    line_var = float(_propagate(t, ri, np.einsum("iom,imk->iok", line_grad, raw_jac), noise)[0, 0])

    fit_c = centres_of(pc)[0][valid] + np.outer(t_c[valid] - t_ref, v) if iterations else raw_c[valid]
    return CurrentIdResult(
        beta_c_deg=math.degrees(beta), V_c_mps=speed, beta_c_se_deg=math.degrees(se_beta), V_c_se_mps=se_speed,
        beta_c_line_deg=math.degrees(line_beta) % 360.0,
        beta_c_line_se_deg=math.degrees(min(math.sqrt(max(line_var, 0.0)), math.pi)),
        v_c_north_mps=float(v[0]), v_c_east_mps=float(v[1]),
        n_centres_used=int(valid.sum()), n_centres_rejected=int((~valid).sum()),
        n_centres_downweighted=int((fit.weights < 1.0).sum()), n_triplets_skipped=n_skipped,
        turns=turns, radius_m=float(np.median(radius[valid])), t_ref_s=t_ref,
        c0_north_m=float(fit.c0[0]), c0_east_m=float(fit.c0[1]), noise=noise,
        centres_t_s=t_c[raw_valid], centres_m=raw_c[raw_valid], fit_centres_t_s=t_c[valid],
        fit_centres_m=fit_c, fit_weights=fit.weights, iterations=iterations, method="circumcentres",
    )


def identify_current_from_residual(t_s: Any, north_m: Any, east_m: Any,
                                   cfg: CurrentIdConfig | None = None) -> CurrentIdResult:
    """Identify the current from measured-minus-modelled positions (``model_residual_positions``).

    The residual of a model run without current is the drift of the circle's centre (plus model
    error), so it is regressed directly: samples every ``centre_step_s`` are the centres."""
    cfg = cfg or CurrentIdConfig()
    t, p = _check_inputs(t_s, north_m, east_m)
    duration = float(t[-1] - t[0])
    grid = np.arange(t[0], t[-1] + 1e-9, cfg.centre_step_s)
    pick = np.unique(np.clip(np.searchsorted(t, grid), 0, t.size - 1))
    if pick.size < cfg.min_centres:
        raise CurrentIdError(
            f"manoeuvre too short: {duration:.1f} s of residual positions give {pick.size} samples "
            f"{cfg.centre_step_s:g} s apart, need {cfg.min_centres}")
    tc, c = t[pick], p[pick]
    t_ref = float(0.5 * (tc[0] + tc[-1]))
    fit = _huber_drift_fit(tc, c, t_ref, cfg.huber_k)
    r = c - fit.c0 - np.outer(tc - t_ref, fit.v)
    noise = fit_noise_model(tc, r)
    eye = np.broadcast_to(np.eye(2), (tc.size, 2, 2))
    col = np.arange(tc.size)[:, None]
    cov_v = _propagate(tc, col, fit.slope_weights[:, None, None] * eye, noise)
    speed, beta, se_speed, se_beta = _speed_direction(fit.v, cov_v)
    line_beta, line_grad = _principal_axis(tc, c)
    line_var = float(_propagate(tc, col, line_grad, noise)[0, 0])
    return CurrentIdResult(
        beta_c_deg=math.degrees(beta), V_c_mps=speed, beta_c_se_deg=math.degrees(se_beta), V_c_se_mps=se_speed,
        beta_c_line_deg=math.degrees(line_beta) % 360.0,
        beta_c_line_se_deg=math.degrees(min(math.sqrt(max(line_var, 0.0)), math.pi)),
        v_c_north_mps=float(fit.v[0]), v_c_east_mps=float(fit.v[1]),
        n_centres_used=int(tc.size), n_centres_rejected=0,
        n_centres_downweighted=int((fit.weights < 1.0).sum()), n_triplets_skipped=0,
        turns=0.0, radius_m=float("nan"), t_ref_s=t_ref, c0_north_m=float(fit.c0[0]),
        c0_east_m=float(fit.c0[1]), noise=noise, centres_t_s=tc, centres_m=c, fit_centres_t_s=tc,
        fit_centres_m=c, fit_weights=fit.weights, iterations=0, method="residual",
    )


def model_residual_positions(measured_north_m: Any, measured_east_m: Any, model_north_m: Any,
                             model_east_m: Any) -> tuple[np.ndarray, np.ndarray]:
    """Measured minus modelled displacement, on the measured track's start: the centre's drift.

    Both position arrays must be on the same times; the model is a run with the same commands and no
    current. ``r(t) = p_meas(t) - (p_model(t) - p_model(t0))``."""
    mn = np.asarray(measured_north_m, dtype=np.float64)
    me = np.asarray(measured_east_m, dtype=np.float64)
    on = np.asarray(model_north_m, dtype=np.float64)
    oe = np.asarray(model_east_m, dtype=np.float64)
    if not (mn.shape == me.shape == on.shape == oe.shape) or mn.ndim != 1:
        raise CurrentIdError(f"measured and modelled positions must be 1-D arrays on the same times: shapes "
                             f"{mn.shape}, {me.shape}, {on.shape}, {oe.shape}")
    if mn.size == 0:
        raise CurrentIdError("no positions")
    return mn - (on - on[0]), me - (oe - oe[0])


class CircleFixes:
    """The circle manoeuvre's positions as the vehicle collects them onboard, then the identification.

    ``start(t_s)`` when the manoeuvre begins, ``add(t_s, north_m, east_m)`` for every GPS fix during it
    (the first ``cfg.settle_s`` are skipped while the turn settles; a fix not after the previous one is
    ignored, as a receiver may repeat an epoch), ``identify()`` when it ends: ``identify_current`` on what
    was collected (``CurrentIdError`` says why it could not). Pure: the caller gives the times.
    """

    def __init__(self, cfg: CurrentIdConfig | None = None) -> None:
        self.cfg = cfg or CurrentIdConfig()
        self.t_start_s = math.nan
        self._t: list[float] = []
        self._n: list[float] = []
        self._e: list[float] = []

    @property
    def active(self) -> bool:
        return math.isfinite(self.t_start_s)

    def __len__(self) -> int:
        return len(self._t)

    def start(self, t_s: float) -> None:
        self.t_start_s = float(t_s)
        self._t.clear()
        self._n.clear()
        self._e.clear()

    def add(self, t_s: float, north_m: float, east_m: float) -> None:
        if not self.active or t_s < self.t_start_s + self.cfg.settle_s:
            return
        if not (math.isfinite(t_s) and math.isfinite(north_m) and math.isfinite(east_m)):
            return
        if self._t and t_s <= self._t[-1]:
            return
        self._t.append(float(t_s))
        self._n.append(float(north_m))
        self._e.append(float(east_m))

    def take(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The collected fixes (t, north, east) as arrays; the collection ends. What ``identify_fixes`` takes,
        so the vehicle can hand the fit to a worker and keep its sample path short."""
        t, n, e = np.array(self._t), np.array(self._n), np.array(self._e)
        self.t_start_s = math.nan
        return t, n, e

    def identify(self) -> CurrentIdResult:
        """The current from the collected fixes; the collection ends either way."""
        return identify_fixes(*self.take(), self.cfg)


def identify_fixes(t_s: np.ndarray, north_m: np.ndarray, east_m: np.ndarray,
                   cfg: CurrentIdConfig) -> CurrentIdResult:
    """``identify_current`` on a circle manoeuvre's onboard fixes (``CircleFixes.take``), saying when too few
    were collected (no fix under water, the GPS lost)."""
    if t_s.size < 3:
        raise CurrentIdError(f"only {t_s.size} GPS fixes during the circle manoeuvre (after the first "
                             f"{cfg.settle_s:g} s): no fix under water, or the GPS was lost")
    return identify_current(t_s, north_m, east_m, cfg)
