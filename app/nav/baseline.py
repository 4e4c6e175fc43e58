"""Baseline: INS + 3-DOF NLDM error-state EKF (the paper's comparison; Hegrenaes and Hallingstad, IEEE JOE 2011).

The INS (``app/nav/ins.py``) is the core and runs open loop between corrections; the reduced nonlinear
model (``app/nav/model3dof.py``), driven by ``n`` and ``delta`` through the actuator models, gives the
water-relative body velocity ``v_r^m``; an EKF over the INS errors and the current fuses

    z = v_ins^n - R(psi_ins) v_r^m  =  dv + v_c - dpsi J R(psi_ins) v_r^m + noise,   J = [[0, -1], [1, 0]]

and corrects the INS after every update (position, velocity, heading correction, accelerometer bias),
then zeroes the error states (the current is a total state and keeps its value). The fed-back heading
correction and bias estimates are the means of Gauss-Markov processes, so between updates they decay
with the processes' time constants (``exp(-dT / T)``); only then is the residual errors' model below
right. Without the decay the accumulated corrections random-walk and the AHRS heading's absolute bound
is lost (docs/notes.md, 'The baseline').

State (errors are INS estimate minus truth): ``e = [dN, dE, dv_N, dv_E, dpsi, db_x, db_y, v_cN, v_cE]``::

    dp_dot   = dv
    dv_dot   = dpsi J f^n - R(psi) db                    (f^n: the INS's horizontal specific force)
    dpsi_dot = -dpsi / T_psi + w_psi                     (AHRS heading error, Gauss-Markov)
    db_dot   = -db / T_b + w_b                           (horizontal accelerometer biases, body axes)
    v_c_dot  = -mu v_c + w_c                             (NED current, mu = nav.current_mu_per_s)

discretised as ``Phi = I + F dT``, ``Q_d = Q_c dT`` (100 Hz; F is nearly constant over a step).
GPS (when used): ``z = p_ins - p_gps = dp``, ``R = nav.gps_variance_m2 I``.

Assumptions where the source is silent, written down:

- The 3-DOF model runs open loop from the actuator commands (its own ``u, v, r``; it is not fed the
  gyro), so it is an aiding sensor independent of the INS; its velocity error is treated as white
  measurement noise of ``nav.baseline.model_velocity_std_mps`` per NED axis at every AHRS sample.
- Roll and pitch errors of the AHRS leak ``g`` into the horizontal channels like a bias in body axes;
  they are not separate states, the bias states absorb them together with the turn-on bias, so the bias
  model is set by the leak (``nav.baseline.accel_bias_*``: std the rss of the two, time constant the
  AHRS levelling's 60 s), not by the constant turn-on bias: a slower bias model cannot follow the leak,
  and on a straight leg the EKF then explains the cross-track part by heading (they look alike there).
- The heading error is one Gauss-Markov state; the AHRS's deviation curve (heading dependent) is not
  modelled, as for the MA-INS (the estimators are not told the curve).
- The vertical channel is out of scope (depth from the pressure sensor), as in the paper's comparison.
- The current is a NED vector (speed and direction both estimated), unlike the MA-INS's speed-only state.
"""

from __future__ import annotations

import math
from enum import IntEnum

import numba
import numpy as np

from app.config import Config
from app.nav.base import StrategyInit
from app.nav.ins import INS_OK, INS_REJECTED, InsIdx, ins_step, new_ins_state
from app.nav.kfcore import is_spd, spd_repair, update_scalar_joseph
from app.nav.model3dof import Model3Dof, actuator_step, rk4_3dof
from app.vehicle_model import derive
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, GpsFix, ImuSample, NavEstimate, NavHealth


class E(IntEnum):
    """Index of the baseline EKF's state."""

    DN = 0
    DE = 1
    DVN = 2
    DVE = 3
    DPSI = 4
    DBX = 5
    DBY = 6
    VCN = 7
    VCE = 8


N_E = len(E)


class BPrm(IntEnum):
    DT = 0
    MAX_GAP = 1
    R_MODEL = 2  # variance per axis
    R_GPS = 3
    Q_ACC = 4  # accel white noise density^2
    T_PSI = 5
    Q_PSI = 6
    T_B = 7
    Q_B = 8
    MU = 9
    Q_C = 10
    USE_GPS = 11
    LAG = 12
    SPD_EVERY = 13


N_BPRM = len(BPrm)

# measurement rows of the EKF (kfcore's sparse-row layout: state indices, their count last)
BASELINE_HIDX = np.array([[E.DVN, E.VCN, E.DPSI, 3], [E.DVE, E.VCE, E.DPSI, 3], [E.DN, 0, 0, 1], [E.DE, 0, 0, 1]],
                         dtype=np.int64)
