"""The MA-INS's compiled step with the ablations' hooks (``tools/analysis/s4_gap.py``): tools only.

``step`` is ``app.nav.mains.mains_step`` call for call (the filter's own compiled parts: the interval, the
predictions, the INS, the z update, the fix, the feedback, the hygiene), with hooks chosen by the bits of
``mode`` that read the truth from an oracle array. With ``mode`` 0 it is the vehicle's step: ``s4_gap`` checks
each replay of that kind against the flight's online estimate, and refuses a difference (a stale compiled cache
of this module after a change of ``app/nav/mains.py`` would show there: numba's cache follows this file only).
The vehicle's code path never sees the oracle: ``app/nav`` is not changed by any of it.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from app.nav.base import Inp
from app.nav.ins import INS_GAP, INS_OK, INS_REJECTED, InsIdx, ins_step
from app.nav.kfcore import update_block_correlated, wrap_pi
from app.nav.mains import (
    BLOCK_ROWS,
    BPSI,
    FLAG_GAP,
    FLAG_GPS,
    FLAG_IMU_REJECTED,
    FLAG_REBUILD,
    FLAG_REJECTED,
    N_BLK,
    SCALAR_ROWS,
    VCX,
    WHITE,
    Aux,
    Blk,
    Bz,
    Cnt,
    KfModel,
    KfState,
    KfWork,
    Mat,
    Prm,
    S,
    Ws,
    _block_d,
    _carve,
    _gps_update,
    _hygiene,
    _imu_finite,
    _interval,
    _predictions,
    _scalar_row,
    _z_rows,
    feedback_reset,
    kf_update,
)

# the oracle array's columns (per row): the AHRS's own heading error, the true water velocity, in a turn
O_HERR, O_UR, O_VR, O_TURN = range(4)
N_ORA = 4
# the hooks (bits of ``mode``)
M_INS_TRUE = 1  # the INS turned by the true heading (the AHRS less its own error); the AHRS row as measured
M_INS_BPSI = 2  # the INS turned by the AHRS less the filter's b_psi, b_psi's column in its position rows
M_CLAMP_UV = 4  # u, v set to the truth's water velocity after every update (their covariance to nothing)
M_CLAMP_TURNS = 8  # ... only in turns (O_TURN)
CLAMP_VAR = 1e-12  # the clamped states' variance (m/s)^2: known, kept positive for the hygiene test


@numba.njit(cache=True)
def rows_bpsi(st: KfState, wk: KfWork, lin: KfModel, psi_prev: float, psi_now: float, dt: float
              ) -> tuple[float, int]:
    """``kf_update``'s fed-back branch with b_psi's column in the position rows. The INS is turned by the AHRS
    less b_psi's estimate, so its position increment depends on that estimate as the ideal's position error on its
    heading error: ``d z_xy / d b_psi = -dt J R(psi) [u, v]``, ``J R w = [-w_E, w_N]`` (``D``: how the rows
    depend on the previous estimate, ``kf_update``'s docstring)."""
    x, P, prm, z, w1, innov, svar = st.x, st.P, st.prm, wk.zbuf, wk.w1, wk.innov, wk.svar
    bz, ws, wb, D, W2, gstate = wk.bz, wk.ws, wk.wb, wk.D, wk.W2, wk.gstate
    for a in range(N_BLK):
        bz[Bz.Z, a] = z[BLOCK_ROWS[a]]
        bz[Bz.REPS, a] = prm[Prm.RD0 + a]
    _block_d(D, x.shape[0], prm[Prm.BETA_C], psi_prev, psi_now, dt, x, False)  # its own b_psi column below
    cp, sp = math.cos(psi_prev), math.sin(psi_prev)
    wn, we = cp * x[S.U] - sp * x[S.V], sp * x[S.U] + cp * x[S.V]
    D[Blk.X, BPSI] = dt * we
    D[Blk.Y, BPSI] = -dt * wn
    nis = 0.0
    status = 0
    if update_block_correlated(x, P, W2[Mat.P_PREV], lin.M, gstate, D, bz, wb, ws):
        for a in range(N_BLK):
            t = bz[Bz.INNOV, a]
            for b in range(a):
                t -= ws[Ws.CHOL, a, b] * w1[WHITE, b]
            w1[WHITE, a] = t / ws[Ws.CHOL, a, a]
            nis += w1[WHITE, a] ** 2
            innov[BLOCK_ROWS[a]] = bz[Bz.INNOV, a]
            svar[BLOCK_ROWS[a]] = bz[Bz.VAR, a]
    else:
        status = 2
    for row in SCALAR_ROWS:
        nis += _scalar_row(x, P, lin.hidx, lin.hv, z, prm, w1, innov, svar, row)
    return nis, status


@numba.njit(cache=True)
def step(st: KfState, wk: KfWork, lin: KfModel, inputs: np.ndarray, ora: np.ndarray, mode: int, k: int) -> int:
    """``app.nav.mains.mains_step`` with the hooks of ``mode`` (the same calls in the same order)."""
    x, P, ins, aux, cnt, prm, W2 = st.x, st.P, st.ins, st.aux, st.cnt, st.prm, wk.W2
    n = x.shape[0]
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
    vx_prev = x[VCX] if n > VCX else 0.0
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
    h = inputs[k, Inp.HEADING]
    bpsi = (mode & M_INS_BPSI) != 0 and n > BPSI
    if mode & M_INS_TRUE:
        h -= ora[k, O_HERR]
    elif bpsi:
        h -= x[BPSI]
    code = ins_step(ins, t, inputs[k, Inp.ROLL], inputs[k, Inp.PITCH], h, inputs[k, Inp.FX], inputs[k, Inp.FY],
                    inputs[k, Inp.FZ], prm[Prm.MAX_GAP])
    if prm[Prm.FEEDBACK] != 0.0 and code == INS_OK:
        cb, sb = math.cos(prm[Prm.BETA_C]), math.sin(prm[Prm.BETA_C])
        ins[InsIdx.N] += dt * (vc_prev * cb - vx_prev * sb)
        ins[InsIdx.E] += dt * (vc_prev * sb + vx_prev * cb)
    if code == INS_GAP:
        flags |= FLAG_GAP
    updated = False
    if prm[Prm.USE_Z] != 0.0 and code != INS_REJECTED:
        _z_rows(wk.zbuf, ins, inputs, k)  # the AHRS row: the heading as measured, whatever the INS was turned by
        block_ok = nstep == 1 and code == INS_OK
        if bpsi and prm[Prm.FEEDBACK] != 0.0 and block_ok:
            nis, status = rows_bpsi(st, wk, lin, psi_prev, ins[InsIdx.PSI], dt)
        else:
            nis, status = kf_update(st, wk, lin, block_ok, psi_prev, ins[InsIdx.PSI], dt)
        aux[Aux.NIS] = nis
        if status == 1:
            cnt[Cnt.INS_SKIPPED] += 1
        elif status == 2:
            cnt[Cnt.BLOCK_FAIL] += 1
        cnt[Cnt.Z_USED] += 1
        updated = True
    g = _gps_update(x, P, aux, cnt, prm, wk, inputs, k)
    flags |= g
    if (mode & M_CLAMP_UV) and ((mode & M_CLAMP_TURNS) == 0 or ora[k, O_TURN] != 0.0):
        x[S.U] = ora[k, O_UR]
        x[S.V] = ora[k, O_VR]
        for j in range(n):
            P[S.U, j] = 0.0
            P[j, S.U] = 0.0
            P[S.V, j] = 0.0
            P[j, S.V] = 0.0
        P[S.U, S.U] = CLAMP_VAR
        P[S.V, S.V] = CLAMP_VAR
    if (updated or g == FLAG_GPS) and prm[Prm.FEEDBACK] != 0.0:
        feedback_reset(x, ins, prm[Prm.HEADING_FB] != 0.0)  # as mains_step: the INS turned by AHRS less b_psi
    flags |= _hygiene(P, cnt, prm, W2)
    if abs(wrap_pi(x[S.PSI] - lin.psi0)) > prm[Prm.THR]:
        flags |= FLAG_REBUILD
    return flags


@numba.njit(cache=True)
def replay_rows(fb: np.ndarray, ib: np.ndarray, inputs: np.ndarray, ora: np.ndarray, mode: int, k0: int,
                M: np.ndarray, hidx: np.ndarray, hv: np.ndarray, psi0: float, out_vc: np.ndarray) -> int:
    """Rows ``k0..`` of ``inputs`` through ``step`` on a filter's buffers (``MainsFilter._fbuf``, ``_ibuf``), the
    published current speed of each into ``out_vc`` (the vector's length with the error states, as
    ``MainsStrategy`` publishes it); stops after a step asking for a rebuild and returns the next row."""
    st, wk = _carve(fb, ib)
    lin = KfModel(M, hidx, hv, psi0)
    x, zbuf = st.x, wk.zbuf
    for k in range(k0, inputs.shape[0]):
        for j in range(zbuf.shape[0]):
            zbuf[j] = np.nan
        fl = step(st, wk, lin, inputs, ora, mode, k)
        out_vc[k] = math.hypot(x[S.VC], x[VCX]) if x.shape[0] > VCX else x[S.VC]
        if fl & FLAG_REBUILD:
            return k + 1
    return inputs.shape[0]
