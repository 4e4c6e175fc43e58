"""6-DOF nonlinear dynamic model (NLDM) of the HRC-AUV: the truth of every simulation.

Notation (Fossen, Handbook of Marine Craft Hydrodynamics and Motion Control, 2nd ed.):

    eta = [x, y, z, phi, theta, psi]      NED position, Euler angles zyx
    nu  = [u, v, w, p, q, r]              body FRD velocity over ground
    nu_r = nu - nu_c - nu_w               relative to the water (current nu_c, wave orbital nu_w)

    eta_dot  = J(eta) nu                                          (Fossen eq. 2.53)
    M nu_r_dot + C(nu_r) nu_r + D(nu_r) nu_r + g(eta) = tau        (Fossen ch. 10)

valid for an irrotational current constant in NED, with ``C_RB`` in its linear-velocity-independent
form (Fossen Property 10.1), so the state integrates ``nu_r`` directly and position follows
``p_dot = R(Theta) (nu_r + nu_w) + v_c^n``.

- ``M = M_RB + M_A`` is constant (``app.vehicle_model.mass_matrix``): inverted once.
- ``C_RB(nu_2) nu = [m nu2 x nu1 + m nu2 x (nu2 x r_g);  m r_g x (nu2 x nu1) + nu2 x I_o nu2]``.
- ``C_A(nu_r) nu_r = [nu2 x a;  nu1 x a + nu2 x b]``, ``a = A11 nu1``, ``b = A22 nu2`` (Munk moment).
- ``D``: linear (time constants) plus axial drag ``X_uu |u| u``, strip-theory cross-flow drag over the
  hull, hull lift ``Y_uv u v`` at ``x_cp``.
- ``g(eta)``: restoring forces with W, B and r_g (Fossen eq. 4.6).
- ``tau``: propeller ``(1-t) rho D^4 (KT0 |n| n - k_J |n| Va/D)`` and fin lift
  ``Y_f = -L_f |u| (u delta_r + v + x_f r)``, ``Z_f = -L_f |u| (u delta_s + w - x_f q)``, plus the
  fixed stabilisers' ``-L_fix |u| (v + x_f r)`` and ``-L_fix |u| (w - x_f q)``.

Sign conventions: positive rudder turns the vehicle to starboard (r > 0, opposite to Prestero's
sign); positive stern plane pitches the nose down (dives), as in Prestero.

Actuators are first-order lags with position and rate limits. Integration: classical RK4 at the
AHRS period (0.01 s). RK4 because the yaw/sway modes and the 0.1 s fin servo are stiff enough that
forward Euler at 0.01 s loses energy consistency in long turns; RK4 at 0.01 s keeps the circle
closing to centimetres per turn (tests/scenario). The step is compiled with numba: a scalar loop of
this size runs at about 2 us per derivative, where numpy on 6-vectors spends that on each call.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numba
import numpy as np

from app.config import VehicleConfig
from app.vehicle_model import Hydro, derive, mass_matrix


class X(IntEnum):
    """Index of the plant state vector."""

    N = 0
    E = 1
    D = 2
    PHI = 3
    THETA = 4
    PSI = 5
    UR = 6
    VR = 7
    WR = 8
    P = 9
    Q = 10
    R = 11
    DELTA_R = 12
    DELTA_S = 13
    RPM = 14


STATE_DIM = len(X)


class PI(IntEnum):
    """Index of the packed parameter vector handed to the compiled kernels."""

    M = 0
    W = 1
    B = 2
    XG = 3
    ZG = 4
    IXX = 5
    IYY = 6
    IZZ = 7
    IXZ = 8
    XUDOT = 9
    YVDOT = 10
    ZWDOT = 11
    KPDOT = 12
    MQDOT = 13
    NRDOT = 14
    XU = 15
    YV = 16
    ZW = 17
    KP = 18
    MQ = 19
    NR = 20
    XUU = 21
    CF = 22
    YUV = 23
    XCP = 24
    FIN = 25
    XFIN = 26
    FINMAX = 27
    FINRATE = 28
    FINTAU = 29
    RHO = 30
    PROPD = 31
    KT0 = 32
    KTS = 33
    WAKE = 34
    TDED = 35
    RPMMAX = 36
    PROPTAU = 37
    FIXFIN = 38


def pack(hy: Hydro) -> np.ndarray:
    p = np.zeros(len(PI))
    p[PI.M], p[PI.W], p[PI.B], p[PI.XG], p[PI.ZG] = hy.m, hy.W, hy.B, hy.x_g, hy.z_g
    p[PI.IXX], p[PI.IYY], p[PI.IZZ], p[PI.IXZ] = hy.Ixx, hy.Iyy, hy.Izz, hy.Ixz
    p[PI.XUDOT], p[PI.YVDOT], p[PI.ZWDOT] = hy.Xudot, hy.Yvdot, hy.Zwdot
    p[PI.KPDOT], p[PI.MQDOT], p[PI.NRDOT] = hy.Kpdot, hy.Mqdot, hy.Nrdot
    p[PI.XU], p[PI.YV], p[PI.ZW], p[PI.KP], p[PI.MQ], p[PI.NR] = hy.Xu, hy.Yv, hy.Zw, hy.Kp, hy.Mq, hy.Nr
    p[PI.XUU], p[PI.CF], p[PI.YUV], p[PI.XCP] = hy.Xuu, hy.crossflow_gain, hy.Yuv, hy.x_cp
    p[PI.FIN], p[PI.XFIN], p[PI.FINMAX] = hy.fin_gain, hy.x_fin, hy.fin_max_rad
    p[PI.FIXFIN] = hy.fixed_fin_gain
    p[PI.FINRATE], p[PI.FINTAU] = hy.fin_rate_radps, hy.fin_tau_s
    p[PI.RHO], p[PI.PROPD], p[PI.KT0], p[PI.KTS] = hy.rho, hy.prop_d, hy.kt0, hy.kt_slope
    p[PI.WAKE], p[PI.TDED], p[PI.RPMMAX], p[PI.PROPTAU] = hy.wake, hy.thrust_deduction, hy.rpm_max, hy.prop_tau_s
    return p


@numba.njit(cache=True, fastmath=False)
def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


@numba.njit(cache=True)
def generalized_force(nu_r: np.ndarray, act: np.ndarray, eta_att: np.ndarray, p: np.ndarray,
                      strip_x: np.ndarray, strip_w: np.ndarray, out: np.ndarray) -> None:
    """Right-hand side ``tau - C(nu_r) nu_r - D(nu_r) nu_r - g(eta)`` (6-vector into ``out``)."""
    u, v, w, pp, q, r = nu_r[0], nu_r[1], nu_r[2], nu_r[3], nu_r[4], nu_r[5]
    delta_r, delta_s, n_rpm = act[0], act[1], act[2]
    phi, theta = eta_att[0], eta_att[1]
    m, xg, zg = p[PI.M], p[PI.XG], p[PI.ZG]

    # --- C_RB(nu2) nu: m nu2 x nu1 + m nu2 x (nu2 x r_g);  m r_g x (nu2 x nu1) + nu2 x (I_o nu2)
    c1x = q * w - r * v
    c1y = r * u - pp * w
    c1z = pp * v - q * u
    # nu2 x r_g, r_g = (xg, 0, zg)
    sx = q * zg
    sy = r * xg - pp * zg
    sz = -q * xg
    c2x = q * sz - r * sy
    c2y = r * sx - pp * sz
    c2z = pp * sy - q * sx
    Fx = m * (c1x + c2x)
    Fy = m * (c1y + c2y)
    Fz = m * (c1z + c2z)
    # r_g x (nu2 x nu1)
    Mx = m * (0.0 * c1z - zg * c1y)
    My = m * (zg * c1x - xg * c1z)
    Mz = m * (xg * c1y - 0.0 * c1x)
    Ixx, Iyy, Izz, Ixz = p[PI.IXX], p[PI.IYY], p[PI.IZZ], p[PI.IXZ]
    Ip_x = Ixx * pp + Ixz * r
    Ip_y = Iyy * q
    Ip_z = Ixz * pp + Izz * r
    Mx += q * Ip_z - r * Ip_y
    My += r * Ip_x - pp * Ip_z
    Mz += pp * Ip_y - q * Ip_x

    # --- C_A(nu_r) nu_r: a = -diag(Xudot, Yvdot, Zwdot) nu1, b = -diag(Kpdot, Mqdot, Nrdot) nu2
    ax = -p[PI.XUDOT] * u
    ay = -p[PI.YVDOT] * v
    az = -p[PI.ZWDOT] * w
    bx = -p[PI.KPDOT] * pp
    by = -p[PI.MQDOT] * q
    bz = -p[PI.NRDOT] * r
    Fx += q * az - r * ay
    Fy += r * ax - pp * az
    Fz += pp * ay - q * ax
    Mx += (v * az - w * ay) + (q * bz - r * by)
    My += (w * ax - u * az) + (r * bx - pp * bz)
    Mz += (u * ay - v * ax) + (pp * by - q * bx)

    # --- damping: linear, axial drag, strip cross-flow, hull lift
    Dx = p[PI.XU] * u + p[PI.XUU] * abs(u) * u
    Dy = p[PI.YV] * v + p[PI.YUV] * u * v
    Dz = p[PI.ZW] * w + p[PI.YUV] * u * w
    Dk = p[PI.KP] * pp
    Dm = p[PI.MQ] * q - p[PI.XCP] * p[PI.YUV] * u * w
    Dn = p[PI.NR] * r + p[PI.XCP] * p[PI.YUV] * u * v
    cf = p[PI.CF]
    for i in range(strip_x.shape[0]):
        xs = strip_x[i]
        vs = v + xs * r
        ws = w - xs * q
        fy = cf * strip_w[i] * abs(vs) * vs
        fz = cf * strip_w[i] * abs(ws) * ws
        Dy += fy
        Dn += xs * fy
        Dz += fz
        Dm -= xs * fz

    # --- restoring forces g(eta), CB at the origin
    W, B = p[PI.W], p[PI.B]
    sth, cth = np.sin(theta), np.cos(theta)
    sph, cph = np.sin(phi), np.cos(phi)
    gx = (W - B) * sth
    gy = -(W - B) * cth * sph
    gz = -(W - B) * cth * cph
    gk = zg * W * cth * sph
    gm = zg * W * sth + xg * W * cth * cph
    gn = -xg * W * cth * sph

    # --- propeller and fins
    n = n_rpm / 60.0
    d = p[PI.PROPD]
    va = (1.0 - p[PI.WAKE]) * u
    thrust = (1.0 - p[PI.TDED]) * p[PI.RHO] * d**4 * (p[PI.KT0] * abs(n) * n - p[PI.KTS] * abs(n) * va / d)
    lf, xf = p[PI.FIN], p[PI.XFIN]
    lfix = p[PI.FIXFIN]
    Yf = -lf * abs(u) * (u * delta_r + v + xf * r) - lfix * abs(u) * (v + xf * r)
    Zf = -lf * abs(u) * (u * delta_s + w - xf * q) - lfix * abs(u) * (w - xf * q)

    out[0] = thrust + Dx - Fx - gx
    out[1] = Yf + Dy - Fy - gy
    out[2] = Zf + Dz - Fz - gz
    out[3] = Dk - Mx - gk
    out[4] = -xf * Zf + Dm - My - gm
    out[5] = xf * Yf + Dn - Mz - gn


@numba.njit(cache=True)
def derivatives(x: np.ndarray, cmd: np.ndarray, vc_ned: np.ndarray, vw_body: np.ndarray, p: np.ndarray,
                minv: np.ndarray, strip_x: np.ndarray, strip_w: np.ndarray, xdot: np.ndarray) -> None:
    """State derivative of the plant: kinematics, kinetics and actuator dynamics as separate steps."""
    phi, theta, psi = x[3], x[4], x[5]
    ur, vr, wr, pp, q, r = x[6], x[7], x[8], x[9], x[10], x[11]
    cph, sph = np.cos(phi), np.sin(phi)
    cth, sth = np.cos(theta), np.sin(theta)
    cps, sps = np.cos(psi), np.sin(psi)

    # kinematics: p_dot = R(Theta) (nu_r + nu_w) + v_c^n,  Theta_dot = T(Theta) nu_2
    ub, vb, wb = ur + vw_body[0], vr + vw_body[1], wr + vw_body[2]
    xdot[0] = (cps * cth) * ub + (-sps * cph + cps * sth * sph) * vb + (sps * sph + cps * cph * sth) * wb + vc_ned[0]
    xdot[1] = (sps * cth) * ub + (cps * cph + sph * sth * sps) * vb + (-cps * sph + sps * sth * cph) * wb + vc_ned[1]
    xdot[2] = (-sth) * ub + (cth * sph) * vb + (cth * cph) * wb + vc_ned[2]
    cth_safe = cth if abs(cth) > 1e-6 else 1e-6
    xdot[3] = pp + (sph * q + cph * r) * sth / cth_safe
    xdot[4] = cph * q - sph * r
    xdot[5] = (sph * q + cph * r) / cth_safe

    # kinetics: nu_r_dot = M^-1 (tau - C nu_r - D nu_r - g)
    nu_r = x[6:12]
    act = x[12:15]
    att = x[3:5]
    f = np.empty(6)
    generalized_force(nu_r, act, att, p, strip_x, strip_w, f)
    for i in range(6):
        acc = 0.0
        for j in range(6):
            acc += minv[i, j] * f[j]
        xdot[6 + i] = acc

    # actuators: first-order lags, commands clipped to position limits, rates to rate limits
    fmax, frate, ftau = p[PI.FINMAX], p[PI.FINRATE], p[PI.FINTAU]
    xdot[12] = _clip((_clip(cmd[0], -fmax, fmax) - x[12]) / ftau, -frate, frate)
    xdot[13] = _clip((_clip(cmd[1], -fmax, fmax) - x[13]) / ftau, -frate, frate)
    rmax = p[PI.RPMMAX]
    xdot[14] = (_clip(cmd[2], -rmax, rmax) - x[14]) / p[PI.PROPTAU]


@numba.njit(cache=True)
def rk4_step(x: np.ndarray, cmd: np.ndarray, vc_ned: np.ndarray, vw_body: np.ndarray, p: np.ndarray,
             minv: np.ndarray, strip_x: np.ndarray, strip_w: np.ndarray, dt: float, out: np.ndarray) -> None:
    """One classical Runge-Kutta 4 step with inputs held over the step (zero-order hold)."""
    n = x.shape[0]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    tmp = np.empty(n)
    derivatives(x, cmd, vc_ned, vw_body, p, minv, strip_x, strip_w, k1)
    for i in range(n):
        tmp[i] = x[i] + 0.5 * dt * k1[i]
    derivatives(tmp, cmd, vc_ned, vw_body, p, minv, strip_x, strip_w, k2)
    for i in range(n):
        tmp[i] = x[i] + 0.5 * dt * k2[i]
    derivatives(tmp, cmd, vc_ned, vw_body, p, minv, strip_x, strip_w, k3)
    for i in range(n):
        tmp[i] = x[i] + dt * k3[i]
    derivatives(tmp, cmd, vc_ned, vw_body, p, minv, strip_x, strip_w, k4)
    for i in range(n):
        out[i] = x[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    # keep the heading in [-pi, pi) so it never grows without bound over long runs
    out[5] = (out[5] + np.pi) % (2.0 * np.pi) - np.pi


@numba.njit(cache=True)
def simulate_open_loop(x0: np.ndarray, cmds: np.ndarray, vc_ned: np.ndarray, vw_body: np.ndarray,
                       p: np.ndarray, minv: np.ndarray, strip_x: np.ndarray, strip_w: np.ndarray,
                       dt: float) -> np.ndarray:
    """Integrate a whole pre-computed input schedule (one row per step); returns states, rows 0..n."""
    n = cmds.shape[0]
    xs = np.empty((n + 1, x0.shape[0]))
    xs[0] = x0
    for k in range(n):
        rk4_step(xs[k], cmds[k], vc_ned[k], vw_body[k], p, minv, strip_x, strip_w, dt, xs[k + 1])
    return xs


@numba.njit(cache=True)
def ground_motion(x: np.ndarray, xdot: np.ndarray, vc_ned: np.ndarray, vw_body: np.ndarray, out: np.ndarray) -> None:
    """Ground velocity and kinematic acceleration in NED, and ground velocity in body axes, into ``out``:
    ``[v_N, v_E, v_D, a_N, a_E, a_D, u, v, w]``.

    ``a = d/dt (R nu_r) = R (nu_r_dot + omega x nu_r)``: what the accelerometer integrates. The slow
    current's and the wave velocity's own rates are left out: zero-mean, and below the accelerometer
    noise at depth."""
    phi, theta, psi = x[3], x[4], x[5]
    cph, sph = np.cos(phi), np.sin(phi)
    cth, sth = np.cos(theta), np.sin(theta)
    cps, sps = np.cos(psi), np.sin(psi)
    r00, r01, r02 = cps * cth, -sps * cph + cps * sth * sph, sps * sph + cps * cph * sth
    r10, r11, r12 = sps * cth, cps * cph + sph * sth * sps, -cps * sph + sps * sth * cph
    r20, r21, r22 = -sth, cth * sph, cth * cph
    ur, vr, wr, p, q, r = x[6], x[7], x[8], x[9], x[10], x[11]
    ub, vb, wb = ur + vw_body[0], vr + vw_body[1], wr + vw_body[2]
    vn = r00 * ub + r01 * vb + r02 * wb + vc_ned[0]
    ve = r10 * ub + r11 * vb + r12 * wb + vc_ned[1]
    vd = r20 * ub + r21 * vb + r22 * wb + vc_ned[2]
    bx = xdot[6] + (q * wr - r * vr)
    by = xdot[7] + (r * ur - p * wr)
    bz = xdot[8] + (p * vr - q * ur)
    out[0], out[1], out[2] = vn, ve, vd
    out[3] = r00 * bx + r01 * by + r02 * bz
    out[4] = r10 * bx + r11 * by + r12 * bz
    out[5] = r20 * bx + r21 * by + r22 * bz
    out[6] = r00 * vn + r10 * ve + r20 * vd
    out[7] = r01 * vn + r11 * ve + r21 * vd
    out[8] = r02 * vn + r12 * ve + r22 * vd


@dataclass(frozen=True)
class Nldm:
    """The plant with its parameters compiled once; all methods are pure (no I/O, no clock)."""

    hydro: Hydro
    params: np.ndarray
    minv: np.ndarray

    @classmethod
    def from_config(cls, vehicle: VehicleConfig) -> Nldm:
        hy = derive(vehicle)
        return cls(hydro=hy, params=pack(hy), minv=np.linalg.inv(mass_matrix(hy)))

    def initial_state(self, *, north_m: float = 0.0, east_m: float = 0.0, down_m: float = 0.0,
                      heading_rad: float = 0.0, u_mps: float = 0.0, rpm: float = 0.0) -> np.ndarray:
        x = np.zeros(STATE_DIM)
        x[X.N], x[X.E], x[X.D], x[X.PSI], x[X.UR], x[X.RPM] = north_m, east_m, down_m, heading_rad, u_mps, rpm
        return x

    def step(self, x: np.ndarray, cmd: np.ndarray, vc_ned: np.ndarray, vw_body: np.ndarray, dt: float,
             out: np.ndarray | None = None) -> np.ndarray:
        """Advance by ``dt``; ``cmd = [rudder_rad, stern_plane_rad, rpm]``."""
        if out is None:
            out = np.empty_like(x)
        rk4_step(x, cmd, vc_ned, vw_body, self.params, self.minv, self.hydro.strip_x, self.hydro.strip_w, dt, out)
        return out

    def xdot(self, x: np.ndarray, cmd: np.ndarray, vc_ned: np.ndarray | None = None,
             vw_body: np.ndarray | None = None, out: np.ndarray | None = None) -> np.ndarray:
        if out is None:
            out = np.empty_like(x)
        z3 = np.zeros(3)
        derivatives(x, cmd, z3 if vc_ned is None else vc_ned, z3 if vw_body is None else vw_body,
                    self.params, self.minv, self.hydro.strip_x, self.hydro.strip_w, out)
        return out

    def force(self, nu_r: np.ndarray, act: np.ndarray, att: np.ndarray | None = None) -> np.ndarray:
        """``tau - C nu_r - D nu_r - g`` at a relative velocity, actuator state and (phi, theta)."""
        out = np.empty(6)
        generalized_force(np.ascontiguousarray(nu_r, dtype=float), np.ascontiguousarray(act, dtype=float),
                          np.zeros(2) if att is None else np.ascontiguousarray(att, dtype=float),
                          self.params, self.hydro.strip_x, self.hydro.strip_w, out)
        return out

    def run(self, x0: np.ndarray, cmds: np.ndarray, vc_ned: np.ndarray, vw_body: np.ndarray, dt: float) -> np.ndarray:
        """Open-loop integration of a schedule; inputs are arrays with one row per step."""
        return simulate_open_loop(x0, np.ascontiguousarray(cmds), np.ascontiguousarray(vc_ned),
                                  np.ascontiguousarray(vw_body), self.params, self.minv,
                                  self.hydro.strip_x, self.hydro.strip_w, dt)

    def kinetic_energy_j(self, x: np.ndarray) -> float:
        """1/2 nu_r^T M nu_r (rigid body plus added mass), for the decay test."""
        nu = x[X.UR:X.R + 1]
        return 0.5 * float(nu @ np.linalg.inv(self.minv) @ nu)
