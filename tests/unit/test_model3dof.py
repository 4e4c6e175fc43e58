"""The 3-DOF horizontal model of app/nav (used by the baseline) against sim/nldm.py on the horizontal plane."""

from __future__ import annotations

import numpy as np
import pytest

from app.config import Config
from app.nav.model3dof import Model3Dof, actuator_step, mass_matrix_3dof
from sim.nldm import Nldm, X

pytestmark = pytest.mark.portable  # numbers against references and each other (make test-portable)


def test_force_equals_nldm_rows_on_the_horizontal_plane(plant: Nldm) -> None:
    # GIVEN random horizontal-plane states (w = p = q = 0, level), including reversed and stopped flow
    rng = np.random.default_rng(3)
    m3 = Model3Dof(plant.hydro)
    for _ in range(200):
        u, v, r = rng.uniform(-0.5, 3.0), rng.uniform(-0.6, 0.6), rng.uniform(-0.15, 0.15)
        delta, n = rng.uniform(-0.52, 0.52), rng.uniform(-100.0, 900.0)
        # WHEN both models evaluate the generalized force
        ours = m3.force(u, v, r, delta, n)
        ref = plant.force(np.array([u, v, 0.0, 0.0, 0.0, r]), np.array([delta, 0.0, n]))[[0, 1, 5]]
        # THEN they agree to rounding
        np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-9)


def test_mass_matrix_is_the_reduced_6dof_one(plant: Nldm) -> None:
    M = np.linalg.inv(plant.minv)
    np.testing.assert_allclose(mass_matrix_3dof(plant.hydro), M[np.ix_([0, 1, 5], [0, 1, 5])], rtol=1e-10)


def test_steady_turn_close_to_the_nldm(plant: Nldm) -> None:
    # the reduction drops the roll transient only: a steady turn matches the NLDM's to a few percent
    m3 = Model3Dof(plant.hydro)
    nu = np.array([1.9, 0.0, 0.0])
    x = plant.initial_state(u_mps=1.9, rpm=500.0)
    cmd = np.array([0.1, 0.0, 500.0])
    z = np.zeros(3)
    x[X.DELTA_R] = 0.1
    for _ in range(6000):
        nu = m3.step(nu, 0.1, 500.0, 0.01)
        x = plant.step(x, cmd, z, z, 0.01)
    assert abs(nu[2] - x[X.R]) <= 0.03 * abs(x[X.R])
    assert abs(nu[0] - x[X.UR]) <= 0.01 * x[X.UR]


def test_actuator_model_lags_and_limits(cfg: Config, plant: Nldm) -> None:
    p = Model3Dof(plant.hydro).params
    act = np.array([0.0, 0.0])
    for _ in range(100):  # 1 s
        actuator_step(act, 2.0, 2000.0, p, 0.01)
    fin = cfg.vehicle.fins
    # rate-limited servo: 30 deg/s for 1 s reaches the 30 deg stop, not the 2 rad command
    assert act[0] <= fin.max_deflection_rad + 1e-12
    assert act[0] >= 0.95 * fin.max_deflection_rad
    # shaft: first order with a 1 s time constant towards the clipped command (rpm_max)
    rmax = cfg.vehicle.propeller.rpm_max
    np.testing.assert_allclose(act[1], rmax * (1.0 - np.exp(-1.0)), rtol=1e-9)
