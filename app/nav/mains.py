"""MA-INS: the paper's Kalman filter over the VDNM, with the sea-current speed as a state.

Per AHRS sample (``t_s`` on the navigation timeline):

1. predict with the discretised VDNM (``app/nav/vdnm.py``) over the interval since the previous sample,
   driven by the command in force over it (``n``, ``delta``; passed first through the vehicle file's
   actuator lags when ``nav.actuator_lag``, so the model sees the shaft speed and rudder the plant has,
   not the step the controller asked for). A gap of ``k`` periods is ``k`` predictions (up to
   ``nav.max_gap_s``; longer gaps are counted and truncated);
2. the strapdown INS (``app/nav/ins.py``) integrates the sample;
3. update with ``z = [u_ins, v_ins, r_gyro, x_ins, y_ins, psi_ahrs]``, the heading residual wrapped to
   [-pi, pi); with a GPS fix, a second update with ``[x_gps, y_gps]``, ``R = nav.gps_variance_m2 I``
   (beyond the paper);
4. with ``nav.ins_feedback``, the INS is reset to the estimate (position, water-relative velocity);
5. covariance hygiene: every update is Joseph form with a symmetric result (``app/nav/kfcore.py``); a
   non-positive or non-finite diagonal, or a failed Cholesky test every ``nav.spd_check_every`` steps,
   triggers an eigenvalue floor, counted and flagged ``COVARIANCE_RESET``;
6. when ``|ssa(psi_hat - psi0)| > nav.relinearise_deg`` the operating point moves to ``psi_hat``
   (cached rebuild, the heading state is re-expressed within pi of the new ``psi0``).

The INS rows, two variants (both kept, so that they can be compared):

- ``nav.ins_feedback = false``, the INS open loop: ``u_ins = u + V_c cos(beta_c - psi0)``,
  ``v_ins = v + V_c sin(beta_c - psi0)``, ``x_ins = x``, ``y_ins = y`` exactly as the paper writes them (H in
  ``vdnm.measurement_matrix``), with the diagonal ``R`` of ``nav.noise.r_*_ins``. An MTi-class INS runs
  away within a minute (3 mg of turn-on bias), and this variant with it.
- ``nav.ins_feedback = true`` (default), the INS reset to the estimate after each update. Then the INS
  measurement is the previous estimate plus the INS's own increment: its error is the filter's previous
  error, correlated with the prior. Treated as independent (as the paper's plain update would), the filter
  takes its own estimate back as fresh information 100 times a second: its position std collapses and
  the GPS fixes are ignored (figures: docs/notes.md, 'The MA-INS'). So the four INS rows are one update with that
  correlation modelled exactly (``kfcore.update_block_correlated``: ``M = -Phi P_prev D^T``, the form of
  filterpy's ``update_correlated``) and only the increments' errors as noise (``nav.noise.r_d*``).
  And the fed-back INS carries the water-relative velocity ``R(psi) [u, v]`` (its position drifting with
  the estimated current), so its rows are ``u, v, x, y`` of the state: accelerometers cannot see a
  steady current, and an INS fed the filter's current would rotate it with every turn, which the
  fixed-``psi0`` projection ``cos(beta_c - psi0)`` would read as information about ``V_c``. The current
  speed is then observed, physically, through absolute position: the GPS fixes against the model.
  The gyro and AHRS rows are independent of the feedback and stay scalar updates.

Error states (``nav.bias_states``; beyond the paper; docs/mathematics.md, 'The error states'). The AHRS heading
error (0.3 deg of Gauss-Markov over 300 s in the sensor model, on top of what the learnt deviation curve leaves)
and the GPS error (most of its 5.26 m^2 a Gauss-Markov over 60 s) are slow. Taken for white noise, as the paper's
filter takes them, a heading read 100 times a second and a fix once a second are averaged into a certainty neither
has: the position std at the surface settles far below the GPS's slow wander (the position NEES is far above its
band). With the option, four states follow the nine: ``b_psi`` (the AHRS row measures ``psi + xh2 + b_psi``) and
``b_n``, ``b_e`` (a fix measures ``x + b_n``, ``y + b_e``, with only the white part of ``gps_variance_m2`` as its
variance), each a first-order Gauss-Markov discretised exactly; and the current across ``beta_c`` (``VCX``, towards
``beta_c + 90 deg``), which moves the position as ``V_c`` does along it and wanders as ``V_c`` does. Without it the
water's flow across the identified direction (a degree or two of identification error, the current's own wander)
has nowhere to go, and the NEES grows through the mission (the figures, part by part: docs/figures.md). The
published current is then the vector; the published state and covariance stay the nine of ``NavState``.
Without a learnt deviation curve (``StrategyInit.heading_calibrated`` false: the paper's experiments, a vehicle
before its first circle) the AHRS's error is the compass's whole curve: ``b_psi`` is sized for it
(``nav.heading_bias_uncalibrated_std_deg``) and the fed-back INS turns by the AHRS heading less ``b_psi``, with
that state's column in the INS position rows, so the GPS track sees it (docs/mathematics.md, 'The error states').

Refused inputs (counted, flagged ``REJECTED_INPUT``; never fatal): a non-finite AHRS sample (the step
is skipped: no prediction, no update; ``NO_IMU`` is flagged), a time that does not advance, a
non-finite command (the last valid one is held), a non-finite GPS fix (that update is skipped).

Diagonal ``R`` makes the independent rows scalar updates, which equal the batch update exactly and cost
O(n^2) each; the compiled step runs in a few microseconds (``hrc-auv bench filter`` compares it with
filterpy's ``KalmanFilter`` doing the same steps on the same matrices). The same compiled step serves
the online class (``MainsFilter.step_raw``) and the batch replay (``MainsFilter.run_batch`` /
``run_batch``), so a replay reproduces the online estimate bit for bit.

``NavEstimate.u_mps``/``v_mps`` are the water-relative body velocities (the VDNM's states); the current
direction reported is the ``beta_c`` the model was built with (the nine-state filter estimates the speed only;
with the error states, ``beta_c`` turned by the current across it);
``current_speed_mps`` is the state ``V_c`` as estimated (it may go below zero when the data say the
water flows the other way).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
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
from app.nav.ins import (
    INS_GAP,
    INS_OK,
    INS_REJECTED,
    INS_SIZE,
    InsIdx,
    ins_reset,
    ins_step,
    new_ins_state,
)
from app.nav.kfcore import (
    W1,
    Bz,
    Mdl,
    Wb,
    Ws,
    finish_estimate_row,
    is_spd,
    predict,
    spd_repair,
    update_block_correlated,
    update_scalar_joseph,
    wrap_pi,
)
from app.nav.model3dof import P3, Act, actuator_step, pack3
from app.nav.vdnm import N_U, N_Z, Ctl, DiscreteVdnm, Meas, Vdnm
from drivers.vocab.geo import Origin
from drivers.vocab.messages import NAV_STATE_DIM, ActuatorCommand, GpsFix, ImuSample, NavEstimate, NavHealth, NavState

S = NavState
N_X = NAV_STATE_DIM
# With ``nav.bias_states`` three error states follow the VDNM's nine (module docstring, "Error states"); the
# buffers always hold that many, the kernels run on the first ``Prm.NX``
N_XA = N_X + 4
# AHRS heading error (rad), GPS error north and east (m), the current across beta_c (m/s, to beta_c + 90 deg)
BPSI, BGN, BGE, VCX = N_X, N_X + 1, N_X + 2, N_X + 3


class Prm(IntEnum):
    """Index of the filter's parameter vector."""

    R0 = 0  # R diagonal, Meas order, R0..R5
    R_GPS = 6
    THR = 7  # relinearisation threshold, rad
    DT = 8
    MAX_GAP = 9
    USE_Z = 10
    USE_GPS = 11
    FEEDBACK = 12
    LAG = 13
    SPD_EVERY = 14
    BETA_C = 15
    FLOOR = 16
    RD0 = 17  # increment variances of the fed-back INS rows (u, v, x, y), RD0..RD0+3
    SURGE_NL = 21  # 1: the surge follows the NLDM's surge force at the estimated speed (nav.surge_follows_speed)
    U0 = 22  # the VDNM's operating point, m/s and rpm
    N0 = 23
    SC = 24  # the linear surge row: u_dot = c_u + a_u (u - u0) + b_n (n - n0), 1/s and per rpm
    SA = 25
    SB = 26
    GATE_U = 27  # |u - u0| above this, m/s: the sway-yaw linearisation does not hold, its process noise
    Q_OFF = 28  # ... times this
    NX = 29  # state dimension in use: N_X, or N_XA with the error states
    GPS_TIMEOUT = 30  # s without a fix: the estimate says NO_GPS
    HEADING_FB = 31  # 1: the fed-back INS turns by the AHRS heading less b_psi (D's b_psi column)


N_PRM = int(Prm.HEADING_FB) + 1


