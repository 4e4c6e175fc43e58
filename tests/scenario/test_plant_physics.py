"""The NLDM against the published behaviour and physical sanity (docs/figures.md).

GIVEN the vehicle file, WHEN the plant is flown open loop, THEN it behaves as the paper's vehicle and
as a rigid body in water must.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.config import Config
from sim.nldm import Nldm, X

DT = 0.01


def fly(plant: Nldm, x0: np.ndarray, seconds: float, rudder: float = 0.0, stern: float = 0.0, rpm: float = 500.0,
        current_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    n = round(seconds / DT)
    cmds = np.tile([rudder, stern, rpm], (n, 1))
    vc = np.tile(current_ned, (n, 1))
    return plant.run(x0, cmds, vc, np.zeros((n, 3)), DT)


def circle_centres(xs: np.ndarray, skip_s: float = 60.0) -> tuple[np.ndarray, np.ndarray]:
    """Centre of each full revolution (algebraic circle fit), and the revolution's mid time."""
    k0 = int(skip_s / DT)
    psi = np.unwrap(xs[k0:, X.PSI])
    n, e = xs[k0:, X.N], xs[k0:, X.E]
    turns = int((psi[-1] - psi[0]) / (2 * math.pi))
    centres, times = [], []
    for i in range(turns):
        sel = (psi >= psi[0] + 2 * math.pi * i) & (psi < psi[0] + 2 * math.pi * (i + 1))
        a = np.column_stack([n[sel], e[sel], np.ones(sel.sum())])
        b = n[sel] ** 2 + e[sel] ** 2
        c = np.linalg.lstsq(a, b, rcond=None)[0]
        centres.append((c[0] / 2, c[1] / 2))
        times.append((k0 + np.flatnonzero(sel).mean()) * DT)
    return np.array(centres), np.array(times)


def test_cruise_speed_is_1_9_mps_at_500_rpm(plant: Nldm) -> None:
    # GIVEN the vehicle at rest WHEN the 24 V thruster runs 500 rpm for 5 min THEN it cruises at 1.9 m/s
    xs = fly(plant, plant.initial_state(), 300.0, rpm=500.0)
    assert xs[-1, X.UR] == pytest.approx(1.9, abs=0.05)


def test_speed_at_the_48v_rpm_is_2_8_mps(plant: Nldm, cfg: Config) -> None:
    xs = fly(plant, plant.initial_state(), 300.0, rpm=cfg.vehicle.propeller.rpm_48v)
    assert xs[-1, X.UR] == pytest.approx(2.8, abs=0.1)


def test_neutral_buoyancy_holds_depth_with_planes_at_zero(plant: Nldm) -> None:
    x0 = plant.initial_state(down_m=5.0, u_mps=1.9, rpm=500.0)
    xs = fly(plant, x0, 600.0)
    assert np.max(np.abs(xs[:, X.D] - 5.0)) < 0.05
    assert np.max(np.abs(xs[:, X.THETA])) < math.radians(0.5)


def test_turning_circle_at_0_45_rad(plant: Nldm) -> None:
    # the radius is a property of the tuned vehicle: between 5 and 15 hull lengths for this class
    xs = fly(plant, plant.initial_state(u_mps=1.9, rpm=500.0), 400.0, rudder=0.45)
    u, r = xs[-1, X.UR], xs[-1, X.R]
    radius = math.hypot(u, xs[-1, X.VR]) / r
    print(f"steady turn at 0.45 rad: r = {math.degrees(r):.2f} deg/s, radius = {radius:.1f} m, u = {u:.2f} m/s")
    assert r > 0.0  # positive rudder turns to starboard
    assert 18.0 < radius < 54.0
    assert math.degrees(r) < 4.0


def test_full_rudder_gives_the_papers_4_degps_rate_of_turn(plant: Nldm) -> None:
    xs = fly(plant, plant.initial_state(u_mps=1.9, rpm=500.0), 400.0, rudder=math.radians(30.0))
    assert math.degrees(xs[-1, X.R]) == pytest.approx(4.0, abs=0.2)


def test_kinetic_energy_decays_without_thrust(plant: Nldm) -> None:
    x0 = plant.initial_state(u_mps=1.9)
    x0[X.VR], x0[X.R], x0[X.P], x0[X.Q], x0[X.WR] = 0.2, 0.05, 0.1, 0.03, 0.1
    xs = fly(plant, x0, 120.0, rpm=0.0)
    # restoring forces exchange energy with roll/pitch potential; sample at 1 s and allow that exchange
    ke = np.array([plant.kinetic_energy_j(x) for x in xs[::100]])
    assert ke[-1] < 0.2 * ke[0]
    assert np.all(np.diff(ke) < 1e-3 * ke[0])


def test_zero_rudder_goes_straight(plant: Nldm) -> None:
    x0 = plant.initial_state(u_mps=1.9, rpm=500.0, heading_rad=math.radians(40.0))
    xs = fly(plant, x0, 200.0)
    assert np.max(np.abs(xs[:, X.PSI] - math.radians(40.0))) < 1e-9
    track = np.degrees(np.arctan2(xs[-1, X.E] - xs[0, X.E], xs[-1, X.N] - xs[0, X.N]))
    assert track == pytest.approx(40.0, abs=1e-6)


def test_roll_and_pitch_return_after_a_disturbance(plant: Nldm) -> None:
    x0 = plant.initial_state(down_m=5.0, u_mps=1.9, rpm=500.0)
    x0[X.PHI], x0[X.THETA] = math.radians(15.0), math.radians(8.0)
    xs = fly(plant, x0, 120.0)
    assert abs(xs[-1, X.PHI]) < math.radians(0.5)
    assert abs(xs[-1, X.THETA]) < math.radians(0.5)


def test_reversing_the_rudder_mirrors_the_path(plant: Nldm) -> None:
    x0 = plant.initial_state(u_mps=1.9, rpm=500.0)
    a = fly(plant, x0, 150.0, rudder=0.2)
    b = fly(plant, x0, 150.0, rudder=-0.2)
    np.testing.assert_allclose(a[:, X.N], b[:, X.N], atol=1e-9)
    np.testing.assert_allclose(a[:, X.E], -b[:, X.E], atol=1e-9)
    np.testing.assert_allclose(a[:, X.PSI], -b[:, X.PSI], atol=1e-9)


def test_circle_closes_within_1_m_per_turn_without_current(plant: Nldm) -> None:
    xs = fly(plant, plant.initial_state(u_mps=1.9, rpm=500.0), 600.0, rudder=0.45)
    centres, _ = circle_centres(xs)
    assert len(centres) >= 4
    step = np.hypot(*np.diff(centres, axis=0).T)
    assert np.max(step) < 1.0


def test_circles_drift_with_the_current(plant: Nldm) -> None:
    # GIVEN S3's current, 0.2 m/s toward 30 deg, WHEN the vehicle holds 0.45 rad of rudder
    # THEN the circles' centres drift at the current's speed and direction
    beta = math.radians(30.0)
    vc = (0.2 * math.cos(beta), 0.2 * math.sin(beta), 0.0)
    xs = fly(plant, plant.initial_state(u_mps=1.9, rpm=500.0), 700.0, rudder=0.45, current_ned=vc)
    centres, times = circle_centres(xs)
    vn = np.polyfit(times, centres[:, 0], 1)[0]
    ve = np.polyfit(times, centres[:, 1], 1)[0]
    assert math.hypot(vn, ve) == pytest.approx(0.2, abs=0.01)
    assert math.degrees(math.atan2(ve, vn)) == pytest.approx(30.0, abs=1.0)
