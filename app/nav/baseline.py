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
from typing import NamedTuple

import numba
import numpy as np

from app.config import Config
from app.nav.base import (
    EST_SMALL,
    EST_WIDTH,
    N_COV,
    N_INP,
    Est,
    Inp,
    StrategyInit,
)
from app.nav.ins import INS_ANCHORED, INS_OK, INS_REJECTED, INS_SIZE, InsIdx, ins_step, new_ins_state
from app.nav.kfcore import W1, Mdl, finish_estimate_row, is_spd, predict_upper, spd_repair, update_scalar_joseph
from app.nav.mains import input_row, layout_offsets, layout_views
from app.nav.model3dof import P3, Act, Dof3, Model3Dof, actuator_step, rk4_3dof
from app.vehicle_model import derive
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, GpsFix, ImuSample, NavEstimate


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
    GPS_TIMEOUT = 14  # s without a fix: the estimate says NO_GPS


N_BPRM = len(BPrm)

class BCnt(IntEnum):
    """Index of the baseline's counters."""

    STEPS = 0
    REJ_IMU = 1
    REJ_CMD = 2
    MODEL_UPDATES = 3
    GPS_USED = 4
    GAPS = 5
    REJ_TIME = 6
    REJ_GPS = 7
    REPAIRS = 8


N_BCNT = len(BCnt)


class BAux(IntEnum):
    """Index of the baseline's auxiliary state."""

    T = 0
    INIT = 1
    CMD_N = 2  # command in force since the previous sample
    CMD_D = 3
    GPS_T = 4  # time of the last GPS update (-inf: never)


N_BAUX = len(BAux)


class BEst(IntEnum):
    """The baseline's own columns of its estimate row (``app.nav.base.Est``; NORTH, EAST, PSI: the corrected
    INS's)."""

    VN = Est.A1  # the INS's velocity over ground, NED
    VE = Est.A2
    R = Est.A3  # the gyro's rate
    VCN = Est.A4  # the current, NED
    VCE = Est.A5


class BRow(IntEnum):
    """The EKF's measurement rows (``BASELINE_HIDX``/``BASELINE_HV``)."""

    MODEL_N = 0  # model velocity, north and east
    MODEL_E = 1
    GPS_N = 2
    GPS_E = 3


N_ERR = int(E.VCN)  # the error states zeroed after a correction; the current, a total state, follows
DPSI_SLOT = 2  # where a model-velocity row holds its dpsi coefficient (set per step)
# measurement rows of the EKF (kfcore's sparse-row layout: state indices, their count last)
BASELINE_HIDX = np.array([[E.DVN, E.VCN, E.DPSI, 3], [E.DVE, E.VCE, E.DPSI, 3], [E.DN, 0, 0, 1], [E.DE, 0, 0, 1]],
                         dtype=np.int64)
BASELINE_HV = np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])  # dpsi set per step

# flags, as the MA-INS's
FLAG_REJECTED = 1
FLAG_REPAIRED = 2
FLAG_GPS = 8
FLAG_IMU_REJECTED = 32


class BState(NamedTuple):
    """What the baseline's compiled step carries from sample to sample."""

    e: np.ndarray  # E
    P: np.ndarray
    ins: np.ndarray  # InsIdx
    nu: np.ndarray  # Dof3: the 3-DOF model's water-relative velocity
    act: np.ndarray  # Act
    aux: np.ndarray  # BAux
    cnt: np.ndarray  # BCnt
    prm: np.ndarray  # BPrm


class BModel(NamedTuple):
    """The 3-DOF model's packed arrays (``Model3Dof``)."""

    p3: np.ndarray
    minv3: np.ndarray
    strip_x: np.ndarray
    strip_w: np.ndarray


class BWork(NamedTuple):
    """Work arrays: the error model ``M`` (kfcore's layout), ``T`` (n, n), ``L`` (n, n) Cholesky scratch,
    ``w`` (3, n) kfcore's rows, ``u`` (no input), the measurement rows ``idx``/``hv``."""

    M: np.ndarray
    T: np.ndarray
    L: np.ndarray
    w: np.ndarray
    u: np.ndarray
    idx: np.ndarray
    hv: np.ndarray


