"""Hydrodynamic coefficients of the vehicle derived once from ``config.vehicle``.

Both the NLDM (``sim/nldm.py``) and the VDNM (``app/nav/vdnm.py``) read these numbers, so the truth
model and the navigation model come from one parameter set (``config/hrc_auv.toml``). Part of the
config layer: it imports only ``app.config`` and numpy.

Derivation, in the manner of Fossen's PythonVehicleSimulator REMUS 100 (``remus100.py``),
cross-checked for scale against Prestero (2001):

- hull as a prolate spheroid, semi-axes a = L/2, b = d/2: volume 4/3 pi a b^2, mass rho V (neutral);
  solid-spheroid inertia Ixx = 2/5 m b^2, Iyy = Izz = 1/5 m (a^2 + b^2) (scaled by the config factors);
- added mass from Lamb's k-factors (Fossen, Handbook eq. 6.x): M_A = diag(m k1, m k2, m k2, 0, k' Iy, k' Iy);
- linear damping from time constants (Fossen): X_u = -(m - X_udot)/T_surge etc., roll from a damping
  ratio at the roll natural frequency;
- axial drag X_uu = -1/2 rho Cd pi b^2; cross-flow drag by strip theory over the spheroid's radius R(x)
  (evaluated in the NLDM by Gauss-Legendre quadrature at ``strip_x``/``strip_w``);
- hull lift Y_uv = Z_uw = -1/2 rho d^2 c_y_beta acting at x_cp (Prestero eq. 4.x);
- fins: lift gain L_f = 1/2 rho (2 S) CL_alpha per pair, at x_fin; fixed stabiliser fins add the
  flow terms (no deflection) with their own area: a flap rudder on a fixed fin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.config import VehicleConfig


@dataclass(frozen=True, slots=True)
class Hydro:
    """Derived rigid-body and hydrodynamic parameters (SI; origin at the centre of buoyancy, FRD)."""

    rho: float
    g: float
    m: float  # kg
    W: float  # weight, N
    B: float  # buoyancy, N
    x_g: float
    z_g: float
    Ixx: float  # about the origin (parallel-axis theorem applied), kg m^2
    Iyy: float
    Izz: float
    Ixz: float
    # added mass (Fossen sign convention: negative numbers, M_A = -diag(...))
    Xudot: float
    Yvdot: float
    Zwdot: float
    Kpdot: float
    Mqdot: float
    Nrdot: float
    # linear damping (negative)
    Xu: float
    Yv: float
    Zw: float
    Kp: float
    Mq: float
    Nr: float
    # quadratic axial drag (negative), kg/m
    Xuu: float
    # strip theory: -1/2 rho Cdc, hull radius at the strips
    crossflow_gain: float
    strip_x: np.ndarray
    strip_w: np.ndarray  # quadrature weight times 2 R(x) (strip width)
    # hull lift
    Yuv: float  # = Zuw, kg/m (negative)
    x_cp: float  # m
    # fins
    fin_gain: float  # L_f = rho S CL_alpha (two movable fins per pair), kg/m
    fixed_fin_gain: float  # the same for the fixed stabilisers: flow terms only, no deflection
    x_fin: float
    fin_max_rad: float
    fin_rate_radps: float
    fin_tau_s: float
    # propeller
    prop_d: float
    kt0: float
    kt_slope: float
    wake: float
    thrust_deduction: float
    rpm_max: float
    prop_tau_s: float

    @property
    def length_m(self) -> float:
        return 2.0 * float(np.max(np.abs(self.strip_x))) if self.strip_x.size else 0.0


def lamb_k_factors(a: float, b: float) -> tuple[float, float, float]:
    """Lamb's added-mass factors of a prolate spheroid (Fossen, Handbook 2nd ed., section 8.4.2)."""
    e = math.sqrt(1.0 - (b / a) ** 2)
    lg = math.log((1.0 + e) / (1.0 - e))
    alpha0 = 2.0 * (1.0 - e**2) / e**3 * (0.5 * lg - e)
    beta0 = 1.0 / e**2 - (1.0 - e**2) / (2.0 * e**3) * lg
    k1 = alpha0 / (2.0 - alpha0)
    k2 = beta0 / (2.0 - beta0)
    kprime = e**4 * (beta0 - alpha0) / ((2.0 - e**2) * (2.0 * e**2 - (2.0 - e**2) * (beta0 - alpha0)))
    return k1, k2, kprime


