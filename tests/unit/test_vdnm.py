"""VDNM (app/nav/vdnm.py): the analytic linearisation against finite differences of sim/nldm.py, the
zero-order-hold discretisation against a fine integration, Van Loan's Q_d, the operating-point cache.

The finite-difference reference uses the same 3-DOF reduction as the VDNM (documented in
app/nav/model3dof.py): the NLDM's surge, sway and yaw rows of ``M nu_dot = f(nu)`` with
``w = p = q = 0``, ``phi = theta = 0``, and ``M`` restricted to (u, v, r) (roll held: no ``z_g`` coupling).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.config import Config, replace
from app.nav.vdnm import Meas, Vdnm, discretise, linearise_horizontal
from drivers.vocab.messages import NavState as S
from sim.nldm import Nldm, X

pytestmark = pytest.mark.portable  # numbers against references and each other (make test-portable)

REDUCED = [0, 1, 5]


def reduced_rhs(plant: Nldm, u: float, v: float, r: float, delta: float, n_rpm: float) -> np.ndarray:
    """[u_dot, v_dot, r_dot] of the NLDM's horizontal-plane rows (the reduction of the module docstring)."""
    M3 = np.linalg.inv(plant.minv)[np.ix_(REDUCED, REDUCED)]
    f = plant.force(np.array([u, v, 0.0, 0.0, 0.0, r]), np.array([delta, 0.0, n_rpm]))
    return np.linalg.solve(M3, f[REDUCED])


def nldm_vdnm_rhs(plant: Nldm, xs: np.ndarray, n_rpm: float, delta: float, beta: float) -> np.ndarray:
    """The NLDM's horizontal plane as a function of the VDNM state (waves left out), for differencing."""
    u, v, r, psi, vc = xs[S.U], xs[S.V], xs[S.R], xs[S.PSI], xs[S.VC]
    out = np.zeros(9)
    out[[S.U, S.V, S.R]] = reduced_rhs(plant, u, v, r, delta, n_rpm)
    x = plant.initial_state(heading_rad=psi, u_mps=u)
    x[X.VR], x[X.R], x[X.DELTA_R], x[X.RPM] = v, r, delta, n_rpm
    kin = plant.xdot(x, np.array([delta, 0.0, n_rpm]), vc_ned=vc * np.array([math.cos(beta), math.sin(beta), 0.0]))
    out[S.X], out[S.Y], out[S.PSI] = kin[X.N], kin[X.E], kin[X.PSI]
    return out


def fd_jacobian(fun, x0: np.ndarray, steps: np.ndarray) -> np.ndarray:
    cols = []
    for j, h in enumerate(steps):
        xp, xm = x0.copy(), x0.copy()
        xp[j] += h
        xm[j] -= h
        cols.append((fun(xp) - fun(xm)) / (2.0 * h))
    return np.column_stack(cols)


def assert_rel(a: np.ndarray, b: np.ndarray, rel: float, what: str) -> None:
    """Entry-wise ``|a - b| <= rel * max(|b_ij|, scale)``, scale = the largest entry of the row of ``b``."""
    scale = np.maximum(np.abs(b), 1e-3 * np.max(np.abs(b), axis=1, keepdims=True) + 1e-300)
    err = np.max(np.abs(a - b) / scale)
    assert err <= rel, f"{what}: relative error {err:.2e} > {rel:.0e}\nanalytic\n{a}\nfinite difference\n{b}"


OPERATING_POINTS = [(1.9, 500.0, 0.0), (1.9, 500.0, 1.1), (1.2, 330.0, -2.4), (2.8, 718.0, 3.0), (0.6, 500.0, 0.4)]