# One float and one int buffer hold the baseline's state, parameters and work (as the MA-INS's: numba unboxes
# each argument per call, so the online entry point takes four arrays, not twenty)
_F_LAYOUT: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("e", (N_E,)), ("P", (N_E, N_E)), ("ins", (INS_SIZE,)), ("nu", (len(Dof3),)), ("act", (len(Act),)),
    ("aux", (N_BAUX,)), ("prm", (N_BPRM,)), ("p3", (len(P3),)), ("minv3", (len(Dof3), len(Dof3))),
    ("M", (len(Mdl), N_E, N_E)), ("T", (N_E, N_E)), ("L", (N_E, N_E)), ("w", (len(W1), N_E)),
    ("hv", BASELINE_HV.shape), ("row", (N_INP,)),
)
_I_LAYOUT: tuple[tuple[str, tuple[int, ...]], ...] = (("cnt", (N_BCNT,)), ("idx", BASELINE_HIDX.shape))
_FO = layout_offsets(_F_LAYOUT)
_IO = layout_offsets(_I_LAYOUT)
O_E, O_P, O_INS, O_NU, O_ACT, O_AUX, O_PRM = (_FO["e"], _FO["P"], _FO["ins"], _FO["nu"], _FO["act"], _FO["aux"],
                                              _FO["prm"])
O_P3, O_MINV3, O_M, O_T, O_L, O_W, O_HV, O_ROW = (_FO["p3"], _FO["minv3"], _FO["M"], _FO["T"], _FO["L"], _FO["w"],
                                                  _FO["hv"], _FO["row"])
O_CNT, O_IDX = _IO["cnt"], _IO["idx"]
N_DOF3, N_ACT, N_P3, N_MDL, N_W1 = len(Dof3), len(Act), len(P3), len(Mdl), len(W1)
N_ROWS, N_HV, N_HIDX = BASELINE_HIDX.shape[0], BASELINE_HV.shape[1], BASELINE_HIDX.shape[1]


@numba.njit(cache=True, inline="always")
def _carve(fb: np.ndarray, ib: np.ndarray, strip_x: np.ndarray, strip_w: np.ndarray) -> tuple[BState, BModel, BWork]:
    """The compiled step's state, model and work as views of the two buffers (``_F_LAYOUT``, ``_I_LAYOUT``)."""
    n = N_E
    st = BState(fb[O_E:O_E + n], fb[O_P:O_P + n * n].reshape((n, n)), fb[O_INS:O_INS + INS_SIZE],
                fb[O_NU:O_NU + N_DOF3], fb[O_ACT:O_ACT + N_ACT], fb[O_AUX:O_AUX + N_BAUX], ib[O_CNT:O_CNT + N_BCNT],
                fb[O_PRM:O_PRM + N_BPRM])
    m3 = BModel(fb[O_P3:O_P3 + N_P3], fb[O_MINV3:O_MINV3 + N_DOF3 * N_DOF3].reshape((N_DOF3, N_DOF3)), strip_x,
                strip_w)
    wk = BWork(fb[O_M:O_M + N_MDL * n * n].reshape((N_MDL, n, n)), fb[O_T:O_T + n * n].reshape((n, n)),
               fb[O_L:O_L + n * n].reshape((n, n)), fb[O_W:O_W + N_W1 * n].reshape((N_W1, n)), fb[O_ROW:O_ROW],
               ib[O_IDX:O_IDX + N_ROWS * N_HIDX].reshape((N_ROWS, N_HIDX)),
               fb[O_HV:O_HV + N_ROWS * N_HV].reshape((N_ROWS, N_HV)))
    return st, m3, wk


