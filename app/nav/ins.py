"""Strapdown INS in the horizontal plane from the AHRS samples (the paper's INS), open loop or reset by a filter.

Mechanisation, at every AHRS sample (100 Hz), with the AHRS's own attitude ``(phi, theta, psi)``:

    f^n = R(phi, theta, psi) (f^b - b_a)          specific force to NED (b_a: accelerometer bias estimate)
    a^n = f^n + [0, 0, g]                          ImuSample convention: level at rest reads f^b = [0, 0, -g]
    v_k = v_{k-1} + (a_{k-1} + a_k) dt / 2          trapezoidal, north and east
    p_k = p_{k-1} + (v_{k-1} + v_k) dt / 2
    [u_ins, v_ins] = R(psi)^T [v_N, v_E]            body-frame ground velocity

Gravity is along ``D``, so it enters the horizontal channels only through the attitude: a roll or pitch
error of 0.2 deg leaks ``g sin(0.2 deg) = 0.034 m/s^2`` into them, the same order as the accelerometer's
turn-on bias; that, and the bias, is what makes an unaided INS run away. The vertical channel is not
integrated (depth comes from the pressure sensor). ``dt`` is taken from the sample times; a gap longer
than ``max_gap_s``, or a time going backwards, re-anchors the integration (counted) instead of
integrating across it. Non-finite samples are refused and leave the state unchanged (counted).

``reset(north, east, vel_n, vel_e)`` is the filter's feedback (closed loop): position and velocity are
replaced by the filter's estimate after an update so the INS errors cannot run away. A heading
correction (``heading_corr_rad``, subtracted from the AHRS heading) and the bias estimate are the
baseline EKF's feedback.

The integration step is one compiled function over a flat state array (``InsIdx``), so the MA-INS and
the baseline call it from inside their own compiled steps and this class is a thin wrapper over it.
"""

from __future__ import annotations

import math
from enum import IntEnum

import numba
import numpy as np

from app.nav.base import H_NO_GPS, H_NO_IMU, H_REJECTED, Est, Inp
from drivers.vocab.messages import ImuSample


class InsIdx(IntEnum):
    """Index of the INS state array."""

    T = 0  # time of the last integrated sample, s
    N = 1
    E = 2
    VN = 3
    VE = 4
    AN = 5  # last horizontal acceleration (trapezoid)
    AE = 6
    INIT = 7  # 1 once anchored
    BX = 8  # accelerometer bias estimate, body x, m/s^2
    BY = 9
    U = 10  # last body-frame ground velocity
    V = 11
    PSI = 12  # heading used (AHRS heading minus the correction)
    FN = 13  # last horizontal specific force, NED
    FE = 14
    HCORR = 15  # heading correction subtracted from the AHRS heading, rad
    GAPS = 16  # re-anchors after gaps or backward time
    REJECTED = 17  # refused non-finite samples


INS_SIZE = len(InsIdx)


class InsRow(IntEnum):
    """The INS-only strategy's own columns of its estimate row (``app.nav.base.Est``)."""

    U = Est.A1  # body-frame ground velocity
    V = Est.A2
    R = Est.A3  # the gyro's rate

# return codes of ins_step
INS_OK = 0
INS_ANCHORED = 1
INS_GAP = 2
INS_REJECTED = 3


@numba.njit(cache=True)
def ins_step(s: np.ndarray, t: float, roll: float, pitch: float, heading: float,
             fx: float, fy: float, fz: float, max_gap_s: float) -> int:
    if not (math.isfinite(t) and math.isfinite(roll) and math.isfinite(pitch) and math.isfinite(heading)
            and math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)):
        s[InsIdx.REJECTED] += 1.0
        return INS_REJECTED
    psi = heading - s[InsIdx.HCORR]
    fx -= s[InsIdx.BX]
    fy -= s[InsIdx.BY]
    cph, sph = math.cos(roll), math.sin(roll)
    cth, sth = math.cos(pitch), math.sin(pitch)
    cps, sps = math.cos(psi), math.sin(psi)
    fn = cps * cth * fx + (cps * sth * sph - sps * cph) * fy + (cps * sth * cph + sps * sph) * fz
    fe = sps * cth * fx + (sps * sth * sph + cps * cph) * fy + (sps * sth * cph - cps * sph) * fz
    s[InsIdx.FN] = fn
    s[InsIdx.FE] = fe
    s[InsIdx.PSI] = psi
    code = INS_OK
    if s[InsIdx.INIT] == 0.0:
        s[InsIdx.INIT] = 1.0
        code = INS_ANCHORED
    else:
        dt = t - s[InsIdx.T]
        if dt <= 0.0 or dt > max_gap_s:
            s[InsIdx.GAPS] += 1.0
            code = INS_GAP
        else:
            vn0, ve0 = s[InsIdx.VN], s[InsIdx.VE]
            vn = vn0 + 0.5 * (s[InsIdx.AN] + fn) * dt
            ve = ve0 + 0.5 * (s[InsIdx.AE] + fe) * dt
            s[InsIdx.N] += 0.5 * (vn0 + vn) * dt
            s[InsIdx.E] += 0.5 * (ve0 + ve) * dt
            s[InsIdx.VN] = vn
            s[InsIdx.VE] = ve
    s[InsIdx.T] = t
    s[InsIdx.AN] = fn  # gravity is along D: the horizontal acceleration is the horizontal specific force
    s[InsIdx.AE] = fe
    vn, ve = s[InsIdx.VN], s[InsIdx.VE]
    s[InsIdx.U] = cps * vn + sps * ve
    s[InsIdx.V] = -sps * vn + cps * ve
    return code