BASELINE_HV = np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])  # dpsi set per step

# flags, as the MA-INS's
FLAG_REJECTED = 1
FLAG_REPAIRED = 2
FLAG_GPS = 8
FLAG_IMU_REJECTED = 32


@numba.njit(cache=True)
def baseline_step(e: np.ndarray, P: np.ndarray, ins: np.ndarray, nu: np.ndarray, act: np.ndarray,
                  aux: np.ndarray, cnt: np.ndarray, prm: np.ndarray, p3: np.ndarray, minv3: np.ndarray,
                  strip_x: np.ndarray, strip_w: np.ndarray, inp: np.ndarray, F: np.ndarray, T: np.ndarray,
                  L: np.ndarray, w: np.ndarray, idx: np.ndarray, hv: np.ndarray) -> int:
    """One AHRS sample: model, INS, EKF predict, model-velocity update, GPS update, INS correction.

    ``aux = [t, init, cmd_n, cmd_d, gps_t]``; ``inp`` as the MA-INS's input row (``mains.Inp``); work
    arrays ``F``, ``T`` (n x n), ``L`` (2 x n x n), ``w`` (3 x n); ``idx``/``hv`` the measurement rows
    (``BASELINE_HIDX``/``BASELINE_HV``: model velocity north and east, GPS north and east).
    """
    w1 = w[0]
    flags = 0
    cnt[0] += 1
    t = inp[0]
    roll, pitch, heading = inp[1], inp[2], inp[3]
    fx, fy, fz = inp[5], inp[6], inp[7]
    if not (math.isfinite(t) and math.isfinite(roll) and math.isfinite(pitch) and math.isfinite(heading)
            and math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)):
        cnt[1] += 1
        return FLAG_REJECTED | FLAG_IMU_REJECTED
    ncmd, dcmd = inp[8], inp[9]
    cmd_ok = math.isfinite(ncmd) and math.isfinite(dcmd)
    if not cmd_ok:
        cnt[2] += 1
        flags |= FLAG_REJECTED
    dT = prm[0]
    n = e.shape[0]
    nstep = 0
    if aux[1] == 0.0:
        aux[1] = 1.0
    else:
        dt = t - aux[0]
        if not dt > 0.0:
            cnt[6] += 1
            return flags | FLAG_REJECTED
        nstep = max(1, int(dt / dT + 0.5))
        nmax = max(1, int(prm[1] / dT + 0.5))
        if nstep > nmax:
            nstep = nmax
            cnt[5] += 1
        for _ in range(nstep):
            if prm[12] != 0.0:
                actuator_step(act, aux[3], aux[2], p3, dT)
                rk4_3dof(nu, act[0], act[1], p3, minv3, strip_x, strip_w, dT)
            else:
                rk4_3dof(nu, aux[3], aux[2], p3, minv3, strip_x, strip_w, dT)
    aux[0] = t
    if cmd_ok:
        aux[2] = ncmd
        aux[3] = dcmd

    code = ins_step(ins, t, roll, pitch, heading, fx, fy, fz, prm[1])
    psi = ins[InsIdx.PSI]
    c, s = math.cos(psi), math.sin(psi)
    if nstep > 0:
        # F of the error model at the INS's current specific force and heading; Phi = I + F h
        h = nstep * dT
        for i in range(n):
            for j in range(n):
                F[i, j] = 0.0
        fn, fe = ins[InsIdx.FN], ins[InsIdx.FE]
        F[0, 2] = 1.0
        F[1, 3] = 1.0
        F[2, 4] = -fe
        F[2, 5] = -c
        F[2, 6] = s
        F[3, 4] = fn
        F[3, 5] = -s
        F[3, 6] = -c
        F[4, 4] = -1.0 / prm[5]
        F[5, 5] = -1.0 / prm[7]
        F[6, 6] = -1.0 / prm[7]
        F[7, 7] = -prm[9]
        F[8, 8] = -prm[9]
        for i in range(n):
            for j in range(n):
                F[i, j] = F[i, j] * h + (1.0 if i == j else 0.0)
        # mean: errors are zero after the last correction; the current decays by mu
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += F[i, j] * e[j]
            w1[i] = acc
        for i in range(n):
            e[i] = w1[i]
        # the fed-back totals are the estimates of Gauss-Markov processes (the AHRS heading error, the
        # accelerometer biases): their predicted mean decays like the processes do. Without this the
        # residual errors' model (-dpsi / T, -db / T) is wrong: the accumulated corrections random-walk
        # and the AHRS heading's absolute 1 deg bound is lost.
        ins[InsIdx.HCORR] *= math.exp(-h / prm[5])
        kb = math.exp(-h / prm[7])
        ins[InsIdx.BX] *= kb
        ins[InsIdx.BY] *= kb
        # P = Phi P Phi^T + Q h
        for i in range(n):
            for j in range(n):
                acc = 0.0
                for k in range(n):
                    acc += F[i, k] * P[k, j]
                T[i, j] = acc
        for i in range(n):
            for j in range(i, n):
                acc = 0.0
                for k in range(n):
                    acc += T[i, k] * F[j, k]
                P[i, j] = acc
                P[j, i] = acc
        P[2, 2] += prm[4] * h
        P[3, 3] += prm[4] * h
        P[4, 4] += prm[6] * h
        P[5, 5] += prm[8] * h
        P[6, 6] += prm[8] * h
        P[7, 7] += prm[10] * h
        P[8, 8] += prm[10] * h

    updated = False
    if code == INS_OK or code == 1:
        # model-velocity aiding: z = v_ins - R(psi) v_r^m = dv + v_c - dpsi J v_r^n
        vrn = c * nu[0] - s * nu[1]
        vre = s * nu[0] + c * nu[1]
        zn = ins[InsIdx.VN] - vrn
        ze = ins[InsIdx.VE] - vre
        hv[0, 2] = vre
        hv[1, 2] = -vrn
        update_scalar_joseph(e, P, idx, hv, 0, zn, prm[2], False, w)
        update_scalar_joseph(e, P, idx, hv, 1, ze, prm[2], False, w)
        cnt[3] += 1
        updated = True
    if inp[10] != 0.0 and prm[11] != 0.0:
        gn, ge = inp[11], inp[12]
        if math.isfinite(gn) and math.isfinite(ge):
            update_scalar_joseph(e, P, idx, hv, 2, ins[InsIdx.N] - gn, prm[3], False, w)
            update_scalar_joseph(e, P, idx, hv, 3, ins[InsIdx.E] - ge, prm[3], False, w)
            cnt[4] += 1
            aux[4] = t
            flags |= FLAG_GPS
            updated = True
        else:
            cnt[7] += 1
            flags |= FLAG_REJECTED
    if updated:
        # correct the INS with the estimated errors and zero them (the current is kept)
        ins[InsIdx.N] -= e[0]
        ins[InsIdx.E] -= e[1]
        ins[InsIdx.VN] -= e[2]
        ins[InsIdx.VE] -= e[3]
        ins[InsIdx.HCORR] += e[4]
        ins[InsIdx.PSI] -= e[4]
        ins[InsIdx.BX] -= e[5]
        ins[InsIdx.BY] -= e[6]
        psi = ins[InsIdx.PSI]
        c, s = math.cos(psi), math.sin(psi)
        ins[InsIdx.U] = c * ins[InsIdx.VN] + s * ins[InsIdx.VE]
        ins[InsIdx.V] = -s * ins[InsIdx.VN] + c * ins[InsIdx.VE]
        for i in range(7):
            e[i] = 0.0

    bad = False
    for i in range(n):
        if not (P[i, i] > 0.0 and math.isfinite(P[i, i])):
            bad = True
    if not bad and cnt[0] % int(prm[13]) == 0:
        bad = not is_spd(P, L[1])
    if bad:
        spd_repair(P, 1e-12)
        cnt[8] += 1
        flags |= FLAG_REPAIRED
    return flags