@numba.njit(cache=True, inline="always")
def _imu_finite(inp: np.ndarray) -> bool:
    return (math.isfinite(inp[Inp.T]) and math.isfinite(inp[Inp.ROLL]) and math.isfinite(inp[Inp.PITCH])
            and math.isfinite(inp[Inp.HEADING]) and math.isfinite(inp[Inp.FX]) and math.isfinite(inp[Inp.FY])
            and math.isfinite(inp[Inp.FZ]))


@numba.njit(cache=True, inline="always")
def _model_interval(st: BState, m3: BModel, t: float) -> int:
    """The 3-DOF model over the steps since the previous sample; their number, -1 when the time does not
    advance (counted)."""
    aux, cnt, prm, nu, act = st.aux, st.cnt, st.prm, st.nu, st.act
    if aux[BAux.INIT] == 0.0:
        aux[BAux.INIT] = 1.0
        return 0
    dT = prm[BPrm.DT]
    dt = t - aux[BAux.T]
    if not dt > 0.0:
        cnt[BCnt.REJ_TIME] += 1
        return -1
    nstep = max(1, int(dt / dT + 0.5))
    nmax = max(1, int(prm[BPrm.MAX_GAP] / dT + 0.5))
    if nstep > nmax:
        nstep = nmax
        cnt[BCnt.GAPS] += 1
    for _ in range(nstep):
        if prm[BPrm.LAG] != 0.0:
            actuator_step(act, aux[BAux.CMD_D], aux[BAux.CMD_N], m3.p3, dT)
            rk4_3dof(nu, act[Act.RUDDER], act[Act.RPM], m3.p3, m3.minv3, m3.strip_x, m3.strip_w, dT)
        else:
            rk4_3dof(nu, aux[BAux.CMD_D], aux[BAux.CMD_N], m3.p3, m3.minv3, m3.strip_x, m3.strip_w, dT)
    return nstep


@numba.njit(cache=True, inline="always")
def _error_model(M: np.ndarray, ins: np.ndarray, prm: np.ndarray, h: float) -> None:
    """``Phi = I + F h`` of the error model at the INS's specific force and heading, and ``Q_d = Q_c h``."""
    n = M.shape[1]
    F = M[Mdl.PHI]
    for i in range(n):
        for j in range(n):
            F[i, j] = 0.0
            M[Mdl.Q, i, j] = 0.0
    psi = ins[InsIdx.PSI]
    c, s = math.cos(psi), math.sin(psi)
    fn, fe = ins[InsIdx.FN], ins[InsIdx.FE]
    F[E.DN, E.DVN] = 1.0
    F[E.DE, E.DVE] = 1.0
    F[E.DVN, E.DPSI] = -fe
    F[E.DVN, E.DBX] = -c
    F[E.DVN, E.DBY] = s
    F[E.DVE, E.DPSI] = fn
    F[E.DVE, E.DBX] = -s
    F[E.DVE, E.DBY] = -c
    F[E.DPSI, E.DPSI] = -1.0 / prm[BPrm.T_PSI]
    F[E.DBX, E.DBX] = -1.0 / prm[BPrm.T_B]
    F[E.DBY, E.DBY] = -1.0 / prm[BPrm.T_B]
    F[E.VCN, E.VCN] = -prm[BPrm.MU]
    F[E.VCE, E.VCE] = -prm[BPrm.MU]
    for i in range(n):
        for j in range(n):
            F[i, j] = F[i, j] * h + (1.0 if i == j else 0.0)
    for i, q in ((E.DVN, BPrm.Q_ACC), (E.DVE, BPrm.Q_ACC), (E.DPSI, BPrm.Q_PSI), (E.DBX, BPrm.Q_B),
                 (E.DBY, BPrm.Q_B), (E.VCN, BPrm.Q_C), (E.VCE, BPrm.Q_C)):
        M[Mdl.Q, i, i] = prm[q] * h


