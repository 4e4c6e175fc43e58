"""The MA-INS far from its operating point: at the full stop the surge row follows the
NLDM's surge force at the estimated speed, so the estimate coasts down with the vehicle instead of the linear
row's steady -0.16 m/s with the thruster off.

GIVEN a vehicle at 1.9 m/s whose thruster stops (the NLDM's surge equation integrated for the truth, the
AHRS giving its deceleration, level, heading north, no current), WHEN the MA-INS runs on those samples with
``nav.surge_follows_speed`` on and off, THEN on it tracks the coasting speed within centimetres per second
and off it does not."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.config import Config, replace
from app.nav.base import StrategyInit
from app.nav.mains import surge_force_n
from app.nav.model3dof import pack3
from app.nav.strategy import make_strategy
from app.nav.vdnm import Vdnm
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, ImuSample

pytestmark = pytest.mark.portable  # numbers against references and each other (make test-portable)


def _coast(cfg: Config, follows: bool, seconds: float = 40.0) -> tuple[np.ndarray, np.ndarray]:
    c = replace(cfg, {"nav": {"surge_follows_speed": follows, "current_speed0_mps": 0.0, "actuator_lag": False}})
    hy = Vdnm(c, 0.0).hydro
    p3 = pack3(hy)
    m_u = hy.m - hy.Xudot
    init = StrategyInit(u_mps=1.9, rpm=500.0, current_speed_mps=0.0, current_dir_rad=0.0)
    est = make_strategy("mains", c, Origin(23.15, -82.36), init)
    dt = c.nav.dt_s
    u = 1.9
    true_u, est_u = [], []
    for k in range(round(seconds / dt)):
        n = 500.0 if k * dt < 1.0 else 0.0
        a = surge_force_n(u, n, p3) / m_u
        imu = ImuSample(t_s=k * dt, quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0, heading_rad=0.0,
                        gyro_frd_radps=(0.0, 0.0, 0.0), accel_frd_mps2=(a, 0.0, -9.80665))
        cmd = ActuatorCommand(t_s=k * dt, thruster_rpm=n, rudder_rad=0.0, stern_plane_rad=0.0, thruster_on=n > 0)
        e = est.step(imu, cmd, None)
        true_u.append(u)
        est_u.append(e.u_mps)
        u += a * dt
    return np.array(true_u), np.array(est_u)


@pytest.mark.parametrize("follows", [True, False])
def test_at_the_full_stop_the_surge_estimate_coasts_down_with_the_vehicle_only_when_it_follows_the_speed(
        cfg: Config, follows: bool) -> None:
    true_u, est_u = _coast(cfg, follows)
    err = np.abs(est_u - true_u)
    assert true_u[-1] < 0.15  # the vehicle has all but stopped after 39 s of coasting
    if follows:
        assert float(np.max(err)) < 0.03, float(np.max(err))
    else:  # the paper's linear row at u0: it overshoots past zero (its steady state with n = 0 is negative)
        assert float(np.min(est_u)) < 0.0 and float(np.max(err)) > 0.2


def test_the_surge_force_is_the_linearisation_s_at_the_operating_point(cfg: Config) -> None:
    v = Vdnm(cfg, 0.0)
    p3 = pack3(v.hydro)
    lin = v.lin
    m_u = v.hydro.m - v.hydro.Xudot
    assert surge_force_n(lin.u0_mps, lin.n0_rpm, p3) == pytest.approx(lin.surge_force_n, rel=1e-12, abs=1e-9)
    h = 1e-4
    slope = (surge_force_n(lin.u0_mps + h, lin.n0_rpm, p3) - surge_force_n(lin.u0_mps - h, lin.n0_rpm, p3)) / (2 * h)
    assert slope / m_u == pytest.approx(lin.a_u, rel=1e-6)
    assert math.isfinite(surge_force_n(0.0, 0.0, p3)) and surge_force_n(0.0, 0.0, p3) == 0.0
