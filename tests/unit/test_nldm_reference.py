"""The compiled NLDM kernel equals the independent matrix-form implementation (Fossen's m2c style)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.nldm import Nldm
from sim.nldm_reference import MatrixNldm

pytestmark = pytest.mark.portable  # numbers against references and each other (make test-portable)

vel = st.floats(-2.5, 2.5)
rate = st.floats(-0.5, 0.5)
ang = st.floats(-0.5, 0.5)


@settings(max_examples=200, deadline=None)
@given(u=vel, v=st.floats(-0.5, 0.5), w=st.floats(-0.5, 0.5), p=rate, q=rate, r=rate,
       dr=ang, ds=ang, n=st.floats(-900, 900), phi=ang, theta=ang)
def test_kernel_force_equals_matrix_form(plant: Nldm, u: float, v: float, w: float, p: float, q: float, r: float,
                                         dr: float, ds: float, n: float, phi: float, theta: float) -> None:
    ref = MatrixNldm(plant.hydro)
    nu = np.array([u, v, w, p, q, r])
    act = np.array([dr, ds, n])
    att = np.array([phi, theta])
    f_kernel = plant.force(nu, act, att)
    f_ref = ref.force(nu, act, att)
    np.testing.assert_allclose(f_kernel, f_ref, rtol=1e-10, atol=1e-9)


def test_mass_matrix_is_symmetric_positive_definite(plant: Nldm) -> None:
    M = np.linalg.inv(plant.minv)
    np.testing.assert_allclose(M, M.T, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(M) > 0)