@numba.njit(cache=True, inline="always")
def _predict(st: BState, wk: BWork, nstep: int) -> None:
    """The EKF's prediction over ``nstep`` periods (kfcore's ``predict_upper``); the fed-back totals decay.

    The fed-back totals are the estimates of Gauss-Markov processes (the AHRS heading error, the
    accelerometer biases): their predicted mean decays like the processes do. Without this the residual
    errors' model (-dpsi / T, -db / T) is wrong: the accumulated corrections random-walk and the AHRS
    heading's absolute 1 deg bound is lost."""
    ins, prm = st.ins, st.prm
    h = nstep * prm[BPrm.DT]
    _error_model(wk.M, ins, prm, h)
    ins[InsIdx.HCORR] *= math.exp(-h / prm[BPrm.T_PSI])
    kb = math.exp(-h / prm[BPrm.T_B])
    ins[InsIdx.BX] *= kb
    ins[InsIdx.BY] *= kb
    predict_upper(st.e, st.P, wk.M, wk.u, wk.w, wk.T)


@numba.njit(cache=True, inline="always")
def _model_update(st: BState, wk: BWork) -> None:
    """Model-velocity aiding: ``z = v_ins - R(psi) v_r^m = dv + v_c - dpsi J v_r^n``."""
    ins, nu, hv = st.ins, st.nu, wk.hv
    psi = ins[InsIdx.PSI]
    c, s = math.cos(psi), math.sin(psi)
    vrn = c * nu[Dof3.SURGE] - s * nu[Dof3.SWAY]
    vre = s * nu[Dof3.SURGE] + c * nu[Dof3.SWAY]
    hv[BRow.MODEL_N, DPSI_SLOT] = vre
    hv[BRow.MODEL_E, DPSI_SLOT] = -vrn
    r = st.prm[BPrm.R_MODEL]
    update_scalar_joseph(st.e, st.P, wk.idx, hv, BRow.MODEL_N, ins[InsIdx.VN] - vrn, r, False, wk.w)
    update_scalar_joseph(st.e, st.P, wk.idx, hv, BRow.MODEL_E, ins[InsIdx.VE] - vre, r, False, wk.w)
    st.cnt[BCnt.MODEL_UPDATES] += 1


@numba.njit(cache=True, inline="always")
def _gps_update(st: BState, wk: BWork, inp: np.ndarray) -> int:
    """The fix, when one came with the row: FLAG_GPS, FLAG_REJECTED (not finite) or 0."""
    if not (inp[Inp.GPS_VALID] != 0.0 and st.prm[BPrm.USE_GPS] != 0.0):
        return 0
    gn, ge = inp[Inp.GPS_N], inp[Inp.GPS_E]
    if not (math.isfinite(gn) and math.isfinite(ge)):
        st.cnt[BCnt.REJ_GPS] += 1
        return FLAG_REJECTED
    r = st.prm[BPrm.R_GPS]
    update_scalar_joseph(st.e, st.P, wk.idx, wk.hv, BRow.GPS_N, st.ins[InsIdx.N] - gn, r, False, wk.w)
    update_scalar_joseph(st.e, st.P, wk.idx, wk.hv, BRow.GPS_E, st.ins[InsIdx.E] - ge, r, False, wk.w)
    st.cnt[BCnt.GPS_USED] += 1
    st.aux[BAux.GPS_T] = inp[Inp.T]
    return FLAG_GPS


@numba.njit(cache=True, inline="always")
def _correct_ins(e: np.ndarray, ins: np.ndarray) -> None:
    """Correct the INS with the estimated errors and zero them (the current, a total state, is kept)."""
    ins[InsIdx.N] -= e[E.DN]
    ins[InsIdx.E] -= e[E.DE]
    ins[InsIdx.VN] -= e[E.DVN]
    ins[InsIdx.VE] -= e[E.DVE]
    ins[InsIdx.HCORR] += e[E.DPSI]
    ins[InsIdx.PSI] -= e[E.DPSI]
    ins[InsIdx.BX] -= e[E.DBX]
    ins[InsIdx.BY] -= e[E.DBY]
    psi = ins[InsIdx.PSI]
    c, s = math.cos(psi), math.sin(psi)
    ins[InsIdx.U] = c * ins[InsIdx.VN] + s * ins[InsIdx.VE]
    ins[InsIdx.V] = -s * ins[InsIdx.VN] + c * ins[InsIdx.VE]
    for i in range(N_ERR):
        e[i] = 0.0