@numba.njit(cache=True)
def ins_reset(s: np.ndarray, north: float, east: float, vel_n: float, vel_e: float) -> None:
    s[InsIdx.N] = north
    s[InsIdx.E] = east
    s[InsIdx.VN] = vel_n
    s[InsIdx.VE] = vel_e
    psi = s[InsIdx.PSI]
    c, sn = math.cos(psi), math.sin(psi)
    s[InsIdx.U] = c * vel_n + sn * vel_e
    s[InsIdx.V] = -sn * vel_n + c * vel_e


def new_ins_state(north_m: float = 0.0, east_m: float = 0.0, vel_n_mps: float = 0.0,
                  vel_e_mps: float = 0.0) -> np.ndarray:
    s = np.zeros(INS_SIZE)
    s[InsIdx.N], s[InsIdx.E], s[InsIdx.VN], s[InsIdx.VE] = north_m, east_m, vel_n_mps, vel_e_mps
    return s


class StrapdownIns:
    """Horizontal strapdown INS (mechanisation in the module docstring). Pure: no I/O, no clock."""

    def __init__(self, *, north_m: float = 0.0, east_m: float = 0.0, vel_n_mps: float = 0.0,
                 vel_e_mps: float = 0.0, max_gap_s: float = 1.0) -> None:
        if not max_gap_s > 0.0:
            raise ValueError(f"INS max_gap_s must be positive, got {max_gap_s!r}")
        self.state = new_ins_state(north_m, east_m, vel_n_mps, vel_e_mps)
        self.max_gap_s = float(max_gap_s)

    def step(self, imu: ImuSample) -> int:
        """Integrate one AHRS sample; returns INS_OK, INS_ANCHORED, INS_GAP or INS_REJECTED."""
        fx, fy, fz = imu.accel_frd_mps2
        return ins_step(self.state, imu.t_s, imu.roll_rad, imu.pitch_rad, imu.heading_rad, fx, fy, fz,
                        self.max_gap_s)

    def reset(self, north: float, east: float, vel_n: float, vel_e: float) -> None:
        """Feedback from the filter: replace position and velocity by its estimate."""
        ins_reset(self.state, float(north), float(east), float(vel_n), float(vel_e))

    def set_accel_bias(self, bx_mps2: float, by_mps2: float) -> None:
        self.state[InsIdx.BX], self.state[InsIdx.BY] = bx_mps2, by_mps2

    def set_heading_correction(self, corr_rad: float) -> None:
        self.state[InsIdx.HCORR] = corr_rad

    @property
    def north_m(self) -> float:
        return float(self.state[InsIdx.N])

    @property
    def east_m(self) -> float:
        return float(self.state[InsIdx.E])

    @property
    def vel_ned_mps(self) -> tuple[float, float]:
        return float(self.state[InsIdx.VN]), float(self.state[InsIdx.VE])

    @property
    def body_velocity_mps(self) -> tuple[float, float]:
        """``[u_ins, v_ins] = R(psi)^T [v_N, v_E]`` with the last AHRS heading."""
        return float(self.state[InsIdx.U]), float(self.state[InsIdx.V])

    @property
    def heading_rad(self) -> float:
        h = float(self.state[InsIdx.PSI])
        return (h + math.pi) % (2.0 * math.pi) - math.pi

    @property
    def gaps(self) -> int:
        return int(self.state[InsIdx.GAPS])

    @property
    def rejected(self) -> int:
        return int(self.state[InsIdx.REJECTED])


@numba.njit(cache=True)
def ins_online_row(s: np.ndarray, row: np.ndarray, max_gap_s: float, out: np.ndarray, slot: int, j: int) -> None:
    """The INS-only strategy's step on the tick's input row (``Inp``), its estimate into ``out[slot, j]``
    (``Est``; no covariance: the open-loop INS keeps none)."""
    code = ins_step(s, row[Inp.T], row[Inp.ROLL], row[Inp.PITCH], row[Inp.HEADING], row[Inp.FX], row[Inp.FY],
                    row[Inp.FZ], max_gap_s)
    health = H_NO_GPS
    if code == INS_REJECTED:
        health |= H_REJECTED | H_NO_IMU
    o = out[slot, j]
    o[Est.T] = row[Inp.T]
    o[Est.NORTH] = s[InsIdx.N]
    o[Est.EAST] = s[InsIdx.E]
    o[Est.PSI] = s[InsIdx.PSI]
    o[InsRow.U] = s[InsIdx.U]
    o[InsRow.V] = s[InsIdx.V]
    o[InsRow.R] = row[Inp.R_GYRO]
    o[Est.A4] = math.nan
    o[Est.A5] = math.nan
    o[Est.A6] = math.nan
    o[Est.VAR_N] = math.nan
    o[Est.VAR_E] = math.nan
    o[Est.HEALTH] = health