class BaselineStrategy:
    """The baseline as a navigation strategy: ``step(imu, cmd, gps) -> NavEstimate``. Pure."""

    def __init__(self, cfg: Config, origin: Origin, init: StrategyInit, *, name: str = "baseline",
                 use_gps: bool | None = None) -> None:
        nav, bc = cfg.nav, cfg.nav.baseline
        self.name = name
        self.origin = origin
        self.model = Model3Dof(derive(cfg.vehicle))
        vn, ve = init.ground_velocity_ned(cfg)
        self.ins = new_ins_state(init.north_m, init.east_m, vn, ve)
        self.nu = np.array([init.u_mps, init.v_mps, init.r_radps], dtype=float)
        self.act = np.array([init.rudder_rad, init.rpm], dtype=float)
        self.aux = np.array([0.0, 0.0, init.rpm, init.rudder_rad, -math.inf])
        self.cnt = np.zeros(9, dtype=np.int64)
        vc, beta = init.current_speed(cfg), init.current_dir(cfg)
        self.e = np.zeros(N_E)
        self.e[E.VCN], self.e[E.VCE] = vc * math.cos(beta), vc * math.sin(beta)
        # the current's std: the identification's when it is known (as the MA-INS), else the config's guess
        pc = bc.p0_current_mps if init.current_speed_std_mps is None else init.current_speed_std_mps
        self.P = np.diag([bc.p0_pos_m**2, bc.p0_pos_m**2, bc.p0_vel_mps**2, bc.p0_vel_mps**2,
                          bc.heading_error_std_rad**2, bc.accel_bias_std_mps2**2, bc.accel_bias_std_mps2**2,
                          pc**2, pc**2])
        self.prm = np.zeros(N_BPRM)
        self.prm[BPrm.DT] = nav.dt_s
        self.prm[BPrm.MAX_GAP] = nav.max_gap_s
        self.prm[BPrm.R_MODEL] = bc.model_velocity_std_mps**2
        self.prm[BPrm.R_GPS] = nav.gps_variance_m2
        self.prm[BPrm.Q_ACC] = bc.accel_noise_mps2_rthz**2
        self.prm[BPrm.T_PSI] = bc.heading_error_time_s
        self.prm[BPrm.Q_PSI] = 2.0 * bc.heading_error_std_rad**2 / bc.heading_error_time_s
        self.prm[BPrm.T_B] = bc.accel_bias_time_s
        self.prm[BPrm.Q_B] = 2.0 * bc.accel_bias_std_mps2**2 / bc.accel_bias_time_s
        self.prm[BPrm.MU] = nav.current_mu_per_s
        self.prm[BPrm.Q_C] = bc.q_current_mps_rthz**2
        self.prm[BPrm.USE_GPS] = 1.0 if (nav.use_gps if use_gps is None else use_gps) else 0.0
        self.prm[BPrm.LAG] = 1.0 if nav.actuator_lag else 0.0
        self.prm[BPrm.SPD_EVERY] = nav.spd_check_every
        self.gps_timeout_s = nav.gps_timeout_s
        self._row = np.zeros(13)
        self._F = np.zeros((N_E, N_E))
        self._T = np.zeros((N_E, N_E))
        self._L = np.zeros((2, N_E, N_E))
        self._w = np.zeros((3, N_E))
        self._idx = BASELINE_HIDX.copy()
        self._hv = BASELINE_HV.copy()

    @property
    def counters(self) -> dict[str, int]:
        names = ("steps", "rej_imu", "rej_cmd", "model_updates", "gps_used", "gaps", "rej_time", "rej_gps",
                 "repairs")
        return {k: int(v) for k, v in zip(names, self.cnt, strict=True)}

    def step_raw(self, row: np.ndarray) -> int:
        m = self.model
        return baseline_step(self.e, self.P, self.ins, self.nu, self.act, self.aux, self.cnt, self.prm, m.params,
                             m.minv3, m.strip_x, m.strip_w, row, self._F, self._T, self._L, self._w, self._idx,
                             self._hv)

    def step(self, imu: ImuSample, cmd: ActuatorCommand, gps: GpsFix | None) -> NavEstimate:
        from app.nav.mains import input_row

        ne = None
        if gps is not None and self.prm[BPrm.USE_GPS] != 0.0 and gps.fix_quality > 0:
            ne = self.origin.to_ned(gps.lat_deg, gps.lon_deg)
        fl = self.step_raw(input_row(imu, cmd, ne, self._row))
        return self.estimate(imu.t_s, fl)

    def estimate(self, t_s: float, flags: int = 0) -> NavEstimate:
        s = self.ins
        north, east = float(s[InsIdx.N]), float(s[InsIdx.E])
        psi = float(s[InsIdx.PSI])
        vcn, vce = float(self.e[E.VCN]), float(self.e[E.VCE])
        c, sn = math.cos(psi), math.sin(psi)
        wn, we = s[InsIdx.VN] - vcn, s[InsIdx.VE] - vce
        lat, lon = self.origin.to_geodetic(north, east)
        h = 0
        if flags & FLAG_REJECTED:
            h |= NavHealth.REJECTED_INPUT
        if flags & FLAG_IMU_REJECTED:
            h |= NavHealth.NO_IMU
        if flags & FLAG_REPAIRED:
            h |= NavHealth.COVARIANCE_RESET
        if not self.aux[0] - self.aux[4] <= self.gps_timeout_s:
            h |= NavHealth.NO_GPS
        return NavEstimate(
            t_s=t_s, strategy=self.name, north_m=north, east_m=east,
            heading_rad=(psi + math.pi) % (2.0 * math.pi) - math.pi,
            u_mps=float(c * wn + sn * we), v_mps=float(-sn * wn + c * we), r_radps=float(self._row[4]),
            current_speed_mps=math.hypot(vcn, vce), current_dir_rad=math.atan2(vce, vcn),
            std_north_m=math.sqrt(max(self.P[E.DN, E.DN], 0.0)), std_east_m=math.sqrt(max(self.P[E.DE, E.DE], 0.0)),
            lat_deg=lat, lon_deg=lon, covariance=self.P.copy(), health=h,
        )


__all__ = ["INS_REJECTED", "BaselineStrategy", "E", "baseline_step"]
