"""The NLDM reduced to the horizontal plane (surge, sway, yaw), from ``Hydro``, plus the actuator models.

Reduction of ``sim/nldm.py``'s ``M nu_r_dot = tau - C(nu_r) nu_r - D(nu_r) nu_r - g(eta)``:
``w = p = q = 0`` and ``phi = theta = 0``, and the heave, roll and pitch rows are dropped together with
their accelerations (``w_dot = p_dot = q_dot = 0``). So ``M_3 = M[(u, v, r), (u, v, r)]``:

    M_3 = [[m - X_udot, 0,            0          ],
           [0,          m - Y_vdot,   m x_g      ],
           [0,          m x_g,        I_z - N_rdot]]

The roll coupling ``-m z_g p_dot`` of the full sway equation is left out: in the NLDM a turn rolls the
vehicle through a fast, damped mode (about 4 rad/s here) that settles to a constant heel, where
``p_dot = 0`` and the reduced equations hold exactly; only the roll transient is not represented
(it belongs to the model error the filters' process noise covers). The VDNM (``app/nav/vdnm.py``) and
its finite-difference test use this same reduction.

With ``w = p = q = 0`` the NLDM's generalized force rows become, in closed form (``Y_f`` the fin force)::

    X = T(n, u) + X_u u + X_uu |u| u + m v r + m x_g r^2 - Y_vdot v r
    Y = Y_f + Y_v v + Y_uv u v + sum_i c_f w_i |v + x_i r| (v + x_i r) - (m - X_udot) u r
    N = x_f Y_f + N_r r + x_cp Y_uv u v + sum_i x_i c_f w_i |v + x_i r| (v + x_i r)
        - m x_g u r - (X_udot - Y_vdot) u v                                 (the Munk moment)
    Y_f = -L_f |u| (u delta + v + x_f r) - L_fix |u| (v + x_f r)
    T(n, u) = (1 - t) rho D^4 (KT0 |n| n - k_J |n| (1 - w) u / D),  n in rev/s

Actuators as the NLDM has them: first-order lags with position and rate limits (fins) and a first-order
shaft speed (propeller), stepped exactly for the lag and then rate-clipped over the step.
"""

from __future__ import annotations

import math
from enum import IntEnum

import numba
import numpy as np

from app.vehicle_model import Hydro, mass_matrix

REDUCED = (0, 1, 5)  # rows/columns of the 6-DOF M kept by the reduction (u, v, r)


class Dof3(IntEnum):
    """Index of the reduced model's velocity ``nu = [u, v, r]`` and of its forces ``(X, Y, N)``."""

    SURGE = 0
    SWAY = 1
    YAW = 2


class Act(IntEnum):
    """Index of the actuator state ``act = [delta, n_rpm]``."""

    RUDDER = 0
    RPM = 1


class P3(IntEnum):
    """Index of the packed 3-DOF parameter vector."""

    M = 0
    XG = 1
    XUDOT = 2
    YVDOT = 3
    XU = 4
    XUU = 5
    YV = 6
    NR = 7
    YUV = 8
    XCP = 9
    CF = 10
    FIN = 11
    FIXFIN = 12
    XFIN = 13
    RHO = 14
    PROPD = 15
    KT0 = 16
    KTS = 17
    WAKE = 18
    TDED = 19
    FINMAX = 20
    FINRATE = 21
    FINTAU = 22
    RPMMAX = 23
    PROPTAU = 24


def mass_matrix_3dof(hy: Hydro) -> np.ndarray:
    """``M_3``: the 6-DOF ``M`` restricted to (u, v, r) (the reduction above)."""
    return mass_matrix(hy)[np.ix_(REDUCED, REDUCED)]


def pack3(hy: Hydro) -> np.ndarray:
    p = np.zeros(len(P3))
    p[P3.M], p[P3.XG], p[P3.XUDOT], p[P3.YVDOT] = hy.m, hy.x_g, hy.Xudot, hy.Yvdot
    p[P3.XU], p[P3.XUU], p[P3.YV], p[P3.NR] = hy.Xu, hy.Xuu, hy.Yv, hy.Nr
    p[P3.YUV], p[P3.XCP], p[P3.CF] = hy.Yuv, hy.x_cp, hy.crossflow_gain
    p[P3.FIN], p[P3.FIXFIN], p[P3.XFIN] = hy.fin_gain, hy.fixed_fin_gain, hy.x_fin
    p[P3.RHO], p[P3.PROPD], p[P3.KT0], p[P3.KTS] = hy.rho, hy.prop_d, hy.kt0, hy.kt_slope
    p[P3.WAKE], p[P3.TDED] = hy.wake, hy.thrust_deduction
    p[P3.FINMAX], p[P3.FINRATE], p[P3.FINTAU] = hy.fin_max_rad, hy.fin_rate_radps, hy.fin_tau_s
    p[P3.RPMMAX], p[P3.PROPTAU] = hy.rpm_max, hy.prop_tau_s
    return p