@pytest.mark.parametrize(("u0", "n0", "psi0"), OPERATING_POINTS)
def test_analytic_A_B_equal_finite_difference_of_the_nldm(cfg: Config, plant: Nldm, u0: float, n0: float,
                                                          psi0: float) -> None:
    # GIVEN the VDNM at an operating point (u0 need not be the steady speed at n0)
    c = replace(cfg, {"nav": {"u0_mps": u0, "n0_rpm": n0}})
    beta = math.radians(100.0)
    vd = Vdnm(c, beta, hydro=plant.hydro)
    cm = vd.continuous(psi0)
    # WHEN the NLDM's horizontal plane is differenced about the same point
    x0 = np.zeros(9)
    x0[S.U], x0[S.PSI], x0[S.VC] = u0, psi0, 0.2
    rows = [S.U, S.V, S.R, S.X, S.Y, S.PSI]
    cols = [S.U, S.V, S.R, S.PSI, S.VC]
    h = np.array([1e-7, 1e-7, 1e-7, 1e-7, 1e-7])

    def fx(xv: np.ndarray) -> np.ndarray:
        xs = x0.copy()
        xs[cols] = xv
        return nldm_vdnm_rhs(plant, xs, n0, 0.0, beta)[rows]

    def fu(uv: np.ndarray) -> np.ndarray:
        return nldm_vdnm_rhs(plant, x0, uv[0], uv[1], beta)[rows]

    A_fd = fd_jacobian(fx, x0[cols], h)
    B_fd = fd_jacobian(fu, np.array([n0, 0.0]), np.array([1e-4, 1e-7]))
    # THEN the analytic Jacobians agree to 1e-5 relative
    assert_rel(cm.A[np.ix_(rows, cols)], A_fd, 1e-5, f"A at u0={u0}, n0={n0}, psi0={psi0}")
    assert_rel(cm.B[rows], B_fd, 1e-5, f"B at u0={u0}, n0={n0}, psi0={psi0}")
    # and the affine model reproduces the NLDM's rates at the operating point itself
    u_op = np.array([n0, 0.0])
    lin_rate = cm.A @ x0 + cm.B @ u_op + cm.c
    np.testing.assert_allclose(lin_rate[rows], nldm_vdnm_rhs(plant, x0, n0, 0.0, beta)[rows], rtol=1e-9, atol=1e-9)


def test_structure_of_A(cfg: Config) -> None:
    vd = Vdnm(cfg, math.radians(30.0))
    cm = vd.continuous(0.5)
    # surge decoupled; waves and current as in docs/mathematics.md (The VDNM)
    assert np.count_nonzero(cm.A[S.U]) == 1
    assert cm.A[S.XH1, S.XH2] == 1.0
    assert cm.A[S.XH2, S.XH1] == pytest.approx(-cfg.environment.waves.omega0_radps**2)
    assert cm.A[S.VC, S.VC] == pytest.approx(-cfg.nav.current_mu_per_s)
    assert cm.A[S.X, S.VC] == pytest.approx(math.cos(math.radians(30.0)))
    # the paper: the heading of the operating point does not move the eigenvalues
    e0 = np.sort_complex(np.linalg.eigvals(vd.continuous(0.0).A))
    e1 = np.sort_complex(np.linalg.eigvals(vd.continuous(2.2).A))
    np.testing.assert_allclose(e0, e1, atol=1e-12)
    # the sway-yaw modes are stable at cruise
    lin = linearise_horizontal(vd.hydro, 1.9, 500.0)
    assert np.all(np.linalg.eigvals(lin.sway_yaw_A).real < 0.0)
    assert lin.a_u < 0.0 < lin.b_n


def test_zoh_matches_fine_integration(cfg: Config) -> None:
    # GIVEN the continuous model and an input held over one step
    vd = Vdnm(cfg, math.radians(100.0))
    cm = vd.continuous(0.8)
    d = vd.build(0.8)
    x0 = np.array([1.85, 0.03, 0.01, 10.0, -4.0, 0.83, 0.001, -0.002, 0.18])
    u = np.array([520.0, 0.1])
    # WHEN integrated by forward Euler in 20 000 sub-steps
    n = 20000
    h = cfg.nav.dt_s / n
    x = x0.copy()
    for _ in range(n):
        x = x + h * (cm.A @ x + cm.B @ u + cm.c)
    # THEN the zero-order-hold step agrees (Euler's own error is O(h))
    np.testing.assert_allclose(d.predict(x0, u), x, rtol=2e-6, atol=2e-7)


