"""The EM problem of a recorded run (app/nav/offline/em_problem.py): shapes, masks, operating points, inputs,
and a smoother over it that lands on the truth; the calibrated filter takes what it is given."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from app.config import load_config
from app.nav.calibration_data import (
    MEASUREMENT_NAMES,
    N_MEAS,
    CalibratedVdnm,
    Row,
    calibrated_filter,
    data_sheet_r,
    filter_noise,
)
from app.nav.mains import Prm, input_row
from app.nav.offline.em import kalman_smoother
from app.nav.offline.em_problem import PREV_STATES, CalibrationDataError, build_em_problem, operating_points
from app.nav.vdnm import Vdnm
from drivers.vocab.messages import NavState as S
from sim.harness import Harness, strategy_init
from sim.scenarios import get_scenario

N_X = len(S)


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def circle(cfg):
    """S3's circle manoeuvre for 75 s: 20 s straight, then a hard turn (many 6 deg operating points)."""
    sc = replace(get_scenario("S3", cfg), duration_s=75.0)
    return Harness(cfg, sc, seed=7).run()


@pytest.fixture(scope="module")
def problem(cfg, circle):
    sc = circle.scenario
    return build_em_problem(cfg, circle.imu, circle.commands, circle.gps, circle.origin, ins="increments",
                            beta_c_rad=math.radians(sc.current_dir_deg), current_speed_mps=sc.current_speed_mps,
                            error_states=False)


def test_the_error_state_problem_is_the_filters_model(cfg, circle):
    """The default problem is the 13-state model the vehicle flies, from the filter's own builder: its Phi, Q_d and
    rows at each operating point, the GPS rows on the position plus the GPS error with the fix's white variance,
    the error states started as the filter starts them; with the INS increments the current across beta_c moves
    the ground velocity too."""
    from app.nav.mains import BGE, BGN, BPSI, VCX, MainsFilter, dense_error_state_model, error_state_parameters

    sc = circle.scenario
    pb = build_em_problem(cfg, circle.imu, circle.commands, circle.gps, circle.origin, ins="increments",
                          beta_c_rad=math.radians(sc.current_dir_deg), current_speed_mps=sc.current_speed_mps)
    nb = 13
    n = nb + len(PREV_STATES) + 1
    assert pb.error_states and pb.n_states == n and pb.q_fixed == tuple(range(nb, n))
    assert pb.state_names[N_X:nb] == ("b_psi", "b_gps_n", "b_gps_e", "vc_cross")
    assert [g.states for g in pb.gauss_markov] == [(BPSI,), (BGN, BGE)] and pb.q_tied == ((S.VC, VCX),)
    var, a, white = error_state_parameters(cfg, False)
    vd = Vdnm(cfg, pb.beta_c_rad)
    for k in (0, pb.n_operating_points - 1):
        phi, _qd, H6, Hg = dense_error_state_model(vd.build(float(pb.psi0_rad[k])), var, a, cfg.nav.dt_s)
        np.testing.assert_array_equal(pb.model.A[k][:nb, :nb], phi)
        np.testing.assert_array_equal(pb.model.H[k][:6, :nb], H6)
        np.testing.assert_array_equal(pb.model.H[k][Row.X_GPS:Row.Y_GPS + 1, :nb], Hg)
        L = pb.model.H[k][Row.DVN_INS:, :nb]
        assert L[:, VCX] == pytest.approx([-math.sin(pb.beta_c_rad), math.cos(pb.beta_c_rad)])
    assert pb.model.H[0][Row.PSI_AHRS, BPSI] == 1.0 and pb.model.H[0][Row.X_GPS, BGN] == 1.0
    assert pb.R0[Row.X_GPS, Row.X_GPS] == pytest.approx(white)
    f = MainsFilter(cfg, replace(pb.init, t_s=0.0))
    for i in (BPSI, BGN, BGE, VCX):
        assert pb.model.P0[i, i] == pytest.approx(f.P[i, i])