@numba.njit(cache=True)
def force3(u: float, v: float, r: float, delta: float, n_rpm: float, p: np.ndarray,
           strip_x: np.ndarray, strip_w: np.ndarray, out: np.ndarray) -> None:
    """(X, Y, N) of the reduced model into ``out`` (closed forms in the module docstring)."""
    m, xg = p[P3.M], p[P3.XG]
    xud, yvd = p[P3.XUDOT], p[P3.YVDOT]
    n = n_rpm / 60.0
    d = p[P3.PROPD]
    thrust = (1.0 - p[P3.TDED]) * p[P3.RHO] * d**4 * (p[P3.KT0] * abs(n) * n
                                                       - p[P3.KTS] * abs(n) * (1.0 - p[P3.WAKE]) * u / d)
    xf = p[P3.XFIN]
    yf = -p[P3.FIN] * abs(u) * (u * delta + v + xf * r) - p[P3.FIXFIN] * abs(u) * (v + xf * r)
    cf = p[P3.CF]
    ycf = 0.0
    ncf = 0.0
    for i in range(strip_x.shape[0]):
        xs = strip_x[i]
        vs = v + xs * r
        fy = cf * strip_w[i] * abs(vs) * vs
        ycf += fy
        ncf += xs * fy
    yuv = p[P3.YUV]
    out[Dof3.SURGE] = thrust + p[P3.XU] * u + p[P3.XUU] * abs(u) * u + m * v * r + m * xg * r * r - yvd * v * r
    out[Dof3.SWAY] = yf + p[P3.YV] * v + yuv * u * v + ycf - (m - xud) * u * r
    out[Dof3.YAW] = xf * yf + p[P3.NR] * r + p[P3.XCP] * yuv * u * v + ncf - m * xg * u * r - (xud - yvd) * u * v


@numba.njit(cache=True)
def accel3(nu: np.ndarray, delta: float, n_rpm: float, p: np.ndarray, minv3: np.ndarray,
           strip_x: np.ndarray, strip_w: np.ndarray, out: np.ndarray) -> None:
    f = np.empty(3)
    force3(nu[Dof3.SURGE], nu[Dof3.SWAY], nu[Dof3.YAW], delta, n_rpm, p, strip_x, strip_w, f)
    for i in range(3):
        out[i] = (minv3[i, Dof3.SURGE] * f[Dof3.SURGE] + minv3[i, Dof3.SWAY] * f[Dof3.SWAY]
                  + minv3[i, Dof3.YAW] * f[Dof3.YAW])


@numba.njit(cache=True)
def rk4_3dof(nu: np.ndarray, delta: float, n_rpm: float, p: np.ndarray, minv3: np.ndarray,
             strip_x: np.ndarray, strip_w: np.ndarray, dt: float) -> None:
    """Advance ``nu = [u, v, r]`` in place by one RK4 step, actuators held over the step."""
    k1 = np.empty(3)
    k2 = np.empty(3)
    k3 = np.empty(3)
    k4 = np.empty(3)
    t = np.empty(3)
    accel3(nu, delta, n_rpm, p, minv3, strip_x, strip_w, k1)
    for i in range(3):
        t[i] = nu[i] + 0.5 * dt * k1[i]
    accel3(t, delta, n_rpm, p, minv3, strip_x, strip_w, k2)
    for i in range(3):
        t[i] = nu[i] + 0.5 * dt * k2[i]
    accel3(t, delta, n_rpm, p, minv3, strip_x, strip_w, k3)
    for i in range(3):
        t[i] = nu[i] + dt * k3[i]
    accel3(t, delta, n_rpm, p, minv3, strip_x, strip_w, k4)
    for i in range(3):
        nu[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@numba.njit(cache=True)
def actuator_step(act: np.ndarray, delta_cmd: float, n_cmd: float, p: np.ndarray, dt: float) -> None:
    """``act = [delta, n_rpm]`` one step towards the (clipped) commands: exact lag, then rate limit."""
    fmax = p[P3.FINMAX]
    target = min(max(delta_cmd, -fmax), fmax)
    step = (target - act[Act.RUDDER]) * (1.0 - math.exp(-dt / p[P3.FINTAU]))
    lim = p[P3.FINRATE] * dt
    act[Act.RUDDER] += min(max(step, -lim), lim)
    rmax = p[P3.RPMMAX]
    target = min(max(n_cmd, -rmax), rmax)
    act[Act.RPM] += (target - act[Act.RPM]) * (1.0 - math.exp(-dt / p[P3.PROPTAU]))


class Model3Dof:
    """The reduced model with its parameters packed once; methods are pure."""

    def __init__(self, hy: Hydro) -> None:
        self.hydro = hy
        self.params = pack3(hy)
        self.m3 = mass_matrix_3dof(hy)
        self.minv3 = np.linalg.inv(self.m3)
        self.strip_x = np.ascontiguousarray(hy.strip_x, dtype=float)
        self.strip_w = np.ascontiguousarray(hy.strip_w, dtype=float)

    def force(self, u: float, v: float, r: float, delta: float, n_rpm: float) -> np.ndarray:
        out = np.empty(3)
        force3(float(u), float(v), float(r), float(delta), float(n_rpm), self.params, self.strip_x,
               self.strip_w, out)
        return out

    def accel(self, nu: np.ndarray, delta: float, n_rpm: float) -> np.ndarray:
        out = np.empty(3)
        accel3(np.ascontiguousarray(nu, dtype=float), float(delta), float(n_rpm), self.params, self.minv3,
               self.strip_x, self.strip_w, out)
        return out

    def step(self, nu: np.ndarray, delta: float, n_rpm: float, dt: float) -> np.ndarray:
        out = np.array(nu, dtype=float)
        rk4_3dof(out, float(delta), float(n_rpm), self.params, self.minv3, self.strip_x, self.strip_w, dt)
        return out
