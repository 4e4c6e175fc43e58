"""The VDNM: the 9-state linear navigation model of the paper, built from the vehicle file, discretised, cached.

State ``x = [u, v, r, x, y, psi, xh1, xh2, V_c]`` (``NavState``), input ``[n_rpm, delta_rad]``:

    x_dot = A(psi0, beta_c) x + B [n, delta]^T + c(psi0) + w,    E[w w^T] = Q_c delta(t - s)

- Surge, decoupled (``m_u = m - X_udot``; ``f_u`` the NLDM's surge force at ``v = r = 0``)::

      u_dot = (f_u(u0, n0) + df_u/du (u - u0) + df_u/dn (n - n0)) / m_u = c_u + a_u (u - u0) + b_n (n - n0)
      df_u/du = X_u + 2 X_uu |u0| - (1-t) rho D^3 k_J (1-w) |n0|
      df_u/dn = (1-t) rho D^4 (2 KT0 |n0| - k_J sgn(n0) (1-w) u0 / D) / 60        (n in rpm)

  ``c_u`` is the residual surge acceleration at the operating point; it is zero when ``u0`` is the
  NLDM's steady speed at ``n0`` and otherwise keeps the linear model's equilibrium on the NLDM's.
- Sway-yaw, ``M_s [v_dot, r_dot]^T + N(u0) [v, r]^T = b_delta delta``, the Jacobians of the reduced NLDM
  (``app/nav/model3dof.py``: roll and pitch held, so ``M_s`` has no ``z_g`` coupling) at ``v = r = 0``,
  where the cross-flow terms ``|v + x r| (v + x r)`` have zero slope. With ``L = L_f + L_fix``,
  ``U = |u0|``::

      M_s = [[m - Y_vdot, m x_g], [m x_g, I_z - N_rdot]]
      -N  = [[Y_v + Y_uv u0 - L U,                          -L U x_f - (m - X_udot) u0],
             [x_cp Y_uv u0 - L U x_f - (X_udot - Y_vdot) u0,  N_r - L U x_f^2 - m x_g u0]]
      b_delta = -L_f U u0 [1, x_f]

  (linear damping, hull lift, fin lift of the movable and the fixed fins, rigid-body Coriolis
  ``(m - X_udot) u r`` of the sway equation with its added-mass part, and the Munk moment.)
- Kinematics, first order about ``psi0`` (the paper)::

      x_dot = u cos psi0 - v sin psi0 - u0 sin psi0 (psi - psi0) + V_c cos beta_c
      y_dot = u sin psi0 + v cos psi0 + u0 cos psi0 (psi - psi0) + V_c sin beta_c,    psi_dot = r

- Waves ``xh1_dot = xh2``, ``xh2_dot = -omega0^2 xh1 - 2 lambda omega0 xh2 + K_w w`` with ``omega0``,
  ``lambda`` from ``environment.waves`` and ``K_w = 2 sigma sqrt(lambda omega0)`` for the heading std
  ``sigma`` of the sea state (``sim/environment.py`` uses the same closed form); current
  ``V_c_dot = -mu V_c + w_c``.

Discretisation at ``dT`` by zero-order hold with the augmented matrix exponential
``expm([[A, B, c], [0, 0, 0]] dT) = [[Phi, Gamma, c_d], [0, I, 0]]``, and the process noise by Van Loan's
method (``Q_d = int_0^dT e^{A s} Q_c e^{A^T s} ds``). The MA-INS's measurement matrix comes with it:
``u_ins = u + V_c cos(beta_c - psi0)``, ``v_ins = v + V_c sin(beta_c - psi0)``, ``r_gyro = r``,
``x_ins = x``, ``y_ins = y``, ``psi_ahrs = psi + xh2``.

Operating point: ``psi0`` lies on a grid of ``nav.psi0_quantum_deg`` (a rebuild at ``psi_hat`` takes the
nearest grid heading: a linearisation point a fraction of a degree from the estimate is as valid as the
estimate itself), so the discrete models are cached by grid index; the ``+-90 deg`` turns of a survey come
back to the same headings, and a rebuild is then a dictionary lookup (a miss costs about 0.1 ms: the
matrix exponentials are compiled here, see ``expm``).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from enum import IntEnum

import numba
import numpy as np

from app.config import Config
from app.nav.kfcore import OFFSET_COL, Mdl
from app.vehicle_model import Hydro, derive
from drivers.vocab.messages import NAV_STATE_DIM, NavState

S = NavState
N_X = NAV_STATE_DIM


class Ctl(IntEnum):
    """Index of the VDNM's input ``u = [n_rpm, delta_rad]``."""

    N_RPM = 0
    DELTA = 1