def test_shapes_of_the_increment_problem(problem):
    T, n, m = problem.n_steps, N_X + len(PREV_STATES), N_MEAS
    md = problem.model
    K = problem.n_operating_points
    assert T == 7499  # 7500 samples; the first has no INS increment before it
    assert problem.z.shape == (T, m) and problem.mask.shape == (T, m)
    assert md.A.shape == (K, n, n) and md.A_index.shape == (T - 1,)
    assert md.H.shape == (K, m, n) and md.H_index.shape == (T,)
    assert md.b.shape == (T - 1, n) and md.x0.shape == (n,) and md.P0.shape == (n, n)
    assert problem.Q0.shape == (n, n) and problem.R0.shape == (m, m)
    assert problem.inputs.shape == (T - 1, 2)
    assert problem.q_fixed == tuple(range(N_X, n))
    # the copies of the previous step: no process noise, no offset, and the transition copies u, v, psi, V_c
    assert np.all(problem.Q0[N_X:, :] == 0.0) and np.all(problem.Q0[:, N_X:] == 0.0)
    assert np.all(md.b[:, N_X:] == 0.0)
    for j, s in enumerate(PREV_STATES):
        assert np.all(md.A[:, N_X + j, s] == 1.0)
    # rows in the likelihood: gyro, heading, GPS, INS increments; the INS levels are kept but masked
    assert problem.observed_rows() == ("r_gyro", "psi_ahrs", "x_gps", "y_gps", "dvn_ins", "dve_ins")
    assert np.all(np.isfinite(problem.z[:, Row.X_INS]))
    assert np.all(problem.mask[:, [Row.R_GYRO, Row.PSI_AHRS, Row.DVN_INS, Row.DVE_INS]])
    assert np.allclose(np.diag(problem.R0), np.diag(data_sheet_r(load_config())))
    assert len(MEASUREMENT_NAMES) == m


def test_gps_rows_only_where_a_fix_came(problem, circle):
    fix_t = np.array([g.t_s for g in circle.gps])
    fix_t = fix_t[fix_t >= problem.t_s[0] - 1e-9]  # the fix at 0 s gave the start; the problem starts a step later
    rows = problem.mask[:, Row.X_GPS]
    assert 70 <= rows.sum() <= 76  # 1 Hz over 75 s
    assert np.array_equal(rows, problem.mask[:, Row.Y_GPS])
    # each fix on the first AHRS sample at or after it
    t_rows = problem.t_s[rows]
    k = np.searchsorted(problem.t_s, fix_t - 1e-9)
    assert np.array_equal(np.sort(t_rows), np.sort(problem.t_s[k[k < problem.n_steps]]))
    north, east = circle.origin.to_ned(circle.gps[5].lat_deg, circle.gps[5].lon_deg)
    i = int(np.searchsorted(problem.t_s, circle.gps[5].t_s - 1e-9))
    assert problem.z[i, Row.X_GPS] == pytest.approx(north) and problem.z[i, Row.Y_GPS] == pytest.approx(east)


def test_gps_masked_when_submerged(cfg):
    """GIVEN a run that dives to 3 m after the start WHEN its problem is built THEN GPS rows exist only
    before the dive (the receiver has no fix under 0.3 m of water); with GPS off there are none."""
    sc = replace(get_scenario("S1", cfg), duration_s=70.0, depth_m=3.0)
    res = Harness(cfg, sc, seed=3).run()
    pb = build_em_problem(cfg, res.imu, res.commands, res.gps, res.origin, ins="none")
    depth = np.interp(pb.t_s, res.column("t_s"), res.column("down_m"))
    gps_rows = pb.mask[:, Row.X_GPS]
    assert gps_rows[:200].any()  # at the surface at the start
    assert not np.any(gps_rows & (depth > cfg.sensors.gps.max_fix_depth_m))
    assert depth[-1] > 2.0 and not gps_rows[-1000:].any()
    off = build_em_problem(cfg, res.imu, res.commands, res.gps, res.origin, ins="none", use_gps=False)
    assert not off.mask[:, Row.X_GPS:Row.Y_GPS + 1].any()
    assert any("GPS off" in n for n in off.notes)


def test_operating_point_follows_the_6_deg_rule(cfg, problem):
    psi = problem.z[:, Row.PSI_AHRS]
    op = problem.op_index
    psi0 = problem.psi0_rad[op]
    thr = math.radians(cfg.nav.relinearise_deg)
    quantum = math.radians(cfg.nav.psi0_quantum_deg)
    assert problem.n_operating_points > 20  # the circle turns several 6 deg steps
    # the operating point changes exactly after a sample more than 6 deg from it, to the grid point nearest it
    # (the problem starts one sample in: the first sample's rule was applied before it)
    moved = op[1:] != op[:-1]
    far = np.abs(psi[:-1] - psi0[:-1]) > thr
    assert np.array_equal(moved, far)
    assert np.all(np.abs(psi0[1:][moved] - psi[:-1][moved]) <= quantum / 2 + 1e-12)
    assert np.all(np.abs(psi - psi0) <= thr + 0.05)  # never far: one step turns less than 0.05 rad
    # the transition into sample t+1 and the measurement at t use the model in force there
    assert np.array_equal(problem.model.A_index, op[1:])
    assert np.array_equal(problem.model.H_index, op)
    # no change during the first 20 s (straight), then changes during the turn
    straight = problem.t_s < 19.0
    assert len(set(op[straight].tolist())) == 1


