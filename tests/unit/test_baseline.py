"""Baseline INS + 3-DOF NLDM EKF (app/nav/baseline.py) on synthetic runs with a known truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from nav_synthetic import straight_run

from app.config import Config
from app.nav.baseline import BaselineStrategy, E
from app.nav.ins import InsIdx
from app.nav.mains import Inp
from app.nav.strategy import StrategyInit
from app.vehicle_model import derive, steady_surge_speed_mps
from drivers.vocab.geo import Origin
from drivers.vocab.messages import NavHealth

pytestmark = pytest.mark.portable  # numbers against references and each other (make test-portable)

ORIGIN = Origin(23.15, -82.36)


def run(b: BaselineStrategy, rows: np.ndarray) -> np.ndarray:
    out = np.empty((len(rows), 2))
    for k, r in enumerate(rows):
        b.step_raw(r)
        out[k] = b.ins[1], b.ins[2]
    return out


@pytest.mark.parametrize("heading", [0.4, 2.2])
def test_ned_current_found_with_gps(cfg: Config, heading: float) -> None:
    # GIVEN a straight run in a 0.2 m/s current to 100 deg, the EKF told there is none
    u = steady_surge_speed_mps(derive(cfg.vehicle), 500.0)
    beta = math.radians(100.0)
    rows, truth = straight_run(40000, heading_rad=heading, u_mps=u, vc_mps=0.2, beta_rad=beta, gps_std_m=1.0,
                               seed=4)
    b = BaselineStrategy(cfg, ORIGIN, StrategyInit(heading_rad=heading, u_mps=u, rpm=500.0,
                                                   current_speed_mps=0.0, current_dir_rad=0.0))
    pos = run(b, rows)
    # THEN the ground velocity and the along-track current converge, and the position follows the fixes.
    # (On a straight line the cross-track current and a heading error both look like cross-track
    # velocity: their split is unobservable until the vehicle turns; the scenario tests turn.)
    est = b.estimate(rows[-1, Inp.T])
    vc_n = est.current_speed_mps * math.cos(est.current_dir_rad)
    vc_e = est.current_speed_mps * math.sin(est.current_dir_rad)
    along = vc_n * math.cos(heading) + vc_e * math.sin(heading)
    assert along == pytest.approx(0.2 * math.cos(beta - heading), abs=0.005)
    vn_true = u * math.cos(heading) + 0.2 * math.cos(beta)
    ve_true = u * math.sin(heading) + 0.2 * math.sin(beta)
    assert (b.ins[3], b.ins[4]) == pytest.approx((vn_true, ve_true), abs=0.005)
    assert est.current_speed_mps == pytest.approx(0.2, abs=0.04)
    assert np.hypot(*(pos[-1] - truth[-1])) < 1.0
    assert b.counters["gps_used"] == 400 and b.counters["repairs"] == 0
    assert np.min(np.linalg.eigvalsh(b.P)) > 0.0


def test_accelerometer_bias_is_estimated_and_bounded_without_gps(cfg: Config) -> None:
    # GIVEN a 3 mg forward accelerometer bias on a straight run, no GPS, current known
    u = steady_surge_speed_mps(derive(cfg.vehicle), 500.0)
    rows, truth = straight_run(30000, heading_rad=0.0, u_mps=u, vc_mps=0.0, beta_rad=0.0, gps_every=0)
    rows[:, Inp.FX] += 0.0294
    b = BaselineStrategy(cfg, ORIGIN, StrategyInit(u_mps=u, rpm=500.0, current_speed_mps=0.0, current_dir_rad=0.0))
    pos = run(b, rows)
    # THEN the model aiding keeps the INS from running away (open loop: 0.5 b t^2 = 13 km after 300 s)
    assert np.hypot(*(pos[-1] - truth[-1])) < 20.0
    # the bias is taken up by the bias state or the current (the two look alike on a straight line)
    est = b.estimate(rows[-1, Inp.T])
    assert abs(est.u_mps - u) < 0.05
    assert est.health & NavHealth.NO_GPS
    assert abs(b.ins[8]) + est.current_speed_mps > 0.0


def test_refused_inputs(cfg: Config) -> None:
    b = BaselineStrategy(cfg, ORIGIN, StrategyInit(u_mps=1.9, rpm=500.0))
    rows, _ = straight_run(10, heading_rad=0.0, u_mps=1.9, vc_mps=0.0, beta_rad=0.0, gps_every=0)
    b.step_raw(rows[0])
    bad = rows[1].copy()
    bad[Inp.PITCH] = np.nan
    e, P = b.e.copy(), b.P.copy()
    assert b.step_raw(bad) & 1
    assert np.array_equal(b.e, e) and np.array_equal(b.P, P)
    g = rows[2].copy()
    g[Inp.GPS_VALID], g[Inp.GPS_N], g[Inp.GPS_E] = 1.0, np.inf, 0.0
    assert b.step_raw(g) & 1
    c = b.counters
    assert c["rej_imu"] == 1 and c["rej_gps"] == 1 and c["gps_used"] == 0
    assert b.P[E.DN, E.DN] > 0.0


def _gauss_markov(rng: np.random.Generator, n: int, std: float, tau_s: float, dt_s: float = 0.01) -> np.ndarray:
    a = math.exp(-dt_s / tau_s)
    out = np.empty(n)
    x = std * rng.standard_normal()
    for k, z in enumerate(rng.standard_normal(n)):
        x = a * x + math.sqrt(1.0 - a * a) * std * z
        out[k] = x
    return out


@pytest.mark.parametrize("seed", [2, 3])
def test_heading_holds_under_roll_pitch_leak_without_gps(cfg: Config, seed: int) -> None:
    # GIVEN 600 s straight and submerged (no GPS), an exact AHRS heading, a 3 mg turn-on bias and the AHRS
    # roll/pitch error's gravity leak (0.2 deg: 0.034 m/s^2, Gauss-Markov 60 s) on both horizontal axes.
    # On a straight line a cross-track bias and a heading error look alike: with a bias model slower than
    # the leak the EKF explained it by heading and drifted 5-11 deg here (20 deg in S5 seed 2, 524 m).
    u = steady_surge_speed_mps(derive(cfg.vehicle), 500.0)
    heading, beta = 0.7, math.radians(100.0)
    n = 60000
    rows, truth = straight_run(n, heading_rad=heading, u_mps=u, vc_mps=0.2, beta_rad=beta, gps_every=0, seed=seed)
    rng = np.random.default_rng(100 + seed)
    rows[:, Inp.FX] += 0.0294 + _gauss_markov(rng, n, 0.034, 60.0)
    rows[:, Inp.FY] += -0.0294 + _gauss_markov(rng, n, 0.034, 60.0)
    b = BaselineStrategy(cfg, ORIGIN, StrategyInit(heading_rad=heading, u_mps=u, rpm=500.0, current_speed_mps=0.2,
                                                   current_dir_rad=beta))
    dpsi = np.empty(n)
    pos = np.empty((n, 2))
    for k, r in enumerate(rows):
        b.step_raw(r)
        dpsi[k] = b.ins[InsIdx.PSI] - heading
        pos[k] = b.ins[InsIdx.N], b.ins[InsIdx.E]
    # THEN the heading stays on the AHRS's (within 1 deg) and the position within 10 m after 1.1 km
    assert np.max(np.abs(dpsi)) < math.radians(1.0)
    assert np.hypot(*(pos[-1] - truth[-1])) < 10.0


def test_unsupported_heading_correction_relaxes_to_the_ahrs(cfg: Config) -> None:
    # GIVEN a heading correction of 0.05 rad that nothing supports (straight, no GPS, exact AHRS heading)
    u = steady_surge_speed_mps(derive(cfg.vehicle), 500.0)
    rows, _ = straight_run(30000, heading_rad=0.7, u_mps=u, vc_mps=0.2, beta_rad=math.radians(100.0), gps_every=0)
    b = BaselineStrategy(cfg, ORIGIN, StrategyInit(heading_rad=0.7, u_mps=u, rpm=500.0, current_speed_mps=0.2,
                                                   current_dir_rad=math.radians(100.0)))
    b.step_raw(rows[0])
    b.ins[InsIdx.HCORR] = 0.05
    for r in rows[1:]:
        b.step_raw(r)
    # THEN after one heading-error correlation time (300 s) it has relaxed like the Gauss-Markov mean
    # (exp(-1) of it), not random-walked: the fed-back total decays with the error model's time constant
    assert abs(b.ins[InsIdx.HCORR]) < 0.5 * 0.05