N_U = len(Ctl)
WAVE_GAIN_FLOOR = 1e-5  # keeps Q_d positive definite in calm water (sea state 0), rad-level negligible


class Meas(IntEnum):
    """Rows of the MA-INS measurement vector (the paper's z)."""

    U_INS = 0
    V_INS = 1
    R_GYRO = 2
    X_INS = 3
    Y_INS = 4
    PSI_AHRS = 5


N_Z = len(Meas)

H_NNZ = 2  # non-zeros per row of H at most (the compiled update's layout, ``hidx[:, -1]`` holds the count)


@dataclass(frozen=True, slots=True)
class HorizontalLinearisation:
    """Closed-form Jacobians of the reduced NLDM at ``(u0, n0)``, ``v = r = delta = 0``."""

    u0_mps: float
    n0_rpm: float
    m_u: float  # m - X_udot
    surge_force_n: float  # f_u(u0, n0): residual force at the operating point
    dfu_du: float
    dfu_dn: float  # per rpm
    M_s: np.ndarray  # 2x2
    N: np.ndarray  # 2x2, M_s [v_dot, r_dot] + N [v, r] = b_delta delta
    b_delta: np.ndarray  # 2

    @property
    def a_u(self) -> float:
        return self.dfu_du / self.m_u

    @property
    def b_n(self) -> float:
        return self.dfu_dn / self.m_u

    @property
    def c_u(self) -> float:
        return self.surge_force_n / self.m_u

    @property
    def sway_yaw_A(self) -> np.ndarray:
        return -np.linalg.solve(self.M_s, self.N)

    @property
    def sway_yaw_B(self) -> np.ndarray:
        return np.linalg.solve(self.M_s, self.b_delta)


def linearise_horizontal(hy: Hydro, u0_mps: float, n0_rpm: float) -> HorizontalLinearisation:
    """The analytic surge and sway-yaw linearisation (formulas in the module docstring)."""
    u0 = float(u0_mps)
    n = n0_rpm / 60.0
    d = hy.prop_d
    ct = (1.0 - hy.thrust_deduction) * hy.rho * d**4
    va = (1.0 - hy.wake) * u0
    thrust = ct * (hy.kt0 * abs(n) * n - hy.kt_slope * abs(n) * va / d)
    f_u = thrust + hy.Xu * u0 + hy.Xuu * abs(u0) * u0
    dfu_du = hy.Xu + 2.0 * hy.Xuu * abs(u0) - ct * hy.kt_slope * abs(n) * (1.0 - hy.wake) / d
    dfu_dn = ct * (2.0 * hy.kt0 * abs(n) - hy.kt_slope * math.copysign(1.0, n) * va / d) / 60.0

    m, xg, xf = hy.m, hy.x_g, hy.x_fin
    U = abs(u0)
    L = hy.fin_gain + hy.fixed_fin_gain
    J = np.array([
        [hy.Yv + hy.Yuv * u0 - L * U, -L * U * xf - (m - hy.Xudot) * u0],
        [hy.x_cp * hy.Yuv * u0 - L * U * xf - (hy.Xudot - hy.Yvdot) * u0, hy.Nr - L * U * xf * xf - m * xg * u0],
    ])
    M_s = np.array([[m - hy.Yvdot, m * xg], [m * xg, hy.Izz - hy.Nrdot]])
    b = -hy.fin_gain * U * u0 * np.array([1.0, xf])
    return HorizontalLinearisation(u0_mps=u0, n0_rpm=float(n0_rpm), m_u=m - hy.Xudot, surge_force_n=f_u,
                                   dfu_du=dfu_du, dfu_dn=dfu_dn, M_s=M_s, N=-J, b_delta=b)


@dataclass(frozen=True, slots=True)
class ContinuousVdnm:
    A: np.ndarray  # 9x9
    B: np.ndarray  # 9x2, input [n_rpm, delta_rad]
    c: np.ndarray  # 9
    Qc: np.ndarray  # 9x9 white-noise intensity (E = I)
    psi0_rad: float
    beta_c_rad: float