def test_operating_point_rule_on_a_synthetic_heading(cfg):
    vd = Vdnm(cfg, 0.0)
    psi = np.concatenate([np.zeros(10), np.full(10, math.radians(6.5)), np.full(5, math.radians(7.0))])
    idx, psi0 = operating_points(psi, vd, math.radians(6.0))
    assert np.array_equal(idx, [0] * 11 + [1] * 14)  # the rebuild after the first far sample
    assert psi0[1] == pytest.approx(math.radians(6.5), abs=math.radians(0.025))
    # coming back to the same heading reuses the operating point; a full turn does not (unwrapped psi0)
    back = np.concatenate([psi, np.zeros(3), np.full(3, 2 * math.pi)])
    idx2, psi02 = operating_points(back, vd, math.radians(6.0))
    assert idx2[26] == 0 and len(psi02) == 3 and psi02[2] == pytest.approx(2 * math.pi)


def test_matrices_are_the_filters(cfg, problem):
    vd = Vdnm(cfg, problem.beta_c_rad)
    for k in (0, problem.n_operating_points // 2, problem.n_operating_points - 1):
        p = float(problem.psi0_rad[k])
        m = vd.at(p)
        A = problem.model.A[k]
        H = problem.model.H[k]
        assert np.allclose(A[:N_X, :N_X], m.phi, rtol=0, atol=1e-12)
        assert np.allclose(H[:6, :N_X], m.H, rtol=0, atol=1e-12)
        # H depends on the operating point: u_ins sees V_c through cos(beta_c - psi0)
        assert H[Row.U_INS, S.VC] == pytest.approx(math.cos(problem.beta_c_rad - p))
        assert H[Row.V_INS, S.VC] == pytest.approx(math.sin(problem.beta_c_rad - p))
        # the increment rows: ground velocity now minus the previous step's
        L = vd.continuous(p).A[[S.X, S.Y]]
        assert np.allclose(H[Row.DVN_INS:, :N_X], L) and np.allclose(H[Row.DVN_INS:, N_X:], -L[:, list(PREV_STATES)])
    assert not np.allclose(problem.model.H[0], problem.model.H[-1])


def test_inputs_pass_through_the_actuator_lags(cfg, problem, circle):
    """The rudder steps to 0.45 rad at 20 s: the model's input follows it at the fin's rate, not at once."""
    delta = problem.inputs[:, 1]
    t = problem.t_s[:-1]
    assert np.all(np.abs(delta[t < 19.9]) < 1e-9)
    assert delta[-1] == pytest.approx(0.45, abs=1e-3)
    after = (t > 20.0) & (t < 20.05)
    assert np.all(delta[after] < 0.2)  # rate limited
    assert np.all(np.abs(problem.inputs[:, 0] - 500.0) < 1.0)
    # b = Gamma u + c of the transition's model
    k = 5000
    m = Vdnm(cfg, problem.beta_c_rad).build(float(problem.psi0_rad[problem.model.A_index[k]]))
    assert np.allclose(problem.model.b[k, :N_X], m.gamma @ problem.inputs[k] + m.cd, atol=1e-12)


def test_smoother_over_the_problem_lands_on_the_truth(problem, circle):
    """With the data-sheet Q and R, the RTS smoother's track is within a few metres of the truth: the offsets,
    operating points and measurement rows are consistent with the plant."""
    out = kalman_smoother(problem.model, problem.z, problem.Q0, problem.R0, mask=problem.mask)
    tt = circle.column("t_s")
    tn = np.interp(problem.t_s, tt, circle.column("north_m"))
    te = np.interp(problem.t_s, tt, circle.column("east_m"))
    err = np.hypot(out.x_smooth[:, S.X] - tn, out.x_smooth[:, S.Y] - te)
    assert math.sqrt(float(np.mean(err**2))) < 3.0
    th = np.unwrap(np.interp(problem.t_s, tt, np.unwrap(circle.column("heading_rad"))))
    assert np.max(np.abs(out.x_smooth[:, S.PSI] - th)) < math.radians(3.0)
    ur = np.interp(problem.t_s, tt, circle.column("ur_mps"))
    assert np.sqrt(np.mean((out.x_smooth[:, S.U] - ur) ** 2)) < 0.15


def test_levels_and_none_modes(cfg, circle):
    lv = build_em_problem(cfg, circle.imu, circle.commands, circle.gps, circle.origin, ins="levels",
                          error_states=False)
    assert lv.n_states == N_X and lv.n_steps == 7500 and lv.q_fixed == ()
    assert lv.observed_rows() == ("u_ins", "v_ins", "r_gyro", "x_ins", "y_ins", "psi_ahrs", "x_gps", "y_gps")
    no = build_em_problem(cfg, circle.imu, circle.commands, circle.gps, circle.origin, error_states=False)
    assert no.ins == "none" and no.n_states == N_X and no.n_steps == 7500
    assert no.observed_rows() == ("r_gyro", "psi_ahrs", "x_gps", "y_gps")
    with pytest.raises(CalibrationDataError, match="ins="):
        build_em_problem(cfg, circle.imu, circle.commands, circle.gps, circle.origin, ins="closed")  # type: ignore[arg-type]


def test_refusals_name_what_is_wrong(cfg, circle):
    imu, cmd, gps, org = circle.imu, circle.commands, circle.gps, circle.origin
    with pytest.raises(CalibrationDataError, match="no AHRS samples"):
        build_em_problem(cfg, [], cmd, gps, org)
    with pytest.raises(CalibrationDataError, match="no actuator commands"):
        build_em_problem(cfg, imu, [], gps, org)
    with pytest.raises(CalibrationDataError, match=r"too short to calibrate: 30\.0 s"):
        build_em_problem(cfg, imu[:3001], cmd, gps, org)
    # a gap splits the run: the longest regular stretch is used, and said
    pb = build_em_problem(cfg, imu[:1000] + imu[1200:], cmd, gps, org, ins="none")
    assert pb.n_steps == len(imu) - 1200
    assert any("longest regular stretch" in n for n in pb.notes)
    with pytest.raises(CalibrationDataError, match="longest regular stretch"):
        build_em_problem(cfg, imu[:5000:2] + imu[5000:], cmd, gps, org)


def test_calibrated_filter_takes_q_and_r(cfg, circle):
    rng = np.random.default_rng(1)
    a = rng.normal(size=(N_X + 4, N_X + 4)) * 1e-4
    Q = a @ a.T
    R = np.diag(np.arange(1, N_MEAS + 1) * 1e-3)
    noise = filter_noise(Q, R)
    assert np.allclose(noise.qd, Q[:N_X, :N_X])
    assert noise.gps_variance_m2 == pytest.approx(0.5 * (7e-3 + 8e-3))
    assert noise.dv_ins_std_mps == pytest.approx(math.sqrt(0.5 * (9e-3 + 10e-3)))
    vd = CalibratedVdnm(cfg, 0.3, noise.qd)
    m, ref = vd.at(1.0), Vdnm(cfg, 0.3).at(1.0)
    assert np.array_equal(m.qd, noise.qd) and np.array_equal(m.phi, ref.phi)
    init = strategy_init(get_scenario("S3", cfg))
    # the compiled step predicts with the calibrated Q_d: from P = 0, one prediction gives P = Q_d
    f0 = calibrated_filter(cfg, init, noise, use_measurements=False, P0=np.zeros((N_X, N_X)))
    imu, cmd = circle.imu, circle.commands
    f0.step_raw(input_row(imu[0], cmd[0], None))
    f0.step_raw(input_row(imu[1], cmd[1], None))
    assert np.allclose(f0.P, noise.qd, rtol=1e-6, atol=1e-11)
    f = calibrated_filter(cfg, init, noise)
    assert np.allclose(f.prm[Prm.R0:Prm.R0 + 6], np.diag(R)[:6])
    assert f.prm[Prm.R_GPS] == pytest.approx(noise.gps_variance_m2)
    assert f.prm[Prm.RD0] == pytest.approx(noise.dv_ins_std_mps**2)
    assert np.array_equal(f.model.qd, noise.qd)
    # without the increment rows the config's increment std stays; bad input is refused by name
    assert filter_noise(Q, R, use_increments=False).dv_ins_std_mps is None
    assert filter_noise(Q[:N_X, :N_X], R[:6, :6]).gps_variance_m2 is None
    # rows a calibration does not name keep the config's values
    part = filter_noise(Q, np.diag([2e-5, 4e-6]), ["r_gyro", "psi_ahrs"])
    assert part.gps_variance_m2 is None and part.dv_ins_std_mps is None
    fp = calibrated_filter(cfg, init, part)
    sheet = np.diag(data_sheet_r(cfg))
    assert np.allclose(fp.prm[Prm.R0:Prm.R0 + 6], [sheet[0], sheet[1], 2e-5, sheet[3], sheet[4], 4e-6])
    assert fp.prm[Prm.R_GPS] == pytest.approx(cfg.nav.gps_variance_m2)
    with pytest.raises(ValueError, match="rows the filter does not know: bogus"):
        filter_noise(Q, R[:2, :2], ["r_gyro", "bogus"])
    with pytest.raises(ValueError, match="names a row twice"):
        filter_noise(Q, R[:2, :2], ["r_gyro", "r_gyro"])
    with pytest.raises(ValueError, match="non-positive"):
        filter_noise(Q, np.zeros((N_MEAS, N_MEAS)))
