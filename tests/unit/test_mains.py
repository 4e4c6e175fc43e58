"""MA-INS (app/nav/mains.py): the step against filterpy 2.0's KalmanFilter on the same matrices, covariance
hygiene over long runs, refused inputs, the GPS update, the operating-point rebuild, online = batch."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from nav_synthetic import straight_run, turning_run

from app.config import Config, replace
from app.nav.mains import (
    FLAG_GPS,
    FLAG_IMU_REJECTED,
    FLAG_REBUILD,
    FLAG_REJECTED,
    FLAG_REPAIRED,
    Inp,
    MainsFilter,
    MainsStrategy,
    filter_step,
)
from app.nav.strategy import StrategyInit
from app.nav.vdnm import Meas, Vdnm
from app.vehicle_model import derive, steady_surge_speed_mps
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, GpsFix, ImuSample, NavEstimate, NavHealth
from drivers.vocab.messages import NavState as S

pytestmark = pytest.mark.portable  # numbers against references and each other (make test-portable)

BETA = math.radians(100.0)
R_DIAG = np.array([0.05, 0.05, 0.0037, 1.0, 1.0, 0.0175]) ** 2


def random_spd(rng: np.random.Generator, n: int = 9) -> np.ndarray:
    a = rng.standard_normal((n, n)) * 0.1
    return a @ a.T + np.diag(rng.uniform(0.01, 1.0, n))


def start_state(rng: np.random.Generator, psi0: float) -> np.ndarray:
    x = np.array([1.9, 0.0, 0.0, 10.0, -5.0, psi0, 0.0, 0.0, 0.2])
    return x + rng.normal(0.0, [0.05, 0.02, 0.005, 1.0, 1.0, 0.01, 1e-4, 1e-4, 0.02])


def filterpy_kf(model, x: np.ndarray, P: np.ndarray) -> KalmanFilter:
    kf = KalmanFilter(dim_x=9, dim_z=6, dim_u=3)
    kf.x = x.reshape(9, 1).copy()
    kf.P = P.copy()
    kf.F = model.phi
    kf.B = np.column_stack((model.gamma, model.cd))  # the affine term as a third, constant input
    kf.Q = model.qd
    return kf


def test_step_equals_filterpy_kalmanfilter(cfg: Config) -> None:
    # GIVEN the same discretised VDNM, state, covariance, inputs and measurements
    rng = np.random.default_rng(7)
    model = Vdnm(cfg, BETA).build(0.6)
    x = start_state(rng, 0.6)
    P = random_spd(rng)
    kf = filterpy_kf(model, x, P)
    R = np.diag(R_DIAG)
    for _ in range(50):
        u = np.array([500.0 + rng.normal(0, 20), rng.normal(0, 0.1)])
        z = model.H @ x + rng.normal(0.0, np.sqrt(R_DIAG))
        # WHEN one step runs in ours and in filterpy (z as a column: filterpy 2.0 does not reshape it)
        filter_step(model, x, P, u, z, R_DIAG)
        kf.predict(u=np.append(u, 1.0).reshape(3, 1))
        kf.update(z.reshape(6, 1), R=R, H=model.H)
        # THEN the states and covariances agree to rounding
        np.testing.assert_allclose(x, kf.x.ravel(), rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(P, kf.P, rtol=1e-9, atol=1e-13)
    assert np.array_equal(P, P.T)


def feedback_D(psi_prev: float, psi_now: float, dt: float, beta: float) -> np.ndarray:
    """How the fed-back INS rows depend on the previous estimate (built here independently of mains.py)."""
    d = psi_now - psi_prev
    cp, sp = math.cos(psi_prev), math.sin(psi_prev)
    D = np.zeros((4, 9))
    D[0, [S.U, S.V]] = math.cos(d), math.sin(d)
    D[1, [S.U, S.V]] = -math.sin(d), math.cos(d)
    D[2, [S.X, S.U, S.V, S.VC]] = 1.0, dt * cp, -dt * sp, dt * math.cos(beta)
    D[3, [S.Y, S.U, S.V, S.VC]] = 1.0, dt * sp, dt * cp, dt * math.sin(beta)
    return D


def test_feedback_step_equals_filterpy_update_correlated(cfg: Config) -> None:
    # GIVEN the fed-back INS: its rows [u, v, x, y] have an error correlated with the prior (M = -Phi P D^T)
    rng = np.random.default_rng(11)
    model = Vdnm(cfg, BETA).build(-0.4)
    x = start_state(rng, -0.4)
    P = random_spd(rng)
    kf = filterpy_kf(model, x, P)
    reps = np.array([1e-4, 1e-4, 1e-6, 1e-6])
    G = np.zeros((4, 9))
    G[[0, 1, 2, 3], [S.U, S.V, S.X, S.Y]] = 1.0
    Hr = np.zeros((1, 9))
    Hr[0, S.R] = 1.0
    Hp = model.H[[Meas.PSI_AHRS]]
    for k in range(40):
        u = np.array([500.0, rng.normal(0, 0.1)])
        psi_prev, psi_now = -0.4 + 0.001 * k, -0.4 + 0.001 * (k + 1)
        z = model.H @ x + rng.normal(0.0, np.sqrt(R_DIAG))
        zb = G @ x + rng.normal(0.0, 0.01, 4)
        z[[Meas.U_INS, Meas.V_INS, Meas.X_INS, Meas.Y_INS]] = zb
        # step by step: filterpy starts each step from our previous posterior (the increments' tiny
        # variances make the recursion sensitive, so differences at 1e-16 would otherwise compound)
        kf.x, kf.P = x.reshape(9, 1).copy(), P.copy()
        P_prev = kf.P.copy()
        # WHEN both run the step
        filter_step(model, x, P, u, z, R_DIAG, feedback=True, r_increment=reps, psi_prev_rad=psi_prev,
                    psi_now_rad=psi_now, dt_s=0.01)
        D = feedback_D(psi_prev, psi_now, 0.01, BETA)
        kf.predict(u=np.append(u, 1.0).reshape(3, 1))
        kf.M = -model.phi @ P_prev @ D.T
        kf.update_correlated(zb.reshape(4, 1), R=D @ P_prev @ D.T + np.diag(reps), H=G)
        # filterpy's correlated update is P - K (H P + M^T), not symmetric in floating point; ours is
        kf.P = 0.5 * (kf.P + kf.P.T)
        kf.M = np.zeros((9, 1))
        kf.update(np.array([[z[Meas.R_GYRO]]]), R=np.array([[R_DIAG[Meas.R_GYRO]]]), H=Hr)
        kf.update(np.array([[z[Meas.PSI_AHRS]]]), R=np.array([[R_DIAG[Meas.PSI_AHRS]]]), H=Hp)
        # THEN they agree
        np.testing.assert_allclose(x, kf.x.ravel(), rtol=1e-10, atol=1e-11)
        np.testing.assert_allclose(P, kf.P, rtol=1e-8, atol=1e-14)


def init_for(cfg: Config, heading: float, vc: float = 0.2) -> StrategyInit:
    u = steady_surge_speed_mps(derive(cfg.vehicle), 500.0)
    # the synthetic runs' AHRS heading has no deviation curve: the filter is told so (heading_calibrated), as when a
    # learnt curve corrects it (the uncorrected compass's rule: test_mains_bias_states.py)
    return StrategyInit(heading_rad=heading, u_mps=u, rpm=500.0, current_speed_mps=vc, current_dir_rad=BETA,
                        heading_calibrated=True)


@pytest.mark.parametrize("feedback", [True, False])
def test_covariance_stays_symmetric_positive_definite_over_a_long_run(cfg: Config, feedback: bool) -> None:
    # GIVEN 100 000 steps (17 min) of turns and straights with GPS
    u = steady_surge_speed_mps(derive(cfg.vehicle), 500.0)
    straight, _ = straight_run(30000, heading_rad=0.2, u_mps=u, vc_mps=0.2, beta_rad=BETA, gps_std_m=2.0,
                               heading_std_rad=0.002, seed=1)
    turn = turning_run(40000, heading0_rad=0.2, u_mps=u, r_radps=0.014)
    rows = np.vstack((straight, turn, straight))
    rows[:, Inp.T] = np.arange(len(rows)) * 0.01
    f = MainsFilter(cfg, init_for(cfg, 0.2), ins_feedback=feedback)
    # WHEN the filter replays them
    res = f.run_batch(rows)
    # THEN the covariance never needed repair and ends symmetric positive definite
    assert res.counters["repairs"] == 0
    assert res.counters["spd_checks"] >= 1000
    assert np.array_equal(f.P, f.P.T)
    assert np.min(np.linalg.eigvalsh(f.P)) > 0.0
    assert np.all(res.p_diag > 0.0)
    assert np.all(np.isfinite(res.x))
    assert res.counters["rebuilds"] >= 50


def test_broken_covariance_is_repaired_and_counted(cfg: Config) -> None:
    f = MainsFilter(cfg, init_for(cfg, 0.0))
    rows, _ = straight_run(3, heading_rad=0.0, u_mps=1.9, vc_mps=0.0, beta_rad=0.0, gps_every=0)
    f.step_raw(rows[0])
    f.P[S.VC, S.VC] = -1e-3  # as round-off could leave it
    fl = f.step_raw(rows[1])
    assert fl & FLAG_REPAIRED
    assert f.counters["repairs"] == 1
    assert np.min(np.linalg.eigvalsh(f.P)) > 0.0
    assert f.health(fl) & NavHealth.COVARIANCE_RESET


@pytest.mark.parametrize("column", [Inp.T, Inp.HEADING, Inp.FX, Inp.R_GYRO, Inp.ROLL])
def test_non_finite_ahrs_sample_is_refused_and_counted(cfg: Config, column: int) -> None:
    f = MainsFilter(cfg, init_for(cfg, 0.0))
    rows, _ = straight_run(10, heading_rad=0.0, u_mps=1.9, vc_mps=0.0, beta_rad=0.0, gps_every=0)
    for k in range(5):
        f.step_raw(rows[k])
    x, P, ins = f.x.copy(), f.P.copy(), f.ins.copy()
    bad = rows[5].copy()
    bad[column] = np.inf if column == Inp.FX else np.nan
    fl = f.step_raw(bad)
    assert fl & FLAG_REJECTED and fl & FLAG_IMU_REJECTED
    assert f.counters["rej_imu"] == 1
    assert np.array_equal(f.x, x) and np.array_equal(f.P, P) and np.array_equal(f.ins, ins)
    assert f.health(fl) & NavHealth.REJECTED_INPUT and f.health(fl) & NavHealth.NO_IMU
    # the next good sample bridges the gap with two predictions
    f.step_raw(rows[6])
    assert np.all(np.isfinite(f.x))


def test_non_finite_command_holds_the_last_and_gps_is_refused(cfg: Config) -> None:
    f = MainsFilter(cfg, init_for(cfg, 0.0))
    rows, _ = straight_run(10, heading_rad=0.0, u_mps=1.9, vc_mps=0.0, beta_rad=0.0, gps_every=0)
    f.step_raw(rows[0])
    r = rows[1].copy()
    r[Inp.N_CMD] = np.nan
    assert f.step_raw(r) & FLAG_REJECTED
    assert f.counters["rej_cmd"] == 1
    f.step_raw(rows[2])
    assert f.aux[5] == pytest.approx(0.0) and f.aux[8] == pytest.approx(500.0, rel=1e-3)  # predicted with 500 rpm
    g = rows[3].copy()
    g[Inp.GPS_VALID], g[Inp.GPS_N], g[Inp.GPS_E] = 1.0, np.nan, 0.0
    fl = f.step_raw(g)
    assert fl & FLAG_REJECTED and not fl & FLAG_GPS
    assert f.counters["rej_gps"] == 1 and f.counters["gps_used"] == 0
    # a time that does not advance is refused too
    assert f.step_raw(rows[3]) & FLAG_REJECTED
    assert f.counters["rej_time"] == 1


def test_gps_update_reduces_the_position_std(cfg: Config) -> None:
    u = steady_surge_speed_mps(derive(cfg.vehicle), 500.0)
    rows, truth = straight_run(6000, heading_rad=0.5, u_mps=u, vc_mps=0.2, beta_rad=BETA, gps_std_m=2.0, seed=3)
    no_gps = rows.copy()
    no_gps[:, Inp.GPS_VALID] = 0.0
    with_gps = MainsFilter(cfg, init_for(cfg, 0.5))
    without = MainsFilter(cfg, init_for(cfg, 0.5))
    a = with_gps.run_batch(rows[:5999])
    b = without.run_batch(no_gps[:5999])
    assert np.sqrt(a.p_diag[-1, S.X]) < 0.5 * np.sqrt(b.p_diag[-1, S.X])
    # and one fix alone lowers it immediately
    before = with_gps.P[S.X, S.X]
    assert with_gps.step_raw(rows[5999]) & FLAG_GPS or rows[5999, Inp.GPS_VALID] == 0.0
    g = rows[5999].copy()
    g[Inp.T] += 0.01
    g[Inp.GPS_VALID], g[Inp.GPS_N], g[Inp.GPS_E] = 1.0, truth[-1, 0], truth[-1, 1]
    p_pred = with_gps.P[S.X, S.X]
    with_gps.step_raw(g)
    assert with_gps.P[S.X, S.X] < p_pred and with_gps.P[S.X, S.X] < before + 1.0


def test_current_speed_converges_with_gps_and_is_unobservable_without(cfg: Config) -> None:
    # GIVEN a straight run in a 0.2 m/s current, the filter told 0.05 m/s
    u = steady_surge_speed_mps(derive(cfg.vehicle), 500.0)
    rows, _ = straight_run(30000, heading_rad=0.3, u_mps=u, vc_mps=0.2, beta_rad=BETA, gps_std_m=1.0, seed=5)
    f = MainsFilter(cfg, init_for(cfg, 0.3, vc=0.05))
    res = f.run_batch(rows)
    # THEN with GPS it finds the truth
    assert res.x[-1, S.VC] == pytest.approx(0.2, abs=0.004)
    # WITHOUT absolute fixes the fed-back INS carries no information on a steady current: it stays put
    rows[:, Inp.GPS_VALID] = 0.0
    g = MainsFilter(cfg, init_for(cfg, 0.3, vc=0.05)).run_batch(rows)
    assert g.x[-1, S.VC] == pytest.approx(0.05, abs=1e-3)


def test_heading_residual_is_wrapped(cfg: Config) -> None:
    # GIVEN a vehicle heading just west of south-by-the-dateline: the AHRS jumps from +pi to -pi
    rows, _ = straight_run(400, heading_rad=math.pi - 0.002, u_mps=1.9, vc_mps=0.0, beta_rad=0.0, gps_every=0,
                           heading_std_rad=0.003, seed=2)
    rows[:, Inp.HEADING] = (rows[:, Inp.HEADING] + math.pi) % (2 * math.pi) - math.pi
    assert np.any(rows[:, Inp.HEADING] < 0.0) and np.any(rows[:, Inp.HEADING] > 0.0)
    f = MainsFilter(cfg, init_for(cfg, math.pi - 0.002, vc=0.0))
    res = f.run_batch(rows)
    err = np.abs(np.remainder(res.x[:, S.PSI] - (math.pi - 0.002) + math.pi, 2 * math.pi) - math.pi)
    assert err.max() < 0.01


def test_operating_point_follows_the_heading_every_6_deg(cfg: Config) -> None:
    # GIVEN a steady 0.8 deg/s turn for 120 s (96 deg)
    u = steady_surge_speed_mps(derive(cfg.vehicle), 500.0)
    rows = turning_run(12000, heading0_rad=0.0, u_mps=u, r_radps=math.radians(0.8))
    f = MainsFilter(cfg, init_for(cfg, 0.0, vc=0.0))
    res = f.run_batch(rows)
    # THEN the model is rebuilt about every 6 deg, and psi0 never lags the estimate by more than that
    assert 14 <= res.counters["rebuilds"] <= 17
    lag = np.abs(np.remainder(res.x[:, S.PSI] - res.psi0 + math.pi, 2 * math.pi) - math.pi)
    assert lag.max() <= math.radians(6.0) + math.radians(0.1)
    assert np.count_nonzero(res.flags & FLAG_REBUILD) == res.counters["rebuilds"]
    assert f.vdnm.builds <= res.counters["rebuilds"] + 1


def test_online_steps_equal_the_batch_replay(cfg: Config) -> None:
    u = steady_surge_speed_mps(derive(cfg.vehicle), 500.0)
    a, _ = straight_run(2000, heading_rad=1.0, u_mps=u, vc_mps=0.2, beta_rad=BETA, gps_std_m=2.0, seed=9,
                        heading_std_rad=0.002)
    rows = np.vstack((a, turning_run(3000, heading0_rad=1.0, u_mps=u, r_radps=0.02)))
    rows[:, Inp.T] = np.arange(len(rows)) * 0.01
    batch = MainsFilter(cfg, init_for(cfg, 1.0)).run_batch(rows)
    online = MainsFilter(cfg, init_for(cfg, 1.0))
    xs = []
    for r in rows:
        online.step_raw(r)
        xs.append(online.x.copy())
    assert np.array_equal(np.array(xs)[:, :9], batch.x)  # the batch gives the nine of NavState


def test_strategy_outputs_a_nav_estimate(cfg: Config) -> None:
    origin = Origin(23.15, -82.36)
    strat = MainsStrategy(cfg, origin, init_for(cfg, 0.0))
    cmd = ActuatorCommand(t_s=0.0, thruster_rpm=500.0, rudder_rad=0.0, stern_plane_rad=0.0)
    est = None
    for k in range(300):
        imu = ImuSample(t_s=k * 0.01, quat_wxyz=(1, 0, 0, 0), roll_rad=0.0, pitch_rad=0.0, heading_rad=0.0,
                        gyro_frd_radps=(0.0, 0.0, 0.0), accel_frd_mps2=(0.0, 0.0, -9.81))
        gps = None
        if k == 150:
            lat, lon = origin.to_geodetic(2.9, 0.1)
            gps = GpsFix(t_s=k * 0.01, lat_deg=lat, lon_deg=lon)
        est = strat.step(imu, cmd, gps)
        if k == 100:
            assert est.health & NavHealth.NO_GPS
    assert isinstance(est, NavEstimate)
    assert est.strategy == "mains"
    assert not est.health & NavHealth.NO_GPS
    assert est.covariance is not None and est.covariance.shape == (9, 9)
    # the direction it was built with, turned by what the current across it (an error state) has learnt
    assert abs(math.degrees(est.current_dir_rad - BETA)) < 1.0
    assert est.std_north_m == pytest.approx(math.sqrt(est.covariance[S.X, S.X]))
    lat, lon = origin.to_geodetic(est.north_m, est.east_m)
    assert (est.lat_deg, est.lon_deg) == pytest.approx((lat, lon))
    assert est.north_m == pytest.approx(1.9 * 2.99 + 0.2 * math.cos(BETA) * 2.99, abs=1.0)


def test_open_loop_vdnm_ignores_measurements(cfg: Config) -> None:
    c = replace(cfg, {})
    rows, _ = straight_run(1000, heading_rad=0.0, u_mps=1.9, vc_mps=0.2, beta_rad=BETA, gps_std_m=1.0)
    rows[:, Inp.HEADING] = 0.5  # an AHRS that disagrees: the open-loop model must not care
    f = MainsFilter(c, init_for(c, 0.0), use_measurements=False, use_gps=False, ins_feedback=False)
    res = f.run_batch(rows)
    assert res.counters["z_used"] == 0 and res.counters["gps_used"] == 0
    assert abs(res.x[-1, S.PSI]) < 1e-6
    assert np.all(np.diff(res.p_diag[:, S.X]) > 0.0)  # dead reckoning: the position std only grows