class Aux(IntEnum):
    """Index of the filter's auxiliary state."""

    T = 0
    INIT = 1
    SPARE2 = 2
    SPARE3 = 3
    CMD_N = 4  # command in force since the previous sample
    CMD_D = 5
    GPS_T = 6  # time of the last GPS update (-inf: never)
    NIS = 7  # normalised innovation squared of the last z update
    U_N = 8  # input used in the last prediction
    U_D = 9


N_AUX = len(Aux)


class Cnt(IntEnum):
    """Index of the filter's counters."""

    STEPS = 0
    REJ_IMU = 1
    REJ_CMD = 2
    REJ_GPS = 3
    REPAIRS = 4
    GPS_USED = 5
    GAPS = 6
    REBUILDS = 7
    Z_USED = 8
    SPD_CHECKS = 9
    REJ_TIME = 10
    INS_SKIPPED = 11  # fed-back INS rows not used (first sample, gap, re-anchor)
    BLOCK_FAIL = 12  # correlated update refused (innovation covariance not positive definite)


N_CNT = len(Cnt)


class MRow(IntEnum):
    """The MA-INS's own columns of its estimate row (``app.nav.base.Est``)."""

    U = Est.A1  # water-relative body velocities and the rate (the VDNM's states)
    V = Est.A2
    R = Est.A3
    VC = Est.A4  # the current along beta_c
    VCX = Est.A5  # across it (NaN without the error states)
    BETA_C = Est.A6  # the direction the model was built with



FLAG_REJECTED = 1
FLAG_REPAIRED = 2
FLAG_REBUILD = 4
FLAG_GPS = 8
FLAG_GAP = 16
FLAG_IMU_REJECTED = 32


class Blk(IntEnum):
    """Rows of the fed-back INS block (``D``'s rows, ``bz``'s columns): what each measures is ``_GSTATE``."""

    U = 0
    V = 1
    X = 2
    Y = 3


class Mat(IntEnum):
    """Layers of the matrix work ``W2`` (3, n, n)."""

    T = 0  # kfcore's product scratch
    P_PREV = 1  # the previous posterior (the correlated block's P_prev)
    CHOL = 2  # Cholesky scratch of the definiteness test


class GpsRow(IntEnum):
    """Rows of the GPS update (``gps_idx``/``gps_hv``); its innovations follow z's in ``innov``."""

    N = 0
    E = 1


WHITE = len(W1)  # w1's row after kfcore's: the block's whitened innovations (its NIS)
N_INNOV = N_Z + len(GpsRow)
# per Blk: the z rows correlated under feedback
BLOCK_ROWS = (int(Meas.U_INS), int(Meas.V_INS), int(Meas.X_INS), int(Meas.Y_INS))
SCALAR_ROWS = (int(Meas.R_GYRO), int(Meas.PSI_AHRS))  # the rows updated one by one under feedback
_GSTATE = np.array([S.U, S.V, S.X, S.Y], dtype=np.int64)  # what the fed-back INS rows measure, per Blk
N_GIDX, N_GHV = 3, 2  # a fix row's state indices with their count, and its values (kfcore's sparse rows)
_GPS_IDX = np.array([[S.X, 0, 1], [S.Y, 0, 1]], dtype=np.int64)
_GPS_HV = np.array([[1.0, 0.0], [1.0, 0.0]])
_GPS_IDX_BIAS = np.array([[S.X, BGN, 2], [S.Y, BGE, 2]], dtype=np.int64)  # the fix: position plus GPS error
_GPS_HV_BIAS = np.array([[1.0, 1.0], [1.0, 1.0]])


class KfState(NamedTuple):
    """What the compiled step carries from sample to sample (views of the filter's buffers)."""

    x: np.ndarray
    P: np.ndarray
    ins: np.ndarray  # InsIdx
    aux: np.ndarray  # Aux
    cnt: np.ndarray  # Cnt
    prm: np.ndarray  # Prm
    p3: np.ndarray  # P3: the 3-DOF parameters (actuator lags, surge force)


class KfWork(NamedTuple):
    """The compiled step's outputs and work arrays (no allocation, no views per step)."""

    zbuf: np.ndarray  # z (Meas), NaN when none
    innov: np.ndarray  # innovations: z's (Meas), then the fix's (N_Z + GpsRow)
    svar: np.ndarray  # their variances
    w1: np.ndarray  # kfcore's rows (W1), then WHITE
    u: np.ndarray  # Ctl: the input of the last prediction
    act: np.ndarray  # Act: the actuator model's rudder and shaft speed
    W2: np.ndarray  # Mat
    wb: np.ndarray  # kfcore.Wb of the correlated block
    ws: np.ndarray  # kfcore.Ws
    bz: np.ndarray  # kfcore.Bz
    D: np.ndarray  # per Blk: how the fed-back INS rows depend on the previous estimate
    gstate: np.ndarray  # per Blk: the state it measures
    gps_idx: np.ndarray  # the fix's rows (GpsRow; kfcore's sparse-row layout)
    gps_hv: np.ndarray


class KfModel(NamedTuple):
    """The linear model in force: kfcore's ``M``, the z rows ``hidx``/``hv``, the operating point's heading."""

    M: np.ndarray
    hidx: np.ndarray
    hv: np.ndarray
    psi0: float


class Work:
    """Work arrays of the compiled step (no allocation, no views per step); views of a filter's buffer."""

    def __init__(self, views: dict[str, np.ndarray] | None = None) -> None:
        v = views if views is not None else layout_views(np.zeros(_FO["_size"]), _F_LAYOUT, _FO)
        self.w1 = v["w1"]  # kfcore rows (W1); WHITE: NIS whitening
        self.u = v["u"]
        self.act = v["act"]  # actuator model: rudder, shaft speed
        self.W2 = v["W2"]  # T, P_prev, Cholesky scratch (Mat)
        self.wb = v["wb"]  # C^T, K^T, (P_prev D^T)^T, (K S)^T of the correlated block
        self.ws = v["ws"]  # S and its Cholesky factor
        self.bz = v["bz"]  # z, innovation, variance, increment variance
        self.D = v["D"]  # how the fed-back INS rows depend on the previous estimate


# One float and one int buffer hold the filter's state, parameters and work space; the Python side sees
# numpy views of them, the compiled entry points carve the same views. numba's dispatcher unboxes every
# array argument on each call (about a quarter of a microsecond apiece here): two buffers instead of
# thirty arrays is what makes the online step cheap.
_F_LAYOUT: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("x", (N_XA,)), ("P", (N_XA, N_XA)), ("ins", (INS_SIZE,)), ("aux", (N_AUX,)), ("prm", (N_PRM,)),
    ("p3", (len(P3),)), ("zbuf", (N_Z,)), ("innov", (N_INNOV,)), ("svar", (N_INNOV,)), ("w1", (WHITE + 1, N_XA)),
    ("u", (N_U,)), ("act", (len(Act),)), ("W2", (len(Mat), N_XA, N_XA)), ("wb", (len(Wb), len(Blk), N_XA)),
    ("ws", (len(Ws), len(Blk), len(Blk))), ("bz", (len(Bz), len(Blk))), ("D", (len(Blk), N_XA)),
    ("ghv", (len(GpsRow), N_GHV)), ("row", (1, N_INP)),
)
_I_LAYOUT: tuple[tuple[str, tuple[int, ...]], ...] = (("cnt", (N_CNT,)), ("gstate", (len(Blk),)),
                                                       ("gidx", (len(GpsRow), N_GIDX)))


def layout_offsets(layout: tuple[tuple[str, tuple[int, ...]], ...]) -> dict[str, int]:
    """Each array's offset in a buffer holding ``layout``'s arrays one after the other; ``_size`` the total."""
    out, off = {}, 0
    for name, shape in layout:
        out[name] = off
        off += int(np.prod(shape))
    out["_size"] = off
    return out


_FO = layout_offsets(_F_LAYOUT)
_IO = layout_offsets(_I_LAYOUT)
O_X, O_P, O_INS, O_AUX, O_PRM, O_P3 = _FO["x"], _FO["P"], _FO["ins"], _FO["aux"], _FO["prm"], _FO["p3"]
O_ZBUF, O_INNOV, O_SVAR, O_W1, O_U, O_ACT = _FO["zbuf"], _FO["innov"], _FO["svar"], _FO["w1"], _FO["u"], _FO["act"]
O_W2, O_WB, O_WS, O_BZ, O_D, O_GHV, O_ROW = (_FO["W2"], _FO["wb"], _FO["ws"], _FO["bz"], _FO["D"], _FO["ghv"],
                                            _FO["row"])
O_CNT, O_GSTATE, O_GIDX = _IO["cnt"], _IO["gstate"], _IO["gidx"]
N_P3 = len(P3)
N_W1, N_ACT, N_MAT, N_WB, N_WS, N_BZ, N_BLK, N_GPS = (WHITE + 1, len(Act), len(Mat), len(Wb), len(Ws), len(Bz),
                                                      len(Blk), len(GpsRow))


def layout_views(buf: np.ndarray, layout: tuple[tuple[str, tuple[int, ...]], ...], off: dict[str, int]
           ) -> dict[str, np.ndarray]:
    """Numpy views of ``buf`` per ``layout`` (the arrays the compiled entry points carve alike)."""
    return {name: buf[off[name]:off[name] + int(np.prod(shape))].reshape(shape) for name, shape in layout}