@numba.njit(cache=True, inline="always")
def _hygiene(st: BState, wk: BWork) -> int:
    """An eigenvalue floor when the diagonal or the periodic Cholesky test fails; FLAG_REPAIRED or 0."""
    P = st.P
    bad = False
    for i in range(P.shape[0]):
        if not (P[i, i] > 0.0 and math.isfinite(P[i, i])):
            bad = True
    if not bad and st.cnt[BCnt.STEPS] % int(st.prm[BPrm.SPD_EVERY]) == 0:
        bad = not is_spd(P, wk.L)
    if not bad:
        return 0
    spd_repair(P, 1e-12)
    st.cnt[BCnt.REPAIRS] += 1
    return FLAG_REPAIRED


@numba.njit(cache=True)
def baseline_step(st: BState, m3: BModel, wk: BWork, inp: np.ndarray) -> int:
    """One AHRS sample (``inp``: the MA-INS's input row, ``mains.Inp``): model, INS, EKF predict,
    model-velocity update, GPS update, INS correction; returns FLAG_* bits."""
    aux, cnt = st.aux, st.cnt
    flags = 0
    cnt[BCnt.STEPS] += 1
    if not _imu_finite(inp):
        cnt[BCnt.REJ_IMU] += 1
        return FLAG_REJECTED | FLAG_IMU_REJECTED
    t = inp[Inp.T]
    ncmd, dcmd = inp[Inp.N_CMD], inp[Inp.D_CMD]
    cmd_ok = math.isfinite(ncmd) and math.isfinite(dcmd)
    if not cmd_ok:
        cnt[BCnt.REJ_CMD] += 1
        flags |= FLAG_REJECTED
    nstep = _model_interval(st, m3, t)
    if nstep < 0:
        return flags | FLAG_REJECTED
    aux[BAux.T] = t
    if cmd_ok:
        aux[BAux.CMD_N] = ncmd
        aux[BAux.CMD_D] = dcmd
    code = ins_step(st.ins, t, inp[Inp.ROLL], inp[Inp.PITCH], inp[Inp.HEADING], inp[Inp.FX], inp[Inp.FY],
                    inp[Inp.FZ], st.prm[BPrm.MAX_GAP])
    if nstep > 0:
        _predict(st, wk, nstep)
    updated = False
    if code in (INS_OK, INS_ANCHORED):
        _model_update(st, wk)
        updated = True
    g = _gps_update(st, wk, inp)
    flags |= g
    if updated or g == FLAG_GPS:
        _correct_ins(st.e, st.ins)
    return flags | _hygiene(st, wk)


@numba.njit(cache=True)
def baseline_online(fb: np.ndarray, ib: np.ndarray, strip_x: np.ndarray, strip_w: np.ndarray) -> int:
    """The buffer's input row through ``baseline_step`` (the online entry point: four arguments to unbox)."""
    st, m3, wk = _carve(fb, ib, strip_x, strip_w)
    return baseline_step(st, m3, wk, fb[O_ROW:O_ROW + N_INP])


@numba.njit(cache=True, inline="always")
def _estimate_row(o: np.ndarray, t: float, r_gyro: float, st: BState, fl: int) -> None:
    """The estimate row (``BEst``, ``Est``; the covariance when the row is ``EST_WIDTH`` wide) after a step."""
    ins, e, P, aux, prm = st.ins, st.e, st.P, st.aux, st.prm
    o[Est.T] = t
    o[Est.NORTH] = ins[InsIdx.N]
    o[Est.EAST] = ins[InsIdx.E]
    o[Est.PSI] = ins[InsIdx.PSI]
    o[BEst.VN] = ins[InsIdx.VN]
    o[BEst.VE] = ins[InsIdx.VE]
    o[BEst.R] = r_gyro
    o[BEst.VCN] = e[E.VCN]
    o[BEst.VCE] = e[E.VCE]
    o[Est.A6] = math.nan
    o[Est.VAR_N] = P[E.DN, E.DN]
    o[Est.VAR_E] = P[E.DE, E.DE]
    finish_estimate_row(o, P, fl & FLAG_REJECTED != 0, fl & FLAG_IMU_REJECTED != 0, fl & FLAG_REPAIRED != 0,
                        aux[BAux.T] - aux[BAux.GPS_T], prm[BPrm.GPS_TIMEOUT])