@dataclass(frozen=True, slots=True)
class DiscreteVdnm:
    phi: np.ndarray
    gamma: np.ndarray
    cd: np.ndarray
    qd: np.ndarray
    H: np.ndarray  # 6x9
    psi0_rad: float
    beta_c_rad: float
    M: np.ndarray  # (5, 9, 9): Phi, Phi^T, Q_d, Gamma (columns 0-1), c_d (column 0): kfcore.predict's layout
    hidx: np.ndarray  # (6, 3) int: the state indices of each H row's non-zeros, their count last
    hv: np.ndarray  # (6, 2): the non-zero values

    def predict(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.phi @ x + self.gamma @ u + self.cd


def measurement_matrix(psi0_rad: float, beta_c_rad: float) -> np.ndarray:
    H = np.zeros((N_Z, N_X))
    a = beta_c_rad - psi0_rad
    H[Meas.U_INS, S.U], H[Meas.U_INS, S.VC] = 1.0, math.cos(a)
    H[Meas.V_INS, S.V], H[Meas.V_INS, S.VC] = 1.0, math.sin(a)
    H[Meas.R_GYRO, S.R] = 1.0
    H[Meas.X_INS, S.X] = 1.0
    H[Meas.Y_INS, S.Y] = 1.0
    H[Meas.PSI_AHRS, S.PSI], H[Meas.PSI_AHRS, S.XH2] = 1.0, 1.0
    return H


@numba.njit(cache=True)
def expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a degree-14 Taylor core (Horner form).

    After scaling ``||M / 2^s||_inf <= 1/2`` the truncation error is below ``0.5^15 / 15! ~ 2e-17``. The
    matrices here are small (12 x 12 and 18 x 18) and well scaled (``||A dT|| < 0.4``); compiled, this
    takes tens of microseconds and, unlike scipy's BLAS-backed ``expm``, no thread pool: on a loaded
    2-core machine OpenBLAS's threads made scipy's take 8 ms per call, and the operating-point rebuild
    happens every 6 deg of heading.
    """
    n = M.shape[0]
    norm = 0.0
    for i in range(n):
        r = 0.0
        for j in range(n):
            r += abs(M[i, j])
        norm = max(norm, r)
    s = 0
    while norm > 0.5:
        norm *= 0.5
        s += 1
    A = M * (0.5**s)
    E = np.eye(n)
    T = np.empty((n, n))
    for k in range(14, 0, -1):
        _matmul(A, E, T)
        for i in range(n):
            for j in range(n):
                E[i, j] = T[i, j] / k
            E[i, i] += 1.0
    for _ in range(s):
        _matmul(E, E, T)
        E[:, :] = T
    return E


@numba.njit(cache=True)
def _matmul(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """``out = a @ b`` in plain loops (numba's ``@`` would call BLAS and its thread pool)."""
    n, m = a.shape[0], b.shape[1]
    for i in range(n):
        for j in range(m):
            out[i, j] = 0.0
        for k in range(a.shape[1]):
            x = a[i, k]
            if x != 0.0:
                for j in range(m):
                    out[i, j] += x * b[k, j]


def discretise(A: np.ndarray, B: np.ndarray, c: np.ndarray, Qc: np.ndarray, dt_s: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Zero-order hold of ``x_dot = A x + B u + c + w`` and Van Loan's ``Q_d``: (Phi, Gamma, c_d, Q_d)."""
    n, m = B.shape
    aug = np.zeros((n + m + 1, n + m + 1))
    aug[:n, :n] = A
    aug[:n, n:n + m] = B
    aug[:n, n + m] = c
    e = expm(aug * dt_s)
    phi, gam, cd = e[:n, :n], e[:n, n:n + m], e[:n, n + m]
    vl = np.zeros((2 * n, 2 * n))
    vl[:n, :n] = -A
    vl[:n, n:] = Qc
    vl[n:, n:] = A.T
    f = expm(vl * dt_s)
    phi_vl = f[n:, n:].T
    qd = phi_vl @ f[:n, n:]
    return phi, gam, cd, 0.5 * (qd + qd.T)


def pack_model(phi: np.ndarray, gam: np.ndarray, cd: np.ndarray, qd: np.ndarray, H: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The compiled filter's layout: ``M`` (``kfcore.predict``), ``hidx`` and ``hv`` (``update_scalar_joseph``)."""
    M = np.zeros((len(Mdl), N_X, N_X))
    M[Mdl.PHI], M[Mdl.PHI_T], M[Mdl.Q] = phi, phi.T, qd
    M[Mdl.GAMMA, :, :N_U] = gam
    M[Mdl.C, :, OFFSET_COL] = cd
    hidx = np.zeros((N_Z, H_NNZ + 1), dtype=np.int64)
    hv = np.zeros((N_Z, H_NNZ))
    for row in range(N_Z):
        nz = np.flatnonzero(H[row])
        if nz.size > H_NNZ:
            raise ValueError(f"measurement row {Meas(row).name} has {nz.size} non-zeros; the filter takes {H_NNZ}")
        hidx[row, :nz.size] = nz
        hidx[row, H_NNZ] = nz.size
        hv[row, :nz.size] = H[row, nz]
    return M, hidx, hv


class Vdnm:
    """The VDNM of one mission (one current direction): continuous model, discretisation, cached rebuilds."""

    def __init__(self, cfg: Config, beta_c_rad: float, *, hydro: Hydro | None = None) -> None:
        nav = cfg.nav
        self.cfg = cfg
        self.hydro = hydro or derive(cfg.vehicle)
        self.beta_c_rad = float(beta_c_rad)
        self.dt_s = nav.dt_s
        self.lin = linearise_horizontal(self.hydro, nav.u0_mps, nav.n0_rpm)
        waves = cfg.environment.waves
        self.omega0_radps = waves.omega0_radps
        self.wave_lambda = waves.damping_lambda
        sigma_h = waves.heading_std_by_sea_state_rad[waves.sea_state]
        self.wave_gain = max(2.0 * sigma_h * math.sqrt(waves.damping_lambda * waves.omega0_radps),
                             WAVE_GAIN_FLOOR)
        self.mu_per_s = nav.current_mu_per_s
        nz = nav.noise
        self.Qc = np.diag([nz.q_u_mps2_rthz**2, nz.q_v_mps2_rthz**2, nz.q_r_radps2_rthz**2,
                           nz.q_pos_mps_rthz**2, nz.q_pos_mps_rthz**2, nz.q_psi_radps_rthz**2,
                           0.0, self.wave_gain**2, nz.q_vc_mps_rthz**2])
        self.n_grid = max(1, round(360.0 / nav.psi0_quantum_deg))
        self.quantum_rad = 2.0 * math.pi / self.n_grid
        self.cache_size = nav.model_cache_size
        self._cache: OrderedDict[int, DiscreteVdnm] = OrderedDict()
        self.builds = 0
        self.lookups = 0

    # ---- continuous model -------------------------------------------------------------------------

    def continuous(self, psi0_rad: float) -> ContinuousVdnm:
        lin = self.lin
        u0, n0 = lin.u0_mps, lin.n0_rpm
        A = np.zeros((N_X, N_X))
        B = np.zeros((N_X, N_U))
        c = np.zeros(N_X)
        A[S.U, S.U] = lin.a_u
        B[S.U, 0] = lin.b_n
        c[S.U] = lin.c_u - lin.a_u * u0 - lin.b_n * n0
        A[np.ix_((S.V, S.R), (S.V, S.R))] = lin.sway_yaw_A
        B[[S.V, S.R], 1] = lin.sway_yaw_B
        cp, sp = math.cos(psi0_rad), math.sin(psi0_rad)
        cb, sb = math.cos(self.beta_c_rad), math.sin(self.beta_c_rad)
        A[S.X, S.U], A[S.X, S.V], A[S.X, S.PSI], A[S.X, S.VC] = cp, -sp, -u0 * sp, cb
        A[S.Y, S.U], A[S.Y, S.V], A[S.Y, S.PSI], A[S.Y, S.VC] = sp, cp, u0 * cp, sb
        c[S.X] = u0 * sp * psi0_rad
        c[S.Y] = -u0 * cp * psi0_rad
        A[S.PSI, S.R] = 1.0
        A[S.XH1, S.XH2] = 1.0
        A[S.XH2, S.XH1] = -self.omega0_radps**2
        A[S.XH2, S.XH2] = -2.0 * self.wave_lambda * self.omega0_radps
        A[S.VC, S.VC] = -self.mu_per_s
        return ContinuousVdnm(A=A, B=B, c=c, Qc=self.Qc.copy(), psi0_rad=float(psi0_rad),
                              beta_c_rad=self.beta_c_rad)

    def build(self, psi0_rad: float) -> DiscreteVdnm:
        """Discretise at exactly ``psi0_rad`` (no cache)."""
        cm = self.continuous(psi0_rad)
        phi, gam, cd, qd = discretise(cm.A, cm.B, cm.c, cm.Qc, self.dt_s)
        H = measurement_matrix(psi0_rad, self.beta_c_rad)
        M, hidx, hv = pack_model(phi, gam, cd, qd, H)
        self.builds += 1
        return DiscreteVdnm(phi=phi, gamma=gam, cd=cd, qd=qd, H=H, psi0_rad=float(psi0_rad),
                            beta_c_rad=self.beta_c_rad, M=M, hidx=hidx, hv=hv)

    # ---- operating point ---------------------------------------------------------------------------

    def grid_index(self, psi_rad: float) -> int:
        return round(psi_rad / self.quantum_rad) % self.n_grid

    def grid_heading(self, index: int) -> float:
        a = index * self.quantum_rad
        return a - 2.0 * math.pi if a >= math.pi else a

    def at(self, psi_rad: float) -> DiscreteVdnm:
        """The discrete model at the grid heading nearest ``psi_rad`` (cached)."""
        key = self.grid_index(psi_rad)
        self.lookups += 1
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        model = self.build(self.grid_heading(key))
        self._cache[key] = model
        if len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)
        return model
