"""EM calibration of Q and R over a 30 min 100 Hz run (180 000 steps): seconds per iteration, and pykalman.

The run is drawn from the VDNM itself (``app/nav/vdnm.py``: 9 states, the operating point rebuilt on a
0.05 deg grid whenever the heading leaves +-6 deg of it, as the MA-INS does), so Q and R are known: a
zig-zag survey of +-90 deg legs at 500 rpm under a heading PID, measurements
``[u_ins, v_ins, r_gyro, x_ins, y_ins, psi_ahrs]`` every step plus GPS ``[x, y]`` at 1 Hz only while
surfaced (8 rows, per-element masks). The EM is joint with full Q and R from a wrong initial guess.

The reference is pykalman 0.11.2's ``KalmanFilter.em`` (transition and observation covariance), which is
too slow for the full run: it is timed on a slice (``--reference-steps``, the 6 always-present rows,
no masks: pykalman hides a whole step when any entry is masked) and scaled per step; our EM is timed on
the same slice too, so the ratio compares the same problem. The goals (docs/figures.md): 20 iterations over
180 000 steps in 20 s or less, and 30 times pykalman per iteration or more.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass

import numpy as np
from pykalman import KalmanFilter
from tqdm import tqdm

from app.config import load_config
from app.nav.offline.em import EmProgress, StateSpaceModel, em
from app.nav.vdnm import Vdnm
from drivers.vocab.messages import NavState as S
from tools.bench import BenchError, Say, option


@dataclass
class Options:
    """The bench's parameters (``hrc-auv bench em``'s options, by the same names)."""

    steps: int = option(180_000, 'steps of 0.01 s in the run (default 30 min)')
    iterations: int = option(20, 'EM iterations to time')
    reference_steps: int = option(5000, "slice pykalman's em is timed on")
    reference_iterations: int = option(2, 'pykalman em iterations to time')
    seed: int = option(1)
    plot: str | None = option(None, 'write the log-likelihood curve to this PNG')


def build_run(steps: int, seed: int) -> tuple[StateSpaceModel, np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
    """Simulate the VDNM (switching operating points) and the 8 measurement rows; return the model."""
    cfg = load_config()
    nav = cfg.nav
    vd = Vdnm(cfg, beta_c_rad=math.radians(100.0))
    rng = np.random.default_rng(seed)
    dt = nav.dt_s
    nz = nav.noise
    r_true = np.array([nz.r_u_ins_mps**2, nz.r_v_ins_mps**2, nz.r_gyro_radps**2, nz.r_pos_ins_m**2,
                       nz.r_pos_ins_m**2, nz.r_psi_ahrs_rad**2, nav.gps_variance_m2, nav.gps_variance_m2])
    q_true = vd.at(0.0).qd
    lq = np.linalg.cholesky(q_true + 1e-18 * np.eye(9))
    keys: dict[int, int] = {}
    A_list: list[np.ndarray] = []
    H_list: list[np.ndarray] = []

    def model_index(psi0: float) -> int:
        k = vd.grid_index(psi0)
        if k not in keys:
            dm = vd.at(psi0)
            keys[k] = len(A_list)
            A_list.append(dm.phi)
            h = np.zeros((8, 9))
            h[:6] = dm.H
            h[6, S.X] = h[7, S.Y] = 1.0
            H_list.append(h)
        return keys[k]

    x = np.zeros(9)
    x[S.U] = nav.u0_mps
    psi0 = 0.0
    k_cur = model_index(psi0)
    A_index = np.empty(steps - 1, dtype=np.int64)
    H_index = np.empty(steps, dtype=np.int64)
    b = np.empty((steps - 1, 9))
    z = np.empty((steps, 8))
    mask = np.ones((steps, 8), dtype=bool)
    leg_s, surfaced_s, every_s = 120.0, 60.0, 600.0
    w = rng.standard_normal((steps, 9)) @ lq.T
    v = rng.standard_normal((steps, 8)) * np.sqrt(r_true)
    rebuilds = 0
    for t in range(steps):
        t_s = t * dt
        if abs(x[S.PSI] - vd.grid_heading(vd.grid_index(psi0))) > math.radians(nav.relinearise_deg):
            psi0 = x[S.PSI]
            k_cur = model_index(psi0)
            rebuilds += 1
        H_index[t] = k_cur
        z[t] = H_list[k_cur] @ x + v[t]
        surfaced = (t_s % every_s) < surfaced_s
        mask[t, 6:] = surfaced and (t % 100 == 0)
        if t == steps - 1:
            break
        psi_ref = math.radians(90.0) * (int(t_s // leg_s) % 2)
        delta = float(np.clip(0.6 * (psi_ref - x[S.PSI]) - 0.5 * x[S.R], -0.3, 0.3))
        dm = vd.at(psi0)
        b[t] = dm.gamma @ np.array([nav.n0_rpm, delta]) + dm.cd
        A_index[t] = k_cur
        x = A_list[k_cur] @ x + b[t] + w[t]
    model = StateSpaceModel(A=np.stack(A_list), A_index=A_index, b=b, H=np.stack(H_list), H_index=H_index,
                            x0=np.r_[nav.u0_mps, np.zeros(8)], P0=np.diag([0.01, 0.01, 1e-4, 1.0, 1.0, 1e-3,
                                                                          1e-4, 1e-4, 0.01]))
    info = {"models": len(A_list), "rebuilds": rebuilds, "gps_fixes": int(mask[:, 6].sum())}
    return model, z, mask, q_true, np.diag(r_true), info


def _slice(model: StateSpaceModel, z: np.ndarray, n: int) -> tuple[StateSpaceModel, np.ndarray]:
    """First ``n`` steps, the 6 always-present rows."""
    return StateSpaceModel(A=model.A, A_index=model.A_index[: n - 1], b=model.b[: n - 1],
                           H=model.H[:, :6, :], H_index=model.H_index[:n], x0=model.x0, P0=model.P0), z[:n, :6]


def time_pykalman(model: StateSpaceModel, z: np.ndarray, Q0: np.ndarray, R0: np.ndarray, iters: int) -> float:
    """Seconds per pykalman em iteration on this (unmasked) problem."""
    kf = KalmanFilter(transition_matrices=model.A[model.A_index], observation_matrices=model.H[model.H_index],
                      transition_covariance=Q0, observation_covariance=R0, transition_offsets=model.b,
                      initial_state_mean=model.x0, initial_state_covariance=model.P0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # it warns that time-varying matrices are kept as given
        t0 = time.perf_counter()
        kf.em(z, n_iter=iters, em_vars=["transition_covariance", "observation_covariance"])
        return (time.perf_counter() - t0) / iters


def run(opts: Options, say: Say, note: Say) -> int:
    if opts.steps < 1000 or opts.iterations < 1 or not 100 <= opts.reference_steps <= opts.steps:
        raise BenchError(f"steps {opts.steps}, iterations {opts.iterations}, reference_steps {opts.reference_steps}: "
                         "need steps >= 1000, iterations >= 1, 100 <= reference_steps <= steps")
    t0 = time.perf_counter()
    model, z, mask, q_true, r_true, info = build_run(opts.steps, opts.seed)
    build_s = time.perf_counter() - t0
    Q0, R0 = 4.0 * q_true + 1e-12 * np.eye(9), 0.25 * r_true
    # warm-up: compile (or load the cached) kernels before timing
    small, zs = _slice(model, z, 200)
    em(small, zs, Q0, R0[:6, :6], max_iter=1)

    bar = tqdm(total=opts.iterations, desc="EM 180k" if opts.steps == 180_000 else "EM", unit="it", leave=False)

    def progress(p: EmProgress) -> None:
        bar.n = p.iteration
        bar.set_postfix(loglik=f"{p.loglik:.6g}")
        bar.refresh()

    t1 = time.perf_counter()
    res = em(model, z, Q0, R0, mask=mask, max_iter=opts.iterations, tol=0.0, callback=progress)
    em_s = time.perf_counter() - t1
    bar.close()
    per_iter = em_s / opts.iterations  # includes the final log-likelihood pass: conservative
    ll = np.array(res.loglik_history)
    monotone = bool(np.all(np.diff(ll) >= -1e-9 * abs(ll[-1])))

    sl_model, sl_z = _slice(model, z, opts.reference_steps)
    pk_iter = time_pykalman(sl_model, sl_z, Q0, R0[:6, :6], opts.reference_iterations)
    t2 = time.perf_counter()
    ours_iters = 10
    em(sl_model, sl_z, Q0, R0[:6, :6], max_iter=ours_iters, tol=0.0)
    ours_slice = (time.perf_counter() - t2) / ours_iters
    pk_scaled = pk_iter * opts.steps / opts.reference_steps

    rel = lambda a, b: np.abs(np.diag(a) / np.diag(b) - 1.0)  # noqa: E731
    say(f"model: VDNM (app/nav/vdnm.py), 9 states, 8 measurement rows (6 every step + GPS x, y at 1 Hz "
          f"while surfaced), {info['models']} distinct A/H matrices, {info['rebuilds']} operating-point "
          f"changes, {info['gps_fixes']} GPS fixes")
    say(f"run: {opts.steps} steps of 0.01 s, built in {build_s:.1f} s; EM joint, full Q and R, tol 0")
    say(f"em_{opts.iterations}_iterations_s: {em_s:.2f}")
    say(f"em_s_per_iteration: {per_iter:.3f}  (filter + RTS smoother with lag-one + M-step, "
          f"{1e6 * per_iter / opts.steps:.2f} us per step)")
    say(f"loglik: {ll[0]:.6f} -> {ll[-1]:.6f}, non-decreasing: {monotone}")
    say(f"after {res.iterations} iterations: max |Q_ii/Q_true_ii - 1| = {rel(res.Q, q_true).max():.2f}, "
          f"max |R_ii/R_true_ii - 1| = {rel(res.R, r_true).max():.2f} (from a 4x Q, 0.25x R guess; a timing "
          "run, not converged: Q is the slow part)")
    say(f"pykalman_em_s_per_iteration: {pk_iter:.3f} on a {opts.reference_steps}-step slice "
          f"(6 rows, unmasked), scaled per step to {opts.steps} steps: {pk_scaled:.1f} s")
    say(f"ours_on_the_same_slice_s_per_iteration: {ours_slice:.4f}")
    say(f"ratio_to_pykalman_same_slice: {pk_iter / ours_slice:.0f}")
    say(f"ratio_to_pykalman_scaled_full_run: {pk_scaled / per_iter:.0f}  (ours: 8 rows with masks; "
          "pykalman: 6 rows, scaled per step)")
    ok_time = em_s * 20.0 / opts.iterations <= 20.0
    ok_ratio = pk_iter / ours_slice >= 30.0
    say(f"goal: 20 iterations over 180 000 steps in 20 s -> "
          f"{'met' if ok_time and opts.steps == 180_000 else ('NOT met' if opts.steps == 180_000 else 'n/a')}; "
          f"30x pykalman per iteration -> {'met' if ok_ratio else 'NOT met'}")
    if opts.plot:
        # matplotlib only when a figure is asked for: its file backend is chosen for the whole process
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt  # (the extra, once its backend is chosen)

        fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.5))
        a1.plot(np.arange(len(ll)), ll, marker="o")
        a1.set_xlabel("iteration")
        a1.set_ylabel("log-likelihood")
        a1.set_title(f"EM over {opts.steps} steps")
        gain = np.diff(ll)
        a2.semilogy(np.arange(1, len(ll)), np.maximum(gain, 1e-12), marker="o")
        a2.set_xlabel("iteration")
        a2.set_ylabel("gain per iteration (nats)")
        a2.set_title("never negative")
        for a in (a1, a2):
            a.grid(True)
        fig.tight_layout()
        fig.savefig(opts.plot, dpi=120)
        plt.close(fig)
        say(f"plot: {opts.plot}")
    return 0