def test_van_loan_qd_is_positive_definite_and_matches_quadrature(cfg: Config) -> None:
    vd = Vdnm(cfg, math.radians(100.0))
    cm = vd.continuous(-1.0)
    phi, _, _, qd = discretise(cm.A, cm.B, cm.c, cm.Qc, cfg.nav.dt_s)
    assert np.allclose(qd, qd.T, atol=0.0)
    assert np.min(np.linalg.eigvalsh(qd)) > 0.0
    # Q_d = int_0^dT e^{As} Q_c e^{A^T s} ds, by Simpson's rule on 201 points
    from scipy.linalg import expm

    s = np.linspace(0.0, cfg.nav.dt_s, 201)
    vals = np.array([expm(cm.A * si) @ cm.Qc @ expm(cm.A * si).T for si in s])
    w = np.ones(201)
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0
    quad = np.tensordot(w, vals, axes=1) * (s[1] - s[0]) / 3.0
    np.testing.assert_allclose(qd, quad, rtol=1e-8, atol=1e-20)
    np.testing.assert_allclose(phi, expm(cm.A * cfg.nav.dt_s), rtol=1e-12, atol=1e-15)


def test_compiled_expm_equals_scipy() -> None:
    from scipy.linalg import expm as scipy_expm

    from app.nav.vdnm import expm

    rng = np.random.default_rng(0)
    for scale in (1e-3, 0.3, 2.0, 40.0):
        m = rng.standard_normal((12, 12)) * scale / 12
        np.testing.assert_allclose(expm(m), scipy_expm(m), rtol=1e-12, atol=1e-14 * np.abs(scipy_expm(m)).max())


def test_calm_sea_still_gives_positive_definite_qd(cfg: Config) -> None:
    calm = replace(cfg, {"environment": {"waves": {"sea_state": 0}}})
    d = Vdnm(calm, 0.0).build(0.0)
    assert np.min(np.linalg.eigvalsh(d.qd)) > 0.0


def test_measurement_matrix(cfg: Config) -> None:
    beta, psi0 = math.radians(100.0), math.radians(40.0)
    H = Vdnm(cfg, beta).build(psi0).H
    assert H[Meas.U_INS, S.U] == 1.0 and H[Meas.U_INS, S.VC] == pytest.approx(math.cos(beta - psi0))
    assert H[Meas.V_INS, S.V] == 1.0 and H[Meas.V_INS, S.VC] == pytest.approx(math.sin(beta - psi0))
    assert H[Meas.PSI_AHRS, S.PSI] == 1.0 and H[Meas.PSI_AHRS, S.XH2] == 1.0
    assert np.count_nonzero(H) == 9


def test_operating_point_cache(cfg: Config) -> None:
    vd = Vdnm(cfg, 0.3)
    a = vd.at(math.radians(45.01))
    b = vd.at(math.radians(45.02))  # same 0.05 deg grid cell
    assert a is b
    assert vd.builds == 1
    assert abs(a.psi0_rad - math.radians(45.0)) <= vd.quantum_rad / 2 + 1e-12
    c = vd.at(math.radians(45.0) + 2.0 * math.pi)  # a heading a turn later is the same operating point
    assert c is a
    d = vd.at(math.radians(-179.99))
    assert -math.pi <= d.psi0_rad < math.pi
    assert vd.builds == 2
    # the packed copy describes the same matrices
    np.testing.assert_array_equal(a.M[0], a.phi)
    np.testing.assert_array_equal(a.M[1], a.phi.T)
    np.testing.assert_array_equal(a.M[3, :, :2], a.gamma)
    for row in range(6):
        nnz = a.hidx[row, -1]
        rebuilt = np.zeros(9)
        rebuilt[a.hidx[row, :nnz]] = a.hv[row, :nnz]
        np.testing.assert_array_equal(rebuilt, a.H[row])