@numba.njit(cache=True, inline="always")
def _carve(fb: np.ndarray, ib: np.ndarray) -> tuple[KfState, KfWork]:
    """The compiled step's state and work as views of the two buffers (``_F_LAYOUT``, ``_I_LAYOUT``)."""
    n = int(fb[O_PRM + Prm.NX])
    st = KfState(fb[O_X:O_X + n], fb[O_P:O_P + n * n].reshape((n, n)), fb[O_INS:O_INS + INS_SIZE],
                 fb[O_AUX:O_AUX + N_AUX], ib[O_CNT:O_CNT + N_CNT], fb[O_PRM:O_PRM + N_PRM], fb[O_P3:O_P3 + N_P3])
    wk = KfWork(fb[O_ZBUF:O_ZBUF + N_Z], fb[O_INNOV:O_INNOV + N_INNOV], fb[O_SVAR:O_SVAR + N_INNOV],
                fb[O_W1:O_W1 + N_W1 * n].reshape((N_W1, n)), fb[O_U:O_U + N_U], fb[O_ACT:O_ACT + N_ACT],
                fb[O_W2:O_W2 + N_MAT * n * n].reshape((N_MAT, n, n)),
                fb[O_WB:O_WB + N_WB * N_BLK * n].reshape((N_WB, N_BLK, n)),
                fb[O_WS:O_WS + N_WS * N_BLK * N_BLK].reshape((N_WS, N_BLK, N_BLK)),
                fb[O_BZ:O_BZ + N_BZ * N_BLK].reshape((N_BZ, N_BLK)), fb[O_D:O_D + N_BLK * n].reshape((N_BLK, n)),
                ib[O_GSTATE:O_GSTATE + N_BLK], ib[O_GIDX:O_GIDX + N_GPS * N_GIDX].reshape((N_GPS, N_GIDX)),
                fb[O_GHV:O_GHV + N_GPS * N_GHV].reshape((N_GPS, N_GHV)))
    return st, wk


@numba.njit(cache=True, inline="always")
def _block_d(D: np.ndarray, n: int, beta: float, psi_prev: float, psi_now: float, dt: float,
             x: np.ndarray, heading_fb: bool) -> None:
    """``D`` of the fed-back INS rows (``kf_update``'s docstring)."""
    cd, sd = math.cos(psi_now - psi_prev), math.sin(psi_now - psi_prev)
    cp, sp = math.cos(psi_prev), math.sin(psi_prev)
    for a in range(N_BLK):
        for j in range(n):
            D[a, j] = 0.0
    D[Blk.U, S.U] = cd
    D[Blk.U, S.V] = sd
    D[Blk.V, S.U] = -sd
    D[Blk.V, S.V] = cd
    D[Blk.X, S.X] = 1.0
    D[Blk.X, S.U] = dt * cp
    D[Blk.X, S.V] = -dt * sp
    cb, sb = math.cos(beta), math.sin(beta)
    D[Blk.X, S.VC] = dt * cb
    D[Blk.Y, S.Y] = 1.0
    D[Blk.Y, S.U] = dt * sp
    D[Blk.Y, S.V] = dt * cp
    D[Blk.Y, S.VC] = dt * sb
    if n > VCX:  # the current across beta_c (an error state)
        D[Blk.X, VCX] = -dt * sb
        D[Blk.Y, VCX] = dt * cb
    if heading_fb and n > BPSI:
        # the INS turned by the AHRS heading less b_psi (``feedback_reset``): its position increment depends on the
        # previous b_psi as d/db of dt R(psi_ahrs - b) [u, v]; [u, v] the prior's (one step from the previous
        # posterior's: a change of 1e-4 relative in a coefficient already dt small)
        u, v = x[S.U], x[S.V]
        D[Blk.X, BPSI] = dt * (sp * u + cp * v)
        D[Blk.Y, BPSI] = -dt * (cp * u - sp * v)


@numba.njit(cache=True, inline="always")
def _scalar_row(x: np.ndarray, P: np.ndarray, hidx: np.ndarray, hv: np.ndarray, z: np.ndarray, prm: np.ndarray,
                w1: np.ndarray, innov: np.ndarray, svar: np.ndarray, row: int) -> float:
    """One z row as a scalar Joseph update (the heading's residual wrapped); returns its NIS term."""
    y, s = update_scalar_joseph(x, P, hidx, hv, row, z[row], prm[Prm.R0 + row], row == Meas.PSI_AHRS, w1)
    innov[row] = y
    svar[row] = s
    return y * y / s


@numba.njit(cache=True, inline="always")
def _block_rows(x: np.ndarray, P: np.ndarray, prm: np.ndarray, M: np.ndarray, zbuf: np.ndarray, w1: np.ndarray,
                innov: np.ndarray, svar: np.ndarray, wk: KfWork, psi_prev: float, psi_now: float, dt: float
                ) -> tuple[float, bool]:
    """The four fed-back INS rows as one update correlated with the prior; (NIS, done)."""
    bz, ws, wb, D, W2, gstate = wk.bz, wk.ws, wk.wb, wk.D, wk.W2, wk.gstate
    for a in range(N_BLK):
        bz[Bz.Z, a] = zbuf[BLOCK_ROWS[a]]
        bz[Bz.REPS, a] = prm[Prm.RD0 + a]
    _block_d(D, x.shape[0], prm[Prm.BETA_C], psi_prev, psi_now, dt, x, prm[Prm.HEADING_FB] != 0.0)
    # With a learnt curve these position rows hold no column on psi or b_psi, so b_psi is hardly observable (a
    # known limit, docs/notes.md 'The MA-INS'); without one the INS is turned by the AHRS heading less b_psi, and
    # D's b_psi column lets the GPS track see the compass's error (Prm.HEADING_FB)
    if not update_block_correlated(x, P, W2[Mat.P_PREV], M, gstate, D, bz, wb, ws):
        return 0.0, False
    nis = 0.0
    for a in range(N_BLK):
        t = bz[Bz.INNOV, a]
        for b in range(a):
            t -= ws[Ws.CHOL, a, b] * w1[WHITE, b]
        w1[WHITE, a] = t / ws[Ws.CHOL, a, a]
        nis += w1[WHITE, a] ** 2
        innov[BLOCK_ROWS[a]] = bz[Bz.INNOV, a]
        svar[BLOCK_ROWS[a]] = bz[Bz.VAR, a]
    return nis, True


@numba.njit(cache=True, inline="always")
def kf_update(st: KfState, wk: KfWork, lin: KfModel, block_ok: bool, psi_prev: float, psi_now: float,
              dt: float) -> tuple[float, int]:
    """The z update (``wk.zbuf``); returns (NIS, status) with status 0 done, 1 INS rows skipped, 2 INS block
    refused.

    Without feedback: six scalar Joseph updates (the paper's update as written). With feedback: the four INS rows
    ``[u_ins, v_ins, x_ins, y_ins]`` (``G`` = rows u, v, x, y of the identity: the fed-back INS carries the
    water-relative velocity, see ``feedback_reset``) as one update correlated with the prior
    (``P_prev = W2[Mat.P_PREV]`` is the previous posterior, the prior is in ``P``; skipped when ``block_ok`` is
    False), then the gyro and AHRS rows as scalars.

    The INS was reset to ``[u, v]_{k-1}`` through the heading ``psi_prev`` and its position drifts with
    the estimated current, so with ``delta = psi_now - psi_prev`` its rows are
    ``[u, v] = R(-delta) [u, v]_{k-1} + d_uv`` and
    ``[x, y] = [x, y]_{k-1} + dt (R(psi_prev) [u, v]_{k-1} + V_c,{k-1} [cos beta_c, sin beta_c]) + d_xy``:
    that is ``D``.
    """
    x, P, prm, hidx, hv, z, w1, innov, svar = st.x, st.P, st.prm, lin.hidx, lin.hv, wk.zbuf, wk.w1, wk.innov, wk.svar
    nis = 0.0
    status = 0
    if prm[Prm.FEEDBACK] == 0.0:
        for row in range(N_Z):
            nis += _scalar_row(x, P, hidx, hv, z, prm, w1, innov, svar, row)
        return nis, status
    if block_ok:
        nis, done = _block_rows(x, P, prm, lin.M, z, w1, innov, svar, wk, psi_prev, psi_now, dt)
        if not done:
            status = 2
    else:
        status = 1
    for row in SCALAR_ROWS:
        nis += _scalar_row(x, P, hidx, hv, z, prm, w1, innov, svar, row)
    return nis, status