def derive(vehicle: VehicleConfig, n_strips: int = 10) -> Hydro:
    h, dmp, pr, fin = vehicle.hull, vehicle.damping, vehicle.propeller, vehicle.fins
    rho, g = h.water_density_kgpm3, h.gravity_mps2
    a, b = h.length_m / 2.0, h.diameter_m / 2.0
    volume = 4.0 / 3.0 * math.pi * a * b**2
    B = rho * g * volume
    m = B / g / h.buoyancy_over_weight  # B/W given: W = B / ratio
    W = m * g
    ixx_g = 0.4 * m * b**2 * h.inertia_scale_roll
    iyy_g = 0.2 * m * (a**2 + b**2) * h.inertia_scale_pitch_yaw
    x_g, z_g = h.x_g_m, h.z_g_m
    Ixx = ixx_g + m * z_g**2
    Iyy = iyy_g + m * (x_g**2 + z_g**2)
    Izz = iyy_g + m * x_g**2
    Ixz = -m * x_g * z_g  # product of inertia about the origin (sign per Fossen's I_o)

    k1, k2, kp = lamb_k_factors(a, b)
    Xudot, Yvdot, Zwdot = -m * k1, -m * k2, -m * k2
    Kpdot = 0.0  # Fossen: roll added inertia neglected for a body of revolution
    Mqdot = Nrdot = -kp * iyy_g

    Xu = -(m - Xudot) / dmp.surge_time_constant_s
    Yv = -(m - Yvdot) / dmp.sway_time_constant_s
    Zw = -(m - Zwdot) / dmp.sway_time_constant_s
    Mq = -(Iyy - Mqdot) / dmp.yaw_time_constant_s
    Nr = -(Izz - Nrdot) / dmp.yaw_time_constant_s
    bg = z_g  # metacentric height of a submerged body: CB above CG by z_g
    w_roll = math.sqrt(max(W * bg, 1e-9) / (Ixx - Kpdot))
    Kp = -2.0 * dmp.roll_damping_ratio * w_roll * (Ixx - Kpdot)

    Xuu = -0.5 * rho * dmp.axial_drag_coefficient * math.pi * b**2

    xg, wg = np.polynomial.legendre.leggauss(n_strips)
    strip_x = a * xg
    radius = b * np.sqrt(np.clip(1.0 - xg**2, 0.0, None))
    strip_w = a * wg * 2.0 * radius
    crossflow_gain = -0.5 * rho * dmp.crossflow_drag_coefficient

    Yuv = -0.5 * rho * h.diameter_m**2 * dmp.body_lift_coefficient
    x_cp = dmp.body_lift_centre_over_length * h.length_m

    fin_gain = rho * fin.area_m2 * fin.lift_slope_per_rad  # 1/2 rho (2 S) CL_alpha
    fixed_fin_gain = rho * fin.fixed_area_m2 * fin.lift_slope_per_rad
    return Hydro(
        rho=rho, g=g, m=m, W=W, B=B, x_g=x_g, z_g=z_g, Ixx=Ixx, Iyy=Iyy, Izz=Izz, Ixz=Ixz,
        Xudot=Xudot, Yvdot=Yvdot, Zwdot=Zwdot, Kpdot=Kpdot, Mqdot=Mqdot, Nrdot=Nrdot,
        Xu=Xu, Yv=Yv, Zw=Zw, Kp=Kp, Mq=Mq, Nr=Nr, Xuu=Xuu,
        crossflow_gain=crossflow_gain, strip_x=strip_x, strip_w=strip_w,
        Yuv=Yuv, x_cp=x_cp,
        fin_gain=fin_gain, fixed_fin_gain=fixed_fin_gain, x_fin=fin.x_over_length * h.length_m,
        fin_max_rad=fin.max_deflection_rad,
        fin_rate_radps=fin.max_rate_radps, fin_tau_s=fin.time_constant_s,
        prop_d=pr.diameter_m, kt0=pr.kt0, kt_slope=pr.kt_slope, wake=pr.wake_fraction,
        thrust_deduction=pr.thrust_deduction, rpm_max=pr.rpm_max, prop_tau_s=pr.time_constant_s,
    )


def mass_matrix(hy: Hydro) -> np.ndarray:
    """M = M_RB + M_A about the origin (Fossen eq. 3.44 and 6.x), 6x6."""
    m, xg, zg = hy.m, hy.x_g, hy.z_g
    M_rb = np.array([
        [m, 0, 0, 0, m * zg, 0],
        [0, m, 0, -m * zg, 0, m * xg],
        [0, 0, m, 0, -m * xg, 0],
        [0, -m * zg, 0, hy.Ixx, 0, hy.Ixz],
        [m * zg, 0, -m * xg, 0, hy.Iyy, 0],
        [0, m * xg, 0, hy.Ixz, 0, hy.Izz],
    ], dtype=float)
    M_a = -np.diag([hy.Xudot, hy.Yvdot, hy.Zwdot, hy.Kpdot, hy.Mqdot, hy.Nrdot])
    return M_rb + M_a


def propeller_thrust_n(hy: Hydro, n_rpm: float, u_r_mps: float) -> float:
    """Net propeller surge force: (1 - t) rho D^4 (KT0 |n| n - k_J |n| Va / D), n in rev/s (PythonVehicleSimulator)."""
    n = n_rpm / 60.0
    va = (1.0 - hy.wake) * u_r_mps
    d = hy.prop_d
    kt_n2 = hy.kt0 * abs(n) * n - hy.kt_slope * abs(n) * va / d
    return (1.0 - hy.thrust_deduction) * hy.rho * d**4 * kt_n2


def steady_surge_speed_mps(hy: Hydro, n_rpm: float) -> float:
    """Still-water straight-line speed at shaft speed ``n_rpm``: thrust equals drag (closed form)."""
    n = n_rpm / 60.0
    d = hy.prop_d
    c_t = (1.0 - hy.thrust_deduction) * hy.rho * d**4
    # c_t (kt0 n^2 - kt_slope n (1-w) u / d) + Xu u + Xuu u^2 = 0  ->  Xuu u^2 + b u + c = 0
    bcoef = -c_t * hy.kt_slope * abs(n) * (1.0 - hy.wake) / d + hy.Xu
    ccoef = c_t * hy.kt0 * abs(n) * n
    acoef = hy.Xuu
    disc = bcoef**2 - 4.0 * acoef * ccoef
    return (-bcoef - math.sqrt(disc)) / (2.0 * acoef)
