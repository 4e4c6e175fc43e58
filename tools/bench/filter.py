"""MA-INS filter: batch replay of 180 000 steps (30 min at 100 Hz) against filterpy's KalmanFilter, and the online step.

The input is the S1 manoeuvre (turns every 250 m, so the operating point is rebuilt as in a survey) flown
by the NLDM open loop, with AHRS-like noise and a 1 Hz GPS; it is built before any timing. The replay
runs ``app.nav.mains.MainsFilter.run_batch``. filterpy 2.0's ``KalmanFilter`` then does the same steps
on the same matrices, in the same run: per sample ``predict`` with the operating point's ``Phi``,
``Gamma`` (and the affine term as a third input) and ``Q_d``, then the same update. Two variants:

- ``feedback`` (the default configuration): the INS rows as one update correlated with the prior
  (``update_correlated`` with ``M = -Phi P_prev D^T``, ``R_v = D P_prev D^T + R_eps``), then gyro and AHRS;
- ``open-loop INS`` (the paper's filter as written): one 6-row ``update`` with the diagonal ``R``;

plus the GPS update where a fix came. The final states of both are compared to show they did the same
work. The online figures time ``MainsFilter.step_raw`` on one row and ``MainsStrategy.step`` on the
message types (``ImuSample``, ``ActuatorCommand``, ``GpsFix``), what the app and the harness call.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from tqdm import tqdm

from app.config import Config, load_config, replace
from app.nav.base import EST_WIDTH
from app.nav.mains import N_INP, Inp, MainsFilter, MainsStrategy
from app.nav.strategy import StrategyInit
from app.nav.vdnm import Meas
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, GpsFix, ImuSample
from drivers.vocab.messages import NavState as S
from sim.nldm import Nldm, X
from sim.scenarios import s1_turns_4km
from tools.bench import BenchError, Say, option

G = 9.81


@dataclass
class Options:
    """The bench's parameters (``hrc-auv bench filter``'s options, by the same names)."""

    steps: int = option(180_000, 'AHRS samples to replay (default 30 min at 100 Hz)')
    filterpy_steps: int | None = option(None, 'samples for the filterpy reference (default: all; its rate is '
                                        'per step)')
    online_steps: int = option(20_000, 'samples for the online timing')
    repeat: int = option(3, 'batch replays timed (best reported)')
    seed: int = option(1)


def s1_inputs(cfg: Config, n_steps: int, seed: int) -> tuple[np.ndarray, StrategyInit]:
    """Input rows of the S1 manoeuvre flown open loop by the NLDM, with sensor-like noise."""
    plant = Nldm.from_config(cfg.vehicle)
    sc = s1_turns_4km(cfg, plant)
    dt = cfg.nav.dt_s
    t = np.arange(n_steps + 1) * dt
    rud, rpm = sc.schedule.arrays(t)  # type: ignore[union-attr]
    cmds = np.column_stack((rud, np.zeros_like(rud), rpm))
    beta = math.radians(sc.current_dir_deg)
    vc = sc.current_speed_mps * np.array([math.cos(beta), math.sin(beta), 0.0])
    x0 = plant.initial_state(u_mps=sc.initial.u_mps, rpm=sc.initial.rpm)
    xs = plant.run(x0, cmds, np.tile(vc, (n_steps + 1, 1)), np.zeros((n_steps + 1, 3)), dt)[: n_steps + 1]
    nu = xs[:, X.UR:X.R + 1]
    nu_dot = np.gradient(nu, dt, axis=0)
    acc_b = nu_dot[:, :3] + np.cross(nu[:, 3:], nu[:, :3])
    phi, th = xs[:, X.PHI], xs[:, X.THETA]
    g_b = G * np.column_stack((-np.sin(th), np.cos(th) * np.sin(phi), np.cos(th) * np.cos(phi)))
    f_b = acc_b - g_b
    rng = np.random.default_rng(seed)
    rows = np.zeros((n_steps, N_INP))
    rows[:, Inp.T] = t[:n_steps]
    rows[:, Inp.ROLL] = phi[:n_steps]
    rows[:, Inp.PITCH] = th[:n_steps]
    rows[:, Inp.HEADING] = (xs[:n_steps, X.PSI] + math.radians(0.5) + 0.002 * rng.standard_normal(n_steps)
                            + math.pi) % (2 * math.pi) - math.pi
    rows[:, Inp.R_GYRO] = xs[:n_steps, X.R] + 0.005 * rng.standard_normal(n_steps)
    rows[:, Inp.FX:Inp.FZ + 1] = f_b[:n_steps] + 0.006 * rng.standard_normal((n_steps, 3)) + 0.02
    rows[:, Inp.N_CMD] = rpm[:n_steps]
    rows[:, Inp.D_CMD] = rud[:n_steps]
    rows[:, Inp.GPS_N] = np.nan
    rows[:, Inp.GPS_E] = np.nan
    k = np.arange(0, n_steps, 100)
    rows[k, Inp.GPS_VALID] = 1.0
    rows[k, Inp.GPS_N] = xs[k, X.N] + 2.0 * rng.standard_normal(k.size)
    rows[k, Inp.GPS_E] = xs[k, X.E] + 2.0 * rng.standard_normal(k.size)
    init = StrategyInit(u_mps=sc.initial.u_mps, rpm=sc.initial.rpm, current_speed_mps=0.15, current_dir_rad=beta)
    return rows, init


def time_batch(cfg: Config, rows: np.ndarray, init: StrategyInit, feedback: bool, repeat: int
               ) -> tuple[float, float, MainsFilter, object]:
    """Best wall and CPU seconds of a fresh filter (empty model cache) replaying all rows."""
    MainsFilter(cfg, init, ins_feedback=feedback).run_batch(rows[:200])  # compile / load the kernels
    best = best_cpu = math.inf
    f = res = None
    for _ in range(repeat):
        f = MainsFilter(cfg, init, ins_feedback=feedback)
        t0, c0 = time.perf_counter(), time.process_time()
        res = f.run_batch(rows)
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best, best_cpu, f, res  # type: ignore[return-value]


def filterpy_replay(cfg: Config, rows: np.ndarray, init: StrategyInit, filt: MainsFilter, res: object,
                    feedback: bool, n: int) -> tuple[float, float, np.ndarray]:
    """filterpy doing the same n steps on the same matrices; returns (wall s, CPU s, final state)."""
    fresh = MainsFilter(cfg, init, ins_feedback=feedback)
    kf = KalmanFilter(dim_x=9, dim_z=6, dim_u=3)
    kf.x = fresh.x.reshape(9, 1).copy()
    kf.P = fresh.P.copy()
    prm = filt.prm
    R6 = np.diag(prm[0:6])
    Rg = np.eye(2) * prm[6]
    Hg = np.zeros((2, 9))
    Hg[0, S.X] = Hg[1, S.Y] = 1.0
    G4 = np.zeros((4, 9))
    G4[[0, 1, 2, 3], [S.U, S.V, S.X, S.Y]] = 1.0
    H2 = np.zeros((2, 9))
    reps = np.diag(prm[17:21])
    beta = filt.beta_c_rad
    zr = res.z  # type: ignore[attr-defined]
    ur = res.u  # type: ignore[attr-defined]
    psi0 = res.psi0  # type: ignore[attr-defined]
    model = None
    last_psi0 = math.nan
    dt = cfg.nav.dt_s
    t0, c0 = time.perf_counter(), time.process_time()
    for k in tqdm(range(n), desc=f"filterpy ({'feedback' if feedback else 'open-loop INS'})", leave=False,
                  mininterval=1.0):
        if psi0[k] != last_psi0:
            model = filt.vdnm.at(psi0[k])
            last_psi0 = psi0[k]
            kf.F, kf.B, kf.Q = model.phi, np.column_stack((model.gamma, model.cd)), model.qd
            H2[0], H2[1] = model.H[Meas.R_GYRO], model.H[Meas.PSI_AHRS]
        z = zr[k]
        if k > 0:
            p_prev = kf.P.copy() if feedback else None
            kf.predict(u=np.array([[ur[k, 0]], [ur[k, 1]], [1.0]]))
        else:
            p_prev = None
        if feedback:
            if p_prev is not None:
                h0, h1 = rows[k - 1, Inp.HEADING], rows[k, Inp.HEADING]
                d = h1 - h0
                c0, s0 = math.cos(h0), math.sin(h0)
                D = np.zeros((4, 9))
                D[0, S.U], D[0, S.V], D[1, S.U], D[1, S.V] = math.cos(d), math.sin(d), -math.sin(d), math.cos(d)
                D[2, [S.X, S.U, S.V, S.VC]] = 1.0, dt * c0, -dt * s0, dt * math.cos(beta)
                D[3, [S.Y, S.U, S.V, S.VC]] = 1.0, dt * s0, dt * c0, dt * math.sin(beta)
                kf.M = -model.phi @ p_prev @ D.T  # type: ignore[union-attr]
                kf.update_correlated(z[[0, 1, 3, 4]].reshape(4, 1), R=D @ p_prev @ D.T + reps, H=G4)
            y = z[[Meas.R_GYRO, Meas.PSI_AHRS]].reshape(2, 1)
            y[1, 0] = kf.x[S.PSI, 0] + kf.x[S.XH2, 0] + math.remainder(y[1, 0] - kf.x[S.PSI, 0] - kf.x[S.XH2, 0],
                                                                        2 * math.pi)
            kf.update(y, R=np.diag(prm[[Meas.R_GYRO, Meas.PSI_AHRS]]), H=H2)
        else:
            zz = z.reshape(6, 1).copy()
            hx = kf.x[S.PSI, 0] + kf.x[S.XH2, 0]
            zz[5, 0] = hx + math.remainder(zz[5, 0] - hx, 2 * math.pi)  # the wrapped heading residual
            kf.update(zz, R=R6, H=model.H)  # type: ignore[union-attr]
        if rows[k, Inp.GPS_VALID] != 0.0:
            kf.update(rows[k, [Inp.GPS_N, Inp.GPS_E]].reshape(2, 1), R=Rg, H=Hg)
    return time.perf_counter() - t0, time.process_time() - c0, kf.x.ravel()


def time_online(cfg: Config, rows: np.ndarray, init: StrategyInit, n: int) -> OnlineTimes:
    """Microseconds per step, wall and CPU: ``MainsFilter.step_raw``, ``MainsStrategy.step`` on messages, and
    ``MainsStrategy.step_row`` (what the vehicle tick calls)."""
    n = min(n, len(rows))
    f = MainsFilter(cfg, init)
    for r in rows[:50]:
        f.step_raw(r)
    f = MainsFilter(cfg, init)
    t0, c0 = time.perf_counter(), time.process_time()
    for r in rows[:n]:
        f.step_raw(r)
    raw_us = 1e6 * (time.perf_counter() - t0) / n
    raw_cpu_us = 1e6 * (time.process_time() - c0) / n
    origin = Origin(cfg.sensors.gps.origin_lat_deg, cfg.sensors.gps.origin_lon_deg)
    imus, cmds, fixes = [], [], []
    for r in rows[:n]:
        imus.append(ImuSample(t_s=r[Inp.T], quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=r[Inp.ROLL],
                              pitch_rad=r[Inp.PITCH], heading_rad=r[Inp.HEADING],
                              gyro_frd_radps=(0.0, 0.0, r[Inp.R_GYRO]),
                              accel_frd_mps2=(r[Inp.FX], r[Inp.FY], r[Inp.FZ])))
        cmds.append(ActuatorCommand(t_s=r[Inp.T], thruster_rpm=r[Inp.N_CMD], rudder_rad=r[Inp.D_CMD],
                                    stern_plane_rad=0.0))
        if r[Inp.GPS_VALID]:
            lat, lon = origin.to_geodetic(r[Inp.GPS_N], r[Inp.GPS_E])
            fixes.append(GpsFix(t_s=r[Inp.T], lat_deg=lat, lon_deg=lon))
        else:
            fixes.append(None)
    s = MainsStrategy(cfg, origin, init)
    t0, c0 = time.perf_counter(), time.process_time()
    for imu, cmd, fix in zip(imus, cmds, fixes, strict=True):
        s.step(imu, cmd, fix)
    strat = 1e6 * (time.perf_counter() - t0) / n, 1e6 * (time.process_time() - c0) / n
    # the vehicle tick's call: the shared input row into a preallocated estimate row (covariance included)
    s = MainsStrategy(cfg, origin, init)
    out = np.empty((n, 1, EST_WIDTH))
    t0, c0 = time.perf_counter(), time.process_time()
    for k, r in enumerate(rows[:n]):
        s.step_row(r, out, k, 0)
    row = 1e6 * (time.perf_counter() - t0) / n, 1e6 * (time.process_time() - c0) / n
    return OnlineTimes(raw_us, raw_cpu_us, *strat, *row)


@dataclass(frozen=True)
class OnlineTimes:
    """Microseconds per online step, wall and CPU, of the three entry points."""

    raw_us: float  # MainsFilter.step_raw on a row
    raw_cpu_us: float
    strategy_us: float  # MainsStrategy.step on the messages, the NavEstimate built
    strategy_cpu_us: float
    row_us: float  # MainsStrategy.step_row: the tick's call, the estimate as a row
    row_cpu_us: float


def run(opts: Options, say: Say, note: Say) -> int:
    if opts.steps < 1000 or opts.repeat < 1 or opts.online_steps < 100:
        raise BenchError(f"steps {opts.steps}, repeat {opts.repeat}, online_steps {opts.online_steps}: steps must be "
                         "at least 1000, repeat at least 1, online_steps at least 100")
    n_ref = opts.steps if opts.filterpy_steps is None else opts.filterpy_steps
    if not 100 <= n_ref <= opts.steps:
        raise BenchError(f"filterpy_steps {n_ref}: allowed [100, steps]")
    full = load_config()
    # the comparison with filterpy is the paper's filter, whose steps the replica repeats: nine states, the linear
    # surge row (the replica has neither the error states nor nav.surge_follows_speed's correction); the default
    # filter is timed beside it
    cfg = replace(full, {"nav": {"bias_states": False, "surge_follows_speed": False}})
    t0 = time.perf_counter()
    rows, init = s1_inputs(cfg, opts.steps, opts.seed)
    say(f"input: S1 manoeuvre flown by the NLDM, {opts.steps} AHRS samples ({opts.steps * cfg.nav.dt_s / 60:.1f} "
          f"min), {int(rows[:, Inp.GPS_VALID].sum())} GPS fixes; built in {time.perf_counter() - t0:.1f} s")
    ok = True
    for feedback in (True, False):
        label = "feedback (default)" if feedback else "open-loop INS (the paper's filter)"
        best, best_cpu, filt, res = time_batch(cfg, rows, init, feedback, opts.repeat)
        if feedback:
            best9 = best
        rebuilds, builds = filt.counters["rebuilds"], filt.vdnm.builds
        ref_s, ref_cpu, x_ref = filterpy_replay(cfg, rows, init, filt, res, feedback, n_ref)
        ours_sps = opts.steps / best
        ref_sps = n_ref / ref_s
        x_ours = res.x[n_ref - 1]  # type: ignore[attr-defined]
        dpos = float(np.hypot(x_ours[S.X] - x_ref[S.X], x_ours[S.Y] - x_ref[S.Y]))
        say(f"[{label}]")
        say(f"  MA-INS batch replay: {best:.3f} s wall ({best_cpu:.3f} s CPU) for {opts.steps} steps = "
              f"{ours_sps:,.0f} steps/s ({1e6 / ours_sps:.2f} us/step; {rebuilds} operating-point changes, "
              f"{builds} models built; best of {opts.repeat})")
        say(f"  filterpy KalmanFilter, same steps and matrices: {ref_s:.2f} s wall ({ref_cpu:.2f} s CPU) for {n_ref} "
              f"steps = {ref_sps:,.0f} steps/s ({1e6 / ref_sps:.1f} us/step)")
        cpu_ratio = (ref_cpu / n_ref) / (best_cpu / opts.steps) if best_cpu > 0 else math.inf
        say(f"  ratio: {ours_sps / ref_sps:.1f}x wall, {cpu_ratio:.1f}x CPU   same work: final position differs by "
              f"{dpos:.2e} m, V_c by {abs(x_ours[S.VC] - x_ref[S.VC]):.2e} m/s")
        if feedback:
            say(f"  goal: 180 000 steps in 0.4 s or less and 8x filterpy or more -> "
                  f"{'met' if best * 180_000 / opts.steps <= 0.4 and ours_sps / ref_sps >= 8 else 'NOT met'}")
        ok = ok and dpos < 1.0
    best_full, cpu_full, _, _ = time_batch(full, rows, init, True, opts.repeat)
    say(f"[the default filter: bias_states {full.nav.bias_states}, surge_follows_speed "
          f"{full.nav.surge_follows_speed}]\n  MA-INS batch replay: {best_full:.3f} s wall ({cpu_full:.3f} s CPU) for "
          f"{opts.steps} steps, {best_full / best9:.2f}x the paper's filter with feedback")
    on = time_online(full, rows, init, opts.online_steps)
    say(f"online: MainsFilter.step_raw {on.raw_us:.1f} us/step wall ({on.raw_cpu_us:.1f} CPU); MainsStrategy.step "
          f"on messages {on.strategy_us:.1f} us/step wall ({on.strategy_cpu_us:.1f} CPU; includes the INS, GPS to NED "
          f"and the NavEstimate); MainsStrategy.step_row, the tick's call, {on.row_us:.1f} us/step wall "
          f"({on.row_cpu_us:.1f} CPU) ({opts.online_steps} steps)")
    say(f"goal: online step 20 us or less -> {'met' if on.strategy_us <= 20.0 else 'NOT met'}")
    return 0 if ok else 1