@numba.njit(cache=True)
def feedback_reset(x: np.ndarray, ins: np.ndarray, heading_fb: bool = False) -> None:
    """Feedback: the INS takes the estimate's position and its water-relative velocity ``R(psi) [u, v]``.

    The velocity goes to NED through the heading the INS itself used, so the INS's next ``[u_ins, v_ins]``
    is exactly the estimate rotated by the heading change plus the accelerometers' increment
    (``kf_update``'s ``D``). It carries no current: accelerometers cannot see a steady one, and an INS fed
    the filter's own current would only echo it back (and rotate it with every turn, which the VDNM's
    fixed-``psi0`` projection would read as information about ``V_c``).
    """
    if heading_fb and x.shape[0] > BPSI:
        ins[InsIdx.PSI] += ins[InsIdx.HCORR] - x[BPSI]
        ins[InsIdx.HCORR] = x[BPSI]
    psi = ins[InsIdx.PSI]
    c, sn = math.cos(psi), math.sin(psi)
    ins_reset(ins, x[S.X], x[S.Y], c * x[S.U] - sn * x[S.V], sn * x[S.U] + c * x[S.V])


@numba.njit(cache=True)
def kf_step_matrices(st: KfState, wk: KfWork, lin: KfModel, psi_prev: float, psi_now: float, dt: float) -> float:
    """One prediction and one z update on given matrices (the step ``mains_step`` runs, without the INS)."""
    x, P, W2 = st.x, st.P, wk.W2
    n = x.shape[0]
    for i in range(n):
        for j in range(n):
            W2[Mat.P_PREV, i, j] = P[i, j]
    predict(x, P, lin.M, wk.u, wk.w1, W2[Mat.T])
    nis, _ = kf_update(st, wk, lin, True, psi_prev, psi_now, dt)
    return nis


@numba.njit(cache=True)
def surge_force_n(u: float, n_rpm: float, p: np.ndarray) -> float:
    """The NLDM's surge force of the propeller and the hull at water speed ``u`` (``vdnm.linearise_horizontal``'s
    ``f_u`` at any point, not only the operating point)."""
    n = n_rpm / 60.0
    d = p[P3.PROPD]
    va = (1.0 - p[P3.WAKE]) * u
    thrust = (1.0 - p[P3.TDED]) * p[P3.RHO] * d**4 * (p[P3.KT0] * abs(n) * n - p[P3.KTS] * abs(n) * va / d)
    return thrust + p[P3.XU] * u + p[P3.XUU] * abs(u) * u


@numba.njit(cache=True)
def off_operating_point(x: np.ndarray, P: np.ndarray, M: np.ndarray, p3: np.ndarray, prm: np.ndarray,
                        u_prev: float, n_rpm: float, dT: float) -> None:
    """Far from the VDNM's operating point (the full stop, a speed change): the surge row's prediction is
    corrected to the NLDM's surge force at the estimated speed (an operating point that follows the speed:
    the linear row alone coasts to -0.16 m/s with the thruster off, the vehicle to 0), its covariance by the
    local slope; and once ``|u - u0|`` passes ``GATE_U`` the sway-yaw rows' process noise is inflated
    (their ``N(u0)`` and rudder gain no longer hold)."""
    m_u = p3[P3.M] - p3[P3.XUDOT]
    a_lin = prm[Prm.SC] + prm[Prm.SA] * (u_prev - prm[Prm.U0]) + prm[Prm.SB] * (n_rpm - prm[Prm.N0])
    a_nl = surge_force_n(u_prev, n_rpm, p3) / m_u
    x[S.U] += dT * (a_nl - a_lin)
    h = 1e-4
    slope = (surge_force_n(u_prev + h, n_rpm, p3) - surge_force_n(u_prev - h, n_rpm, p3)) / (2.0 * h * m_u)
    f = 1.0 + dT * (slope - prm[Prm.SA])
    n = x.shape[0]
    for j in range(n):
        P[S.U, j] *= f
    for i in range(n):
        P[i, S.U] *= f
    if abs(x[S.U] - prm[Prm.U0]) > prm[Prm.GATE_U]:
        k = prm[Prm.Q_OFF] - 1.0
        P[S.V, S.V] += k * M[Mdl.Q, S.V, S.V]
        P[S.R, S.R] += k * M[Mdl.Q, S.R, S.R]


@numba.njit(cache=True, inline="always")
def _imu_finite(inputs: np.ndarray, k: int) -> bool:
    return (math.isfinite(inputs[k, Inp.T]) and math.isfinite(inputs[k, Inp.ROLL])
            and math.isfinite(inputs[k, Inp.PITCH]) and math.isfinite(inputs[k, Inp.HEADING])
            and math.isfinite(inputs[k, Inp.R_GYRO]) and math.isfinite(inputs[k, Inp.FX])
            and math.isfinite(inputs[k, Inp.FY]) and math.isfinite(inputs[k, Inp.FZ]))


@numba.njit(cache=True, inline="always")
def _z_rows(zbuf: np.ndarray, ins: np.ndarray, inputs: np.ndarray, k: int) -> None:
    """Step 3's z: the INS's rows, the gyro and the AHRS heading."""
    zbuf[Meas.U_INS] = ins[InsIdx.U]
    zbuf[Meas.V_INS] = ins[InsIdx.V]
    zbuf[Meas.R_GYRO] = inputs[k, Inp.R_GYRO]
    zbuf[Meas.X_INS] = ins[InsIdx.N]
    zbuf[Meas.Y_INS] = ins[InsIdx.E]
    zbuf[Meas.PSI_AHRS] = inputs[k, Inp.HEADING]


@numba.njit(cache=True, inline="always")
def _predictions(x: np.ndarray, P: np.ndarray, aux: np.ndarray, prm: np.ndarray, p3: np.ndarray, u: np.ndarray,
                 act: np.ndarray, w1: np.ndarray, T: np.ndarray, M: np.ndarray, nstep: int) -> None:
    """Step 1's ``nstep`` predictions, each driven by the command through the actuator model (``LAG``)."""
    dT = prm[Prm.DT]
    for _ in range(nstep):
        if prm[Prm.LAG] != 0.0:
            actuator_step(act, aux[Aux.CMD_D], aux[Aux.CMD_N], p3, dT)
            u[Ctl.N_RPM] = act[Act.RPM]
            u[Ctl.DELTA] = act[Act.RUDDER]
        else:
            u[Ctl.N_RPM] = aux[Aux.CMD_N]
            u[Ctl.DELTA] = aux[Aux.CMD_D]
        u_prev = x[S.U]
        predict(x, P, M, u, w1, T)
        if prm[Prm.SURGE_NL] != 0.0:
            off_operating_point(x, P, M, p3, prm, u_prev, u[Ctl.N_RPM], dT)
    aux[Aux.U_N] = u[Ctl.N_RPM]
    aux[Aux.U_D] = u[Ctl.DELTA]


@numba.njit(cache=True, inline="always")
def _interval(P: np.ndarray, aux: np.ndarray, cnt: np.ndarray, prm: np.ndarray, W2: np.ndarray,
              t: float) -> tuple[int, float, int]:
    """The prediction steps since the previous sample: (nstep, dt, FLAG_GAP or 0); nstep -1 when the time
    does not advance (counted). The previous posterior is kept for the correlated block."""
    if aux[Aux.INIT] == 0.0:
        aux[Aux.INIT] = 1.0
        return 0, 0.0, 0
    dT = prm[Prm.DT]
    dt = t - aux[Aux.T]
    if not dt > 0.0:
        cnt[Cnt.REJ_TIME] += 1
        return -1, dt, 0
    nstep = int(dt / dT + 0.5)
    nmax = max(1, int(prm[Prm.MAX_GAP] / dT + 0.5))
    gap = 0
    if nstep < 1:
        nstep = 1
    if nstep > nmax:
        nstep = nmax
        cnt[Cnt.GAPS] += 1
        gap = FLAG_GAP
    n = P.shape[0]
    for i in range(n):
        for j in range(n):
            W2[Mat.P_PREV, i, j] = P[i, j]
    return nstep, dt, gap


@numba.njit(cache=True, inline="always")
def _gps_update(x: np.ndarray, P: np.ndarray, aux: np.ndarray, cnt: np.ndarray, prm: np.ndarray, wk: KfWork,
                inputs: np.ndarray, k: int) -> int:
    """Step 3's fix, when one came with the row: FLAG_GPS, FLAG_REJECTED (not finite) or 0."""
    if not (inputs[k, Inp.GPS_VALID] != 0.0 and prm[Prm.USE_GPS] != 0.0):
        return 0
    gn, ge = inputs[k, Inp.GPS_N], inputs[k, Inp.GPS_E]
    if not (math.isfinite(gn) and math.isfinite(ge)):
        cnt[Cnt.REJ_GPS] += 1
        return FLAG_REJECTED
    gidx, ghv, w1, innov, svar = wk.gps_idx, wk.gps_hv, wk.w1, wk.innov, wk.svar
    for row, z in ((GpsRow.N, gn), (GpsRow.E, ge)):
        y, s = update_scalar_joseph(x, P, gidx, ghv, row, z, prm[Prm.R_GPS], False, w1)
        innov[N_Z + row] = y
        svar[N_Z + row] = s
    cnt[Cnt.GPS_USED] += 1
    aux[Aux.GPS_T] = inputs[k, Inp.T]
    return FLAG_GPS