@numba.njit(cache=True)
def baseline_online_row(fb: np.ndarray, ib: np.ndarray, strip_x: np.ndarray, strip_w: np.ndarray, row: np.ndarray,
                        out: np.ndarray, slot: int, j: int) -> None:
    """The tick's input row through ``baseline_step``, the estimate into ``out[slot, j]`` (``BEst``, ``Est``;
    the covariance when the row is ``EST_WIDTH`` wide): the strategy's one call per sample."""
    st, m3, wk = _carve(fb, ib, strip_x, strip_w)
    fl = baseline_step(st, m3, wk, row)
    _estimate_row(out[slot, j], row[Inp.T], row[Inp.R_GYRO], st, fl)


@numba.njit(cache=True)
def baseline_estimate_row(fb: np.ndarray, ib: np.ndarray, strip_x: np.ndarray, strip_w: np.ndarray, t: float,
                          flags: int, out: np.ndarray) -> None:
    """The estimate row of the present state (after ``step_raw``) into ``out``, as the step writes it."""
    st, _, _ = _carve(fb, ib, strip_x, strip_w)
    _estimate_row(out, t, fb[O_ROW + Inp.R_GYRO], st, flags)


class BaselineStrategy:
    """The baseline as a navigation strategy: ``step(imu, cmd, gps) -> NavEstimate``. Pure."""

    def __init__(self, cfg: Config, origin: Origin, init: StrategyInit, *, name: str = "baseline",
                 use_gps: bool | None = None) -> None:
        nav, bc = cfg.nav, cfg.nav.baseline
        self.name = name
        self.origin = origin
        self.model = m = Model3Dof(derive(cfg.vehicle))
        self._fbuf = np.zeros(_FO["_size"])
        self._ibuf = np.zeros(_IO["_size"], dtype=np.int64)
        fv = layout_views(self._fbuf, _F_LAYOUT, _FO)
        iv = layout_views(self._ibuf, _I_LAYOUT, _IO)
        self.e, self.P, self.ins, self.nu, self.act = fv["e"], fv["P"], fv["ins"], fv["nu"], fv["act"]
        self.aux, self.prm, self.cnt, self._row = fv["aux"], fv["prm"], iv["cnt"], fv["row"]
        fv["p3"][:], fv["minv3"][:] = m.params, m.minv3
        fv["hv"][:], iv["idx"][:] = BASELINE_HV, BASELINE_HIDX
        self._strip_x, self._strip_w = m.strip_x, m.strip_w
        vn, ve = init.ground_velocity_ned(cfg)
        self.ins[:] = new_ins_state(init.north_m, init.east_m, vn, ve)
        self.nu[:] = init.u_mps, init.v_mps, init.r_radps
        self.act[:] = init.rudder_rad, init.rpm
        self.aux[BAux.CMD_N], self.aux[BAux.CMD_D], self.aux[BAux.GPS_T] = init.rpm, init.rudder_rad, -math.inf
        vc, beta = init.current_speed(cfg), init.current_dir(cfg)
        self.e[E.VCN], self.e[E.VCE] = vc * math.cos(beta), vc * math.sin(beta)
        # the current's std: the identification's when it is known (as the MA-INS), else the config's guess
        pc = bc.p0_current_mps if init.current_speed_std_mps is None else init.current_speed_std_mps
        self.P[:] = np.diag([bc.p0_pos_m**2, bc.p0_pos_m**2, bc.p0_vel_mps**2, bc.p0_vel_mps**2,
                             bc.heading_error_std_rad**2, bc.accel_bias_std_mps2**2, bc.accel_bias_std_mps2**2,
                             pc**2, pc**2])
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
        self.prm[BPrm.GPS_TIMEOUT] = nav.gps_timeout_s
        self.has_covariance = True
        self._own = np.empty((1, 1, EST_WIDTH))  # step()'s own estimate row

    @property
    def counters(self) -> dict[str, int]:
        return {c.name.lower(): int(self.cnt[c]) for c in BCnt}

    def step_raw(self, row: np.ndarray) -> int:
        """One input row (``mains.Inp`` columns); returns the FLAG_* bits."""
        self._row[:] = row
        return self.step_buffered()

    def step_buffered(self) -> int:
        """Step on the row already written into ``self._row`` (saves a copy on the online path)."""
        return baseline_online(self._fbuf, self._ibuf, self._strip_x, self._strip_w)

    def step(self, imu: ImuSample, cmd: ActuatorCommand, gps: GpsFix | None) -> NavEstimate:
        ne = None
        if gps is not None and self.prm[BPrm.USE_GPS] != 0.0 and gps.fix_quality > 0:
            ne = self.origin.to_ned(gps.lat_deg, gps.lon_deg)
        input_row(imu, cmd, ne, self._row)
        self.step_row(self._row, self._own, 0, 0)
        return self.estimate_from(self._own[0, 0])

    def step_row(self, row: np.ndarray, out: np.ndarray, slot: int, j: int) -> None:
        """One sample on the tick's input row (``Inp``), the estimate into ``out[slot, j]``
        (``app.nav.base.RowStrategy``)."""
        baseline_online_row(self._fbuf, self._ibuf, self._strip_x, self._strip_w, row, out, slot, j)

    def shift_heading_reference(self, delta_rad: float) -> None:
        """The AHRS heading reads ``delta_rad`` less from the next sample on (a heading offset A learnt and applied
        by the tick): the fed-back heading correction moves with it, so the INS heading (the AHRS's less the
        correction) is what it was (as ``MainsStrategy.shift_heading_reference``)."""
        self.ins[InsIdx.HCORR] -= delta_rad

    def estimate(self, t_s: float, flags: int = 0) -> NavEstimate:
        """The estimate of the present state (after ``step_raw``), ``flags`` its step's."""
        baseline_estimate_row(self._fbuf, self._ibuf, self._strip_x, self._strip_w, t_s, flags, self._own[0, 0])
        return self.estimate_from(self._own[0, 0])

    def estimate_from(self, r: np.ndarray) -> NavEstimate:
        """The ``NavEstimate`` of an estimate row this strategy wrote (``BEst``)."""
        t, north, east, psi, vn, ve, rate, vcn, vce, _, var_n, var_e, health = r[:EST_SMALL].tolist()
        c, sn = math.cos(psi), math.sin(psi)
        wn, we = vn - vcn, ve - vce
        lat, lon = self.origin.to_geodetic(north, east)
        cov = r[Est.COV:EST_WIDTH].reshape((N_COV, N_COV)).copy() if r.shape[0] >= EST_WIDTH else None
        return NavEstimate(
            t_s=t, strategy=self.name, north_m=north, east_m=east,
            heading_rad=(psi + math.pi) % (2.0 * math.pi) - math.pi,
            u_mps=c * wn + sn * we, v_mps=-sn * wn + c * we, r_radps=rate,
            current_speed_mps=math.hypot(vcn, vce), current_dir_rad=math.atan2(vce, vcn),
            std_north_m=math.sqrt(max(var_n, 0.0)), std_east_m=math.sqrt(max(var_e, 0.0)),
            lat_deg=lat, lon_deg=lon, covariance=cov, health=int(health),
        )


__all__ = ["INS_REJECTED", "BaselineStrategy", "E", "baseline_step"]