@numba.njit(cache=True, inline="always")
def _hygiene(P: np.ndarray, cnt: np.ndarray, prm: np.ndarray, W2: np.ndarray) -> int:
    """Step 5: an eigenvalue floor when the diagonal or the periodic Cholesky test fails; FLAG_REPAIRED or 0."""
    bad = False
    for i in range(P.shape[0]):
        if not (P[i, i] > 0.0 and math.isfinite(P[i, i])):
            bad = True
    if not bad and cnt[Cnt.STEPS] % int(prm[Prm.SPD_EVERY]) == 0:
        cnt[Cnt.SPD_CHECKS] += 1
        bad = not is_spd(P, W2[Mat.CHOL])
    if not bad:
        return 0
    spd_repair(P, prm[Prm.FLOOR])
    cnt[Cnt.REPAIRS] += 1
    return FLAG_REPAIRED


@numba.njit(cache=True)
def mains_step(st: KfState, wk: KfWork, lin: KfModel, inputs: np.ndarray, k: int) -> int:
    """Row ``k`` of ``inputs`` through the filter (steps 1-6 of the module docstring); returns FLAG_* bits."""
    x, P, ins, aux, cnt, prm, W2 = st.x, st.P, st.ins, st.aux, st.cnt, st.prm, wk.W2
    flags = 0
    cnt[Cnt.STEPS] += 1
    if not _imu_finite(inputs, k):
        cnt[Cnt.REJ_IMU] += 1
        return FLAG_REJECTED | FLAG_IMU_REJECTED
    t = inputs[k, Inp.T]
    ncmd, dcmd = inputs[k, Inp.N_CMD], inputs[k, Inp.D_CMD]
    cmd_ok = math.isfinite(ncmd) and math.isfinite(dcmd)
    if not cmd_ok:
        cnt[Cnt.REJ_CMD] += 1
        flags |= FLAG_REJECTED
    vc_prev = x[S.VC]
    vx_prev = x[VCX] if x.shape[0] > VCX else 0.0
    nstep, dt, gap = _interval(P, aux, cnt, prm, W2, t)
    if nstep < 0:
        return flags | FLAG_REJECTED
    flags |= gap
    if nstep > 0:
        _predictions(x, P, aux, prm, st.p3, wk.u, wk.act, wk.w1, W2[Mat.T], lin.M, nstep)
    aux[Aux.T] = t
    if cmd_ok:
        aux[Aux.CMD_N] = ncmd
        aux[Aux.CMD_D] = dcmd
    psi_prev = ins[InsIdx.PSI]
    code = ins_step(ins, t, inputs[k, Inp.ROLL], inputs[k, Inp.PITCH], inputs[k, Inp.HEADING], inputs[k, Inp.FX],
                    inputs[k, Inp.FY], inputs[k, Inp.FZ], prm[Prm.MAX_GAP])
    if prm[Prm.FEEDBACK] != 0.0 and code == INS_OK:
        # the fed-back INS integrates the water-relative velocity: the position drifts with the current
        # estimate of the previous step (D's V_c column)
        cb, sb = math.cos(prm[Prm.BETA_C]), math.sin(prm[Prm.BETA_C])
        ins[InsIdx.N] += dt * (vc_prev * cb - vx_prev * sb)
        ins[InsIdx.E] += dt * (vc_prev * sb + vx_prev * cb)
    if code == INS_GAP:
        flags |= FLAG_GAP
    updated = False
    if prm[Prm.USE_Z] != 0.0 and code != INS_REJECTED:
        _z_rows(wk.zbuf, ins, inputs, k)
        nis, status = kf_update(st, wk, lin, nstep == 1 and code == INS_OK, psi_prev, ins[InsIdx.PSI], dt)
        aux[Aux.NIS] = nis
        if status == 1:
            cnt[Cnt.INS_SKIPPED] += 1
        elif status == 2:
            cnt[Cnt.BLOCK_FAIL] += 1
        cnt[Cnt.Z_USED] += 1
        updated = True
    g = _gps_update(x, P, aux, cnt, prm, wk, inputs, k)
    flags |= g
    if (updated or g == FLAG_GPS) and prm[Prm.FEEDBACK] != 0.0:
        feedback_reset(x, ins, prm[Prm.HEADING_FB] != 0.0)
    flags |= _hygiene(P, cnt, prm, W2)
    if abs(wrap_pi(x[S.PSI] - lin.psi0)) > prm[Prm.THR]:
        flags |= FLAG_REBUILD
    return flags


@numba.njit(cache=True)
def mains_run(fb: np.ndarray, ib: np.ndarray, inputs: np.ndarray, k0: int, M: np.ndarray, hidx: np.ndarray,
              hv: np.ndarray, psi0: float, out_x: np.ndarray, out_pdiag: np.ndarray, out_pne: np.ndarray,
              out_flags: np.ndarray, out_z: np.ndarray, out_u: np.ndarray, out_psi0: np.ndarray) -> int:
    """Rows ``k0..`` of ``inputs`` through ``mains_step``; stops after a step that asks for a rebuild."""
    st, wk = _carve(fb, ib)
    lin = KfModel(M, hidx, hv, psi0)
    x, P, aux, zbuf = st.x, st.P, st.aux, wk.zbuf  # read once: each NamedTuple read is a reference count
    for k in range(k0, inputs.shape[0]):
        out_psi0[k] = psi0
        for j in range(N_Z):
            zbuf[j] = np.nan
        fl = mains_step(st, wk, lin, inputs, k)
        for i in range(N_X):
            out_x[k, i] = x[i]
            out_pdiag[k, i] = P[i, i]
        out_pne[k] = P[S.X, S.Y]
        out_flags[k] = fl
        for j in range(N_Z):
            out_z[k, j] = zbuf[j]
        out_u[k, Ctl.N_RPM] = aux[Aux.U_N]
        out_u[k, Ctl.DELTA] = aux[Aux.U_D]
        if fl & FLAG_REBUILD:
            return k + 1
    return inputs.shape[0]


@numba.njit(cache=True)
def mains_online(fb: np.ndarray, ib: np.ndarray, M: np.ndarray, hidx: np.ndarray, hv: np.ndarray,
                 psi0: float) -> int:
    """The buffer's input row through ``mains_step`` (the online entry point: six arguments to unbox)."""
    st, wk = _carve(fb, ib)
    return mains_step(st, wk, KfModel(M, hidx, hv, psi0), fb[O_ROW:O_ROW + N_INP].reshape((1, N_INP)), 0)


@numba.njit(cache=True, inline="always")
def _estimate_row(o: np.ndarray, t: float, x: np.ndarray, P: np.ndarray, aux: np.ndarray, prm: np.ndarray,
                  flags: int) -> None:
    """The estimate row (``MRow``, ``Est``) after a step: the state raw, the health from the step's flags."""
    o[Est.T] = t
    o[Est.NORTH] = x[S.X]
    o[Est.EAST] = x[S.Y]
    o[Est.PSI] = x[S.PSI]
    o[MRow.U] = x[S.U]
    o[MRow.V] = x[S.V]
    o[MRow.R] = x[S.R]
    o[MRow.VC] = x[S.VC]
    o[MRow.VCX] = x[VCX] if x.shape[0] > VCX else math.nan
    o[MRow.BETA_C] = prm[Prm.BETA_C]
    o[Est.VAR_N] = P[S.X, S.X]
    o[Est.VAR_E] = P[S.Y, S.Y]
    finish_estimate_row(o, P, flags & FLAG_REJECTED != 0, flags & FLAG_IMU_REJECTED != 0,
                        flags & FLAG_REPAIRED != 0, aux[Aux.T] - aux[Aux.GPS_T], prm[Prm.GPS_TIMEOUT])


@numba.njit(cache=True)
def mains_online_row(fb: np.ndarray, ib: np.ndarray, M: np.ndarray, hidx: np.ndarray, hv: np.ndarray, psi0: float,
                     row: np.ndarray, out: np.ndarray, slot: int, j: int) -> int:
    """The tick's input row through ``mains_step``, the estimate into ``out[slot, j]`` (the strategy's entry
    point: one call per sample); returns the FLAG_* bits."""
    st, wk = _carve(fb, ib)
    fl = mains_step(st, wk, KfModel(M, hidx, hv, psi0), row.reshape((1, N_INP)), 0)
    o = out[slot, j]
    _estimate_row(o, row[Inp.T], st.x, st.P, st.aux, st.prm, fl)
    return fl


@numba.njit(cache=True)
def mains_estimate_row(fb: np.ndarray, ib: np.ndarray, t: float, flags: int, out: np.ndarray) -> None:
    """The estimate row of the present state (after ``MainsFilter.step_raw``) into ``out``, as the step writes it."""
    st, _ = _carve(fb, ib)
    _estimate_row(out, t, st.x, st.P, st.aux, st.prm, flags)


@dataclass(frozen=True)
class BatchResult:
    """Per-row outputs of a batch replay (rows as the inputs)."""

    x: np.ndarray  # (N, 9) state after each row
    p_diag: np.ndarray  # (N, 9) covariance diagonal
    p_ne: np.ndarray  # (N,) north-east covariance
    flags: np.ndarray  # (N,) FLAG_* bits
    z: np.ndarray  # (N, 6) the measurement vector used (NaN when none)
    u: np.ndarray  # (N, 2) [n_rpm, delta_rad] of the last prediction before the row
    psi0: np.ndarray  # (N,) operating-point heading in force at the row's prediction
    counters: dict[str, int]


def error_state_parameters(cfg: Config, heading_calibrated: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """The error states' Gauss-Markov parameters as the config declares them: (stationary variances of ``b_psi``,
    ``b_n``, ``b_e``; their one-step factors ``a = exp(-dT / tau)``; the white part of the fix's variance, which
    is what the GPS update keeps). ``heading_calibrated``: a learnt curve corrects the AHRS (``StrategyInit``),
    so ``b_psi`` is the sensor's slow error, not the whole uncorrected curve."""
    nav = cfg.nav
    f = nav.gps_correlated_fraction
    sd = math.radians(nav.heading_bias_std_deg if heading_calibrated else nav.heading_bias_uncalibrated_std_deg)
    var = np.array([sd * sd, f * nav.gps_variance_m2, f * nav.gps_variance_m2])
    a = np.exp(-nav.dt_s / np.array([nav.heading_bias_time_s, nav.gps_correlation_time_s,
                                     nav.gps_correlation_time_s]))
    return var, a, nav.gps_variance_m2 * (1.0 - f)


def error_state_matrices(model: DiscreteVdnm, bias_var: np.ndarray, bias_a: np.ndarray, dt_s: float
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The filter's model with the error states appended, in the compiled kernel's layout (``M``, ``hidx``,
    ``hv``): ``b_psi``, ``b_n``, ``b_e`` each a discrete first-order Gauss-Markov, ``x_k+1 = a x_k + w``,
    ``var w = sigma^2 (1 - a^2)``; the AHRS heading row measures ``psi + xh2 + b_psi``; the current across
    ``beta_c``. This is the one definition of the vehicle's 13-state model: the filter runs it and EM's problem
    (``app.nav.offline.em_problem``) is built from it (``dense_error_state_model``)."""
    n = N_XA
    M = np.zeros((len(Mdl), n, n))
    M[:, :N_X, :N_X] = model.M
    for i in range(3):
        k = N_X + i
        ai = bias_a[i]
        M[Mdl.PHI, k, k] = ai
        M[Mdl.Q, k, k] = bias_var[i] * (1.0 - ai * ai)
    # the current across beta_c moves the position (and, open loop, the INS velocity rows) like V_c does
    # along it, turned by 90 deg; it wanders as V_c does (its Gauss-Markov rate and process noise)
    cb, sb = math.cos(model.beta_c_rad), math.sin(model.beta_c_rad)
    M[Mdl.PHI, S.X, VCX], M[Mdl.PHI, S.Y, VCX] = -sb * dt_s, cb * dt_s
    M[Mdl.PHI, VCX, VCX] = model.M[Mdl.PHI, S.VC, S.VC]
    M[Mdl.Q, VCX, VCX] = model.M[Mdl.Q, S.VC, S.VC]
    M[Mdl.PHI_T] = M[Mdl.PHI].T
    w = model.hidx.shape[1]
    hidx = np.zeros((N_Z, w + 1), dtype=np.int64)
    hv = np.zeros((N_Z, w))
    for r in range(N_Z):
        c = int(model.hidx[r, w - 1])
        hidx[r, :c] = model.hidx[r, :c]
        hv[r, :c] = model.hv[r, :c]
        hidx[r, w] = c
    a = model.beta_c_rad - model.psi0_rad
    for r, k, v in ((Meas.PSI_AHRS, BPSI, 1.0), (Meas.U_INS, VCX, -math.sin(a)), (Meas.V_INS, VCX, math.cos(a))):
        c = int(hidx[r, w])
        hidx[r, c], hv[r, c] = k, v
        hidx[r, w] = c + 1
    return M, hidx, hv


def dense_rows(hidx: np.ndarray, hv: np.ndarray, n: int) -> np.ndarray:
    """The sparse rows of the kernel's layout (state indices with their count last, values) as a dense matrix."""
    w = hidx.shape[1] - 1
    H = np.zeros((hidx.shape[0], n))
    for r in range(hidx.shape[0]):
        for c in range(int(hidx[r, w])):
            H[r, int(hidx[r, c])] += hv[r, c]
    return H


def dense_error_state_model(model: DiscreteVdnm, bias_var: np.ndarray, bias_a: np.ndarray, dt_s: float
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The 13-state model the filter flies, dense: (Phi, Q_d, the six measurement rows, the two GPS rows), from
    ``error_state_matrices`` and the GPS update's rows (a fix measures the position plus the GPS error)."""
    M, hidx, hv = error_state_matrices(model, bias_var, bias_a, dt_s)
    return (M[Mdl.PHI].copy(), M[Mdl.Q].copy(), dense_rows(hidx, hv, N_XA),
            dense_rows(_GPS_IDX_BIAS, _GPS_HV_BIAS, N_XA))


def initial_covariance(cfg: Config, vdnm: Vdnm, vc_std_mps: float | None = None) -> np.ndarray:
    """P0: the config's initial stds; the wave states at their stationary variance; the current speed's std
    from the identification when it is known (``vc_std_mps``), else the config's guess."""
    nz = cfg.nav.noise
    kw2 = vdnm.wave_gain**2
    w0, lam = vdnm.omega0_radps, vdnm.wave_lambda
    vc_std = nz.p0_vc_mps if vc_std_mps is None else vc_std_mps
    return np.diag([nz.p0_u_mps**2, nz.p0_v_mps**2, nz.p0_r_radps**2, nz.p0_pos_m**2, nz.p0_pos_m**2,
                    nz.p0_psi_rad**2, kw2 / (4.0 * lam * w0**3), kw2 / (4.0 * lam * w0), vc_std**2])


class MainsFilter:
    """The MA-INS filter (online and batch over the same compiled step). Pure: no I/O, no clock."""

    def __init__(self, cfg: Config, init: StrategyInit, *, use_measurements: bool = True,
                 use_gps: bool | None = None, ins_feedback: bool | None = None,
                 vdnm: Vdnm | None = None, P0: np.ndarray | None = None) -> None:
        nav = cfg.nav
        self.cfg = cfg
        self.beta_c_rad = init.current_dir(cfg)
        self.vdnm = vdnm if vdnm is not None else Vdnm(cfg, self.beta_c_rad)
        if abs(self.vdnm.beta_c_rad - self.beta_c_rad) > 1e-12:
            raise ValueError(f"the VDNM was built for beta_c = {self.vdnm.beta_c_rad} rad, the filter starts "
                             f"with {self.beta_c_rad} rad")
        self._fbuf = np.zeros(_FO["_size"])
        self._ibuf = np.zeros(_IO["_size"], dtype=np.int64)
        fv = layout_views(self._fbuf, _F_LAYOUT, _FO)
        iv = layout_views(self._ibuf, _I_LAYOUT, _IO)
        self.bias_states = nav.bias_states
        n = self.n_x = N_XA if self.bias_states else N_X
        # the state in use: the first n of the buffer's x, its P the first n*n (the kernels' views)
        self.x, self.P = self._fbuf[O_X:O_X + n], self._fbuf[O_P:O_P + n * n].reshape((n, n))
        self.ins, self.aux, self.prm = fv["ins"], fv["aux"], fv["prm"]
        self.p3, self.zbuf, self.innov, self.svar = fv["p3"], fv["zbuf"], fv["innov"], fv["svar"]
        self.row = fv["row"][0]  # the online input row: fill it (``input_row``) and call ``step_buffered``
        self.cnt = iv["cnt"]
        self.work = Work(fv)
        iv["gstate"][:] = _GSTATE
        iv["gidx"][:] = _GPS_IDX_BIAS if self.bias_states else _GPS_IDX
        fv["ghv"][:] = _GPS_HV_BIAS if self.bias_states else _GPS_HV
        self.x[S.U], self.x[S.V], self.x[S.R] = init.u_mps, init.v_mps, init.r_radps
        self.x[S.X], self.x[S.Y], self.x[S.PSI] = init.north_m, init.east_m, init.heading_rad
        self.x[S.VC] = init.current_speed(cfg)
        P0 = (np.array(P0, dtype=float) if P0 is not None
              else initial_covariance(cfg, self.vdnm, init.current_speed_std_mps))
        if P0.shape != (N_X, N_X):
            raise ValueError(f"P0 must be {N_X}x{N_X}, got {P0.shape}")
        self.P[:N_X, :N_X] = P0
        gps_var = nav.gps_variance_m2
        if self.bias_states:
            # the error states start at their stationary variance; the fix's white part is what is left
            self._bias_var, self._bias_a, gps_var = error_state_parameters(cfg, init.heading_calibrated)
            for i in range(3):
                self.P[N_X + i, N_X + i] = self._bias_var[i]
            # the current across beta_c: as uncertain as its speed along (the identification's std)
            self.P[VCX, VCX] = self.P[S.VC, S.VC]
        self._mats: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        feedback = nav.ins_feedback if ins_feedback is None else ins_feedback
        if feedback:
            c, s = math.cos(init.heading_rad), math.sin(init.heading_rad)
            vn, ve = c * init.u_mps - s * init.v_mps, s * init.u_mps + c * init.v_mps
        else:
            vn, ve = init.ground_velocity_ned(cfg)
        self.ins[:] = new_ins_state(init.north_m, init.east_m, vn, ve)
        self.aux[Aux.CMD_D], self.aux[Aux.CMD_N] = init.rudder_rad, init.rpm
        self.aux[Aux.U_N], self.aux[Aux.U_D] = init.rpm, init.rudder_rad
        self.aux[Aux.GPS_T] = -math.inf
        nz = nav.noise
        self.prm[Prm.R0:Prm.R0 + N_Z] = np.array([nz.r_u_ins_mps, nz.r_v_ins_mps, nz.r_gyro_radps,
                                                   nz.r_pos_ins_m, nz.r_pos_ins_m, nz.r_psi_ahrs_rad]) ** 2
        self.prm[Prm.R_GPS] = gps_var
        self.prm[Prm.NX] = n
        self.prm[Prm.GPS_TIMEOUT] = nav.gps_timeout_s
        # no learnt curve: the AHRS error is the compass's whole deviation, which the INS would carry into the
        # position unseen; turned by the AHRS heading less b_psi, the GPS track sees it (``heading_feedback``)
        self.heading_feedback = self.bias_states and not init.heading_calibrated
        self.prm[Prm.HEADING_FB] = 1.0 if self.heading_feedback else 0.0
        self.prm[Prm.THR] = math.radians(nav.relinearise_deg)
        self.prm[Prm.DT] = nav.dt_s
        self.prm[Prm.MAX_GAP] = nav.max_gap_s
        self.prm[Prm.USE_Z] = 1.0 if use_measurements else 0.0
        self.prm[Prm.USE_GPS] = 1.0 if (nav.use_gps if use_gps is None else use_gps) else 0.0
        self.prm[Prm.FEEDBACK] = 1.0 if feedback else 0.0
        self.prm[Prm.LAG] = 1.0 if nav.actuator_lag else 0.0
        self.prm[Prm.SPD_EVERY] = nav.spd_check_every
        self.prm[Prm.BETA_C] = self.beta_c_rad
        self.prm[Prm.FLOOR] = 1e-12
        self.prm[Prm.RD0:Prm.RD0 + 4] = np.array([nz.r_du_ins_mps, nz.r_dv_ins_mps, nz.r_dpos_ins_m,
                                                   nz.r_dpos_ins_m]) ** 2
        lin = self.vdnm.lin
        self.prm[Prm.SURGE_NL] = 1.0 if nav.surge_follows_speed else 0.0
        self.prm[Prm.U0], self.prm[Prm.N0] = lin.u0_mps, lin.n0_rpm
        self.prm[Prm.SC], self.prm[Prm.SA], self.prm[Prm.SB] = lin.c_u, lin.a_u, lin.b_n
        self.prm[Prm.GATE_U] = nav.off_point_gate_mps
        self.prm[Prm.Q_OFF] = nav.off_point_q_factor
        self.p3[:] = pack3(self.vdnm.hydro)
        self.zbuf[:] = np.nan
        self.svar[:] = 1.0
        self.work.act[:] = init.rudder_rad, init.rpm
        self.model: DiscreteVdnm = self.vdnm.at(self.x[S.PSI])
        self.M, self.hidx, self.hv = self._matrices(self.model)
        self._settle_heading()
        self.gps_timeout_s = nav.gps_timeout_s
        # the online entry point's first six arguments, as of the operating point in force (``_rebuild``)
        self.kernel_args = (self._fbuf, self._ibuf, self.M, self.hidx, self.hv, self.model.psi0_rad)

    def _matrices(self, model: DiscreteVdnm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The kernel's matrices for ``model``: its own, or with the error states appended
        (``error_state_matrices``). Cached by operating point (720 at most on the 0.5 deg grid)."""
        if not self.bias_states:
            return model.M, model.hidx, model.hv
        hit = self._mats.get(model.psi0_rad)
        if hit is not None:
            return hit
        out = error_state_matrices(model, self._bias_var, self._bias_a, self.cfg.nav.dt_s)
        self._mats[model.psi0_rad] = out
        return out

    def _settle_heading(self) -> None:
        psi0 = self.model.psi0_rad
        self.x[S.PSI] = psi0 + math.remainder(self.x[S.PSI] - psi0, 2.0 * math.pi)

    def set_rdiag(self, r_diag: Sequence[float]) -> None:
        """Replace the six measurement variances (e.g. from an EM calibration)."""
        r = np.asarray(r_diag, dtype=float)
        if r.shape != (N_Z,) or not np.all(np.isfinite(r)) or np.any(r <= 0.0):
            raise ValueError(f"R diagonal must be {N_Z} positive finite variances, got {r_diag!r}")
        self.prm[Prm.R0:Prm.R0 + N_Z] = r

    def _rebuild(self) -> None:
        self.model = self.vdnm.at(self.x[S.PSI])
        self.M, self.hidx, self.hv = self._matrices(self.model)
        self._settle_heading()
        self.cnt[Cnt.REBUILDS] += 1
        self.kernel_args = (self._fbuf, self._ibuf, self.M, self.hidx, self.hv, self.model.psi0_rad)

    def step_raw(self, inp: np.ndarray) -> int:
        """One input row (``Inp`` columns); returns the FLAG_* bits. State in ``x``, ``P``."""
        self.row[:] = inp
        return self.step_buffered()

    def step_buffered(self) -> int:
        """Step on the row already written into ``self.row`` (saves a copy on the online path)."""
        fl = mains_online(self._fbuf, self._ibuf, self.M, self.hidx, self.hv, self.model.psi0_rad)
        if fl & FLAG_REBUILD:
            self._rebuild()
        return fl

    def run_batch(self, inputs: np.ndarray) -> BatchResult:
        """Replay rows of ``inputs`` (N x ``N_INP``) from the current state; the filter ends where they end."""
        inputs = np.ascontiguousarray(inputs, dtype=float)
        if inputs.ndim != 2 or inputs.shape[1] != N_INP:
            raise ValueError(f"inputs must be (N, {N_INP}) rows of Inp columns, got shape {inputs.shape}")
        n = inputs.shape[0]
        out_x = np.empty((n, N_X))
        out_pd = np.empty((n, N_X))
        out_pne = np.empty(n)
        out_fl = np.empty(n, dtype=np.int64)
        out_z = np.empty((n, N_Z))
        out_u = np.empty((n, N_U))
        out_psi0 = np.empty(n)
        k = 0
        while k < n:
            k = mains_run(self._fbuf, self._ibuf, inputs, k, self.M, self.hidx, self.hv, self.model.psi0_rad, out_x,
                          out_pd, out_pne, out_fl, out_z, out_u, out_psi0)
            if out_fl[k - 1] & FLAG_REBUILD:
                self._rebuild()
        return BatchResult(x=out_x, p_diag=out_pd, p_ne=out_pne, flags=out_fl, z=out_z, u=out_u,
                           psi0=out_psi0, counters=self.counters)

    @property
    def counters(self) -> dict[str, int]:
        return {c.name.lower(): int(self.cnt[c]) for c in Cnt}

    @property
    def t_s(self) -> float:
        return float(self.aux[Aux.T])

    @property
    def nis(self) -> float:
        """Normalised innovation squared of the last measurement update (chi-square, 6 dof)."""
        return float(self.aux[Aux.NIS])

    @property
    def innovation(self) -> np.ndarray:
        """Last innovations: the six of z (``Meas`` order), then GPS north and east."""
        return self.innov.copy()

    @property
    def innovation_variance(self) -> np.ndarray:
        return self.svar.copy()

    def health(self, flags: int) -> int:
        h = 0
        if flags & FLAG_REJECTED:
            h |= NavHealth.REJECTED_INPUT
        if flags & FLAG_IMU_REJECTED:
            h |= NavHealth.NO_IMU
        if flags & FLAG_REPAIRED:
            h |= NavHealth.COVARIANCE_RESET
        if not self.aux[Aux.T] - self.aux[Aux.GPS_T] <= self.gps_timeout_s:
            h |= NavHealth.NO_GPS
        return h


def filter_step(model: DiscreteVdnm, x: np.ndarray, P: np.ndarray, u: np.ndarray, z: np.ndarray,
                r_diag: Sequence[float], *, feedback: bool = False, r_increment: Sequence[float] | None = None,
                psi_prev_rad: float = 0.0, psi_now_rad: float = 0.0, dt_s: float = 0.01) -> float:
    """One prediction and one z update on a model's matrices, in place on ``x`` and ``P`` (returns the NIS).

    The very kernel the filter runs, without the INS and the bookkeeping: for tests against independent
    implementations and for tools that drive the filter on given matrices.
    """
    if x.shape != (N_X,) or P.shape != (N_X, N_X) or x.dtype != float or P.dtype != float:
        raise ValueError("x must be a float (9,) array and P a float (9, 9) array (updated in place)")
    prm = np.zeros(N_PRM)
    prm[Prm.R0:Prm.R0 + N_Z] = np.asarray(r_diag, dtype=float)
    prm[Prm.FEEDBACK] = 1.0 if feedback else 0.0
    prm[Prm.BETA_C] = model.beta_c_rad
    if r_increment is not None:
        prm[Prm.RD0:Prm.RD0 + 4] = np.asarray(r_increment, dtype=float)
    elif feedback:
        raise ValueError("feedback=True needs r_increment (the four INS increment variances)")
    w = Work()
    st = KfState(x, P, np.zeros(INS_SIZE), np.zeros(N_AUX), np.zeros(N_CNT, dtype=np.int64), prm, np.zeros(N_P3))
    wk = KfWork(np.asarray(z, dtype=float), np.zeros(N_INNOV), np.zeros(N_INNOV), w.w1, np.asarray(u, dtype=float),
                w.act, w.W2, w.wb, w.ws, w.bz, w.D, _GSTATE, _GPS_IDX, _GPS_HV)
    return float(kf_step_matrices(st, wk, KfModel(model.M, model.hidx, model.hv, model.psi0_rad), psi_prev_rad,
                                  psi_now_rad, dt_s))


def input_row(imu: ImuSample, cmd: ActuatorCommand, gps_ne: tuple[float, float] | None,
              out: np.ndarray | None = None) -> np.ndarray:
    """The filter's input row for one AHRS sample, its command and (optionally) a GPS fix in NED."""
    row = np.empty(N_INP) if out is None else out
    row[Inp.T] = imu.t_s
    row[Inp.ROLL] = imu.roll_rad
    row[Inp.PITCH] = imu.pitch_rad
    row[Inp.HEADING] = imu.heading_rad
    row[Inp.R_GYRO] = imu.gyro_frd_radps[2]
    row[Inp.FX], row[Inp.FY], row[Inp.FZ] = imu.accel_frd_mps2
    row[Inp.N_CMD] = cmd.thruster_rpm if cmd.thruster_on else 0.0
    row[Inp.D_CMD] = cmd.rudder_rad
    if gps_ne is None:
        row[Inp.GPS_VALID], row[Inp.GPS_N], row[Inp.GPS_E] = 0.0, np.nan, np.nan
    else:
        row[Inp.GPS_VALID], row[Inp.GPS_N], row[Inp.GPS_E] = 1.0, gps_ne[0], gps_ne[1]
    return row


def inputs_from_samples(imus: Sequence[ImuSample], cmds: Sequence[ActuatorCommand],
                        gps: Sequence[GpsFix | None] | dict[float, GpsFix], origin: Origin) -> np.ndarray:
    """Input rows for a recorded run: one per AHRS sample, with the command of that step.

    ``gps`` is either aligned with ``imus`` (None where no fix came) or a list of fixes, each placed on
    the first AHRS sample at or after its time.
    """
    if len(imus) != len(cmds):
        raise ValueError(f"{len(imus)} AHRS samples but {len(cmds)} commands: one command per sample")
    rows = np.empty((len(imus), N_INP))
    aligned = isinstance(gps, Sequence) and len(gps) == len(imus) and any(g is None for g in gps)
    fixes: dict[int, GpsFix] = {}
    if aligned:
        fixes = {k: g for k, g in enumerate(gps) if g is not None}  # type: ignore[misc]
    else:
        ts = np.array([s.t_s for s in imus])
        for g in (gps.values() if isinstance(gps, dict) else gps):
            if g is None:
                continue
            k = int(np.searchsorted(ts, g.t_s - 1e-9))
            if k < len(imus):
                fixes[k] = g
    for k, (imu, cmd) in enumerate(zip(imus, cmds, strict=True)):
        g = fixes.get(k)
        ne = origin.to_ned(g.lat_deg, g.lon_deg) if g is not None and g.valid else None
        input_row(imu, cmd, ne, rows[k])
    return rows


def run_batch(cfg: Config, inputs: np.ndarray, init: StrategyInit, **kwargs: object) -> BatchResult:
    """Replay input rows (``Inp`` columns, e.g. from ``inputs_from_samples``) through a fresh filter."""
    return MainsFilter(cfg, init, **kwargs).run_batch(inputs)  # type: ignore[arg-type]


class MainsStrategy:
    """MA-INS as a navigation strategy: ``step(imu, cmd, gps) -> NavEstimate``.

    With ``use_measurements=False`` it is the open-loop VDNM (``vdnm-open-loop``): the same model and
    operating-point logic driven by ``n``, ``delta`` alone.
    """

    def __init__(self, cfg: Config, origin: Origin, init: StrategyInit, *, name: str = "mains",
                 use_measurements: bool = True, use_gps: bool | None = None,
                 ins_feedback: bool | None = None, vdnm: Vdnm | None = None) -> None:
        self.name = name
        self.origin = origin
        if not use_measurements:
            use_gps, ins_feedback = False, False
        self.filter = MainsFilter(cfg, init, use_measurements=use_measurements, use_gps=use_gps,
                                  ins_feedback=ins_feedback, vdnm=vdnm)
        self._use_gps = bool(self.filter.prm[Prm.USE_GPS])
        self.has_covariance = True
        self._own = np.empty((1, 1, EST_WIDTH))  # step()'s own estimate row

    def step(self, imu: ImuSample, cmd: ActuatorCommand, gps: GpsFix | None) -> NavEstimate:
        ne = None
        if gps is not None and self._use_gps and gps.fix_quality > 0:
            ne = self.origin.to_ned(gps.lat_deg, gps.lon_deg)
        input_row(imu, cmd, ne, self.filter.row)
        self.step_row(self.filter.row, self._own, 0, 0)
        return self.estimate_from(self._own[0, 0])

    def step_row(self, row: np.ndarray, out: np.ndarray, slot: int, j: int) -> None:
        """One sample on the tick's input row (``Inp``; a fix there is used when this filter uses fixes), the
        estimate into ``out[slot, j]`` (``app.nav.base.RowStrategy``)."""
        f = self.filter
        a = f.kernel_args
        fl = mains_online_row(a[0], a[1], a[2], a[3], a[4], a[5], row, out, slot, j)
        if fl & FLAG_REBUILD:
            f._rebuild()
            out[slot, j, Est.PSI] = f.x[S.PSI]  # the rebuild re-expresses the heading near the new psi0

    def shift_heading_reference(self, delta_rad: float) -> None:
        """The AHRS heading this filter is fed reads ``delta_rad`` less from the next sample on (a heading offset
        A learnt and applied by the tick): the heading error state moves with it, so the filter's belief about
        the true heading, and the AHRS row's innovation, stay what they were. Nothing is learnt twice: whatever
        of A the state had taken in goes with the relabelling, and it decays towards the corrected compass's
        residual as the Gauss-Markov state does. Without the error states there is nothing to move (the heading
        state follows the AHRS rows)."""
        f = self.filter
        if int(f.prm[Prm.NX]) > BPSI:
            f.x[BPSI] -= delta_rad

    def estimate(self, t_s: float, flags: int = 0) -> NavEstimate:
        """The estimate of the filter's present state (after ``filter.step_raw``), ``flags`` its step's."""
        f = self.filter
        mains_estimate_row(f._fbuf, f._ibuf, t_s, flags, self._own[0, 0])
        return self.estimate_from(self._own[0, 0])

    def estimate_from(self, r: np.ndarray) -> NavEstimate:
        """The ``NavEstimate`` of an estimate row this strategy wrote (``MRow``)."""
        t, north, east, psi, u, v, rate, vc, vx, beta, var_n, var_e, health = r[:EST_SMALL].tolist()
        lat, lon = self.origin.to_geodetic(north, east)
        if vx == vx:  # the error states: the current as a vector, along beta_c and across it
            vc, beta = math.hypot(vc, vx), beta + math.atan2(vx, vc)
        cov = r[Est.COV:EST_WIDTH].reshape((N_COV, N_COV)).copy() if r.shape[0] >= EST_WIDTH else None
        return NavEstimate(
            t_s=t, strategy=self.name, north_m=north, east_m=east, heading_rad=wrap_heading(psi),
            u_mps=u, v_mps=v, r_radps=rate, current_speed_mps=vc, current_dir_rad=wrap_heading(beta),
            std_north_m=math.sqrt(max(var_n, 0.0)), std_east_m=math.sqrt(max(var_e, 0.0)),
            lat_deg=lat, lon_deg=lon, covariance=cov, health=int(health),
        )


def wrap_heading(a: float) -> float:
    return (float(a) + math.pi) % (2.0 * math.pi) - math.pi


__all__ = ["FLAG_GAP", "FLAG_GPS", "FLAG_IMU_REJECTED", "FLAG_REBUILD", "FLAG_REJECTED", "FLAG_REPAIRED",
           "BatchResult", "Inp", "MainsFilter", "MainsStrategy", "Meas", "filter_step", "input_row",
           "inputs_from_samples", "kf_update", "mains_step", "run_batch"]
