"""Sensor models of sim/sensors.py (docs/mathematics.md): densities, biases, deviation curve, GPS, depth, seeds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import welch

from app.config import SensorsConfig, load_config, replace
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ssa
from sim.sensors import Ahrs, DepthSensor, Gps, SensorSuite, deviation_rms
from sim.truth import TruthSample

DEG = math.pi / 180.0
G = 9.81
DT = 0.01
ORIGIN = Origin(23.15, -82.36)


def sensors_cfg(overrides: dict | None = None) -> SensorsConfig:
    cfg = load_config()
    if overrides:
        cfg = replace(cfg, {"sensors": overrides})
    return cfg.sensors


def truth(t_s: float = 0.0, *, heading_rad: float = 0.0, roll_rad: float = 0.0, pitch_rad: float = 0.0,
          down_m: float = 0.0, north_m: float = 0.0, east_m: float = 0.0, wave_heading_rad: float = 0.0,
          vel_ned: tuple[float, float, float] = (0.0, 0.0, 0.0),
          accel_ned: tuple[float, float, float] = (0.0, 0.0, 0.0),
          rates: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> TruthSample:
    """A truth sample; the defaults are a level vehicle at rest at the surface, heading north."""
    return TruthSample(
        t_s=t_s, north_m=north_m, east_m=east_m, down_m=down_m, roll_rad=roll_rad, pitch_rad=pitch_rad,
        heading_rad=heading_rad, vel_ned_mps=np.array(vel_ned, dtype=float),
        accel_ned_mps2=np.array(accel_ned, dtype=float), gyro_frd_radps=np.array(rates, dtype=float),
        nu_r_mps=np.zeros(3), current_ned_mps=np.zeros(3), wave_heading_rad=wave_heading_rad,
        rudder_rad=0.0, stern_plane_rad=0.0, rpm=0.0,
    )


def rot_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Body FRD to NED, an implementation independent of the one in sim/sensors.py."""
    def rx(a: float) -> np.ndarray:
        return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])

    def ry(a: float) -> np.ndarray:
        return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])

    def rz(a: float) -> np.ndarray:
        return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])

    return rz(yaw) @ ry(pitch) @ rx(roll)


def quat_to_rot(q: tuple[float, float, float, float]) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
    ])


def allan_dev(y: np.ndarray, tau0_s: float, m: int) -> np.ndarray:
    """Overlapping Allan deviation of rate samples ``y`` (rows: time) at ``tau = m tau0``, per column."""
    y = y.reshape(len(y), -1)
    theta = np.concatenate((np.zeros((1, y.shape[1])), np.cumsum(y, axis=0) * tau0_s))
    d = theta[2 * m:] - 2.0 * theta[m:-m] + theta[:-2 * m]
    tau = m * tau0_s
    return np.sqrt(np.sum(d**2, axis=0) / (2.0 * tau**2 * (len(theta) - 2 * m)))


def gauss_markov_avar(std: float, t_c: float, tau: np.ndarray) -> np.ndarray:
    """Allan variance of a first-order Gauss-Markov rate of stationary std and correlation time t_c."""
    x = tau / t_c
    return std**2 * t_c**2 / tau**2 * (2.0 * x - 3.0 + 4.0 * np.exp(-x) - np.exp(-2.0 * x))


def sample_variance_sd(autocov: np.ndarray, n: int) -> float:
    """Std of the zero-mean sample variance of n samples of a stationary Gaussian sequence."""
    k = np.arange(1, len(autocov))
    return math.sqrt(2.0 * (n * autocov[0] ** 2 + 2.0 * np.sum((n - k) * autocov[1:] ** 2))) / n


# --------------------------------------------------------------------------------------------------
# AHRS
# --------------------------------------------------------------------------------------------------


def test_level_vehicle_at_rest_reads_minus_g_in_frd() -> None:
    cfg = sensors_cfg()
    ahrs = Ahrs(cfg.ahrs, np.random.default_rng(1), DT)
    n = 2000
    acc = np.array([ahrs.sample(truth(k * DT)).accel_frd_mps2 for k in range(n)])
    # within the noise: turn-on bias (3 mg) + in-run bias (15 ug) + white averaged over n samples
    sd = math.sqrt((3e-3 * G) ** 2 + (15e-6 * G) ** 2 + (60e-6 * G * 10.0) ** 2 / n)
    np.testing.assert_allclose(acc.mean(axis=0), [0.0, 0.0, -G], atol=4.0 * sd)
    # without the turn-on bias the reading is [0, 0, -g] to the white noise and the in-run bias
    quiet = Ahrs(sensors_cfg({"ahrs": {"accel_turn_on_bias_mg": 0.0}}).ahrs, np.random.default_rng(1), DT)
    acc = np.array([quiet.sample(truth(k * DT)).accel_frd_mps2 for k in range(n)])
    sd = math.sqrt((15e-6 * G) ** 2 + (60e-6 * G * 10.0) ** 2 / n)
    np.testing.assert_allclose(acc.mean(axis=0), [0.0, 0.0, -G], atol=4.0 * sd)


@pytest.mark.portable  # bit for bit, one build
def test_sample_adds_exactly_the_drawn_errors_to_the_true_physics() -> None:
    cfg = sensors_cfg()
    drawn = Ahrs(cfg.ahrs, np.random.default_rng(21), DT)
    ahrs = Ahrs(cfg.ahrs, np.random.default_rng(21), DT)
    n = 5000  # crosses a block boundary
    err = drawn.draw_errors(n)
    rng = np.random.default_rng(0)
    for k in range(n):
        roll, pitch, yaw = rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-math.pi, math.pi)
        a_ned = rng.normal(0.0, 0.5, 3)
        rates = rng.normal(0.0, 0.1, 3)
        wave = rng.normal(0.0, 0.003)
        ts = truth(k * DT, roll_rad=roll, pitch_rad=pitch, heading_rad=yaw, accel_ned=tuple(a_ned),
                   rates=tuple(rates), wave_heading_rad=wave)
        s = ahrs.sample(ts)
        f_true = rot_zyx(roll, pitch, yaw).T @ (a_ned - np.array([0.0, 0.0, G]))
        np.testing.assert_allclose(s.accel_frd_mps2, f_true + err.accel_mps2[k], atol=1e-12)
        np.testing.assert_allclose(s.gyro_frd_radps, rates + err.gyro_radps[k], atol=1e-15)
        assert s.roll_rad == pytest.approx(roll + err.attitude_rad[k, 0], abs=1e-15)
        assert s.pitch_rad == pytest.approx(pitch + err.attitude_rad[k, 1], abs=1e-15)
        want_h = yaw + wave + ahrs.heading_deviation_rad(yaw) + err.heading_rad[k]
        assert ssa(s.heading_rad - want_h) == pytest.approx(0.0, abs=1e-12)
        assert -math.pi <= s.heading_rad < math.pi


def test_quaternion_free_acceleration_and_magnetic_field_follow_the_ahrs_attitude() -> None:
    cfg = sensors_cfg()
    ahrs = Ahrs(cfg.ahrs, np.random.default_rng(2), DT)
    inc, dec = math.radians(cfg.ahrs.mag_inclination_deg), math.radians(cfg.ahrs.mag_declination_deg)
    m_ned = np.array([math.cos(inc) * math.cos(dec), math.cos(inc) * math.sin(dec), math.sin(inc)])
    rng = np.random.default_rng(3)
    for k in range(500):
        ts = truth(k * DT, roll_rad=rng.uniform(-1, 1), pitch_rad=rng.uniform(-1.2, 1.2),
                   heading_rad=rng.uniform(-math.pi, math.pi), accel_ned=tuple(rng.normal(0, 1, 3)))
        s = ahrs.sample(ts)
        assert np.linalg.norm(s.quat_wxyz) == pytest.approx(1.0, abs=1e-12)
        r = quat_to_rot(s.quat_wxyz)
        np.testing.assert_allclose(r, rot_zyx(s.roll_rad, s.pitch_rad, s.heading_rad), atol=1e-12)
        np.testing.assert_allclose(s.free_accel_ned_mps2, r @ np.array(s.accel_frd_mps2) + [0, 0, G], atol=1e-12)
        np.testing.assert_allclose(s.mag_frd, r.T @ m_ned, atol=1e-12)
        assert np.linalg.norm(s.mag_frd) == pytest.approx(1.0, abs=1e-12)


def test_gyro_and_accelerometer_noise_density_from_psd_and_allan_deviation() -> None:
    cfg = sensors_cfg()
    ahrs = Ahrs(cfg.ahrs, np.random.default_rng(4), DT)
    err = ahrs.draw_errors(360_000)  # one hour of a static run at 100 Hz (the errors are all a static AHRS adds)
    f, p_gyro = welch(err.gyro_radps, fs=1.0 / DT, nperseg=4096, axis=0)
    _, p_acc = welch(err.accel_mps2, fs=1.0 / DT, nperseg=4096, axis=0)
    band = (f > 1.0) & (f < 40.0)  # above the bias processes' corner, below Nyquist
    # one-sided PSD of a white noise of density N is 2 N^2 (Allan convention, module docstring)
    gyro_nd = np.sqrt(np.median(p_gyro[band], axis=0) / 2.0) / DEG
    acc_nd = np.sqrt(np.median(p_acc[band], axis=0) / 2.0) / (1e-6 * G)
    # seeded: measured over configured, per axis (rel 0.2 allowed)
    np.testing.assert_allclose(gyro_nd, cfg.ahrs.gyro_noise_degps_rthz, rtol=0.2)  # 1.000, 0.997, 0.999
    np.testing.assert_allclose(acc_nd, cfg.ahrs.accel_noise_ug_rthz, rtol=0.2)  # 0.998, 0.999, 0.997
    # Allan deviation at tau = 1 s equals the density (gyro 0.990, 1.003, 1.016; accelerometer 0.981, 0.995, 0.995)
    np.testing.assert_allclose(allan_dev(err.gyro_radps, DT, 100) / DEG, cfg.ahrs.gyro_noise_degps_rthz, rtol=0.2)
    np.testing.assert_allclose(allan_dev(err.accel_mps2, DT, 100) / (1e-6 * G), cfg.ahrs.accel_noise_ug_rthz,
                               rtol=0.2)


def test_gyro_bias_instability_follows_the_gauss_markov_allan_curve() -> None:
    cfg = sensors_cfg().ahrs
    n_rate = cfg.gyro_noise_degps_rthz * DEG
    sigma_b = cfg.gyro_bias_instability_degph * DEG / 3600.0
    taus = np.array([1.0, 10.0, 100.0, 300.0, 600.0])
    runs, chunks = 8, 12  # 8 runs of 2 h (12 x 10 min), 3 axes each, kept as 1 s means
    adev2 = np.zeros(len(taus))
    bias_var = 0.0
    for seed in range(runs):
        ahrs = Ahrs(cfg, np.random.default_rng(100 + seed), DT)
        means, biases = [], []
        for _ in range(chunks):
            e = ahrs.draw_errors(60_000)
            means.append(e.gyro_radps.reshape(-1, 100, 3).mean(axis=1))
            biases.append(e.gyro_bias_radps[::100])
        y = np.concatenate(means)
        adev2 += np.array([np.mean(allan_dev(y, 1.0, int(t)) ** 2) for t in taus]) / runs
        bias_var += float(np.mean(np.concatenate(biases) ** 2)) / runs
    theory = np.sqrt(n_rate**2 / taus + gauss_markov_avar(sigma_b, cfg.gyro_bias_time_s, taus))
    np.testing.assert_allclose(np.sqrt(adev2), theory, rtol=0.2)  # seeded: 1.003, 1.002, 0.984, 0.980, 0.982 of it
    # the in-run bias itself has the configured std, and the Allan floor is of that order (0.62 sigma_b
    # for a Gauss-Markov bias: the "bias instability" a data sheet would quote)
    assert math.sqrt(bias_var) == pytest.approx(sigma_b, rel=0.2)  # seeded: 0.978 of it
    floor = float(np.sqrt(adev2[-2:]).min())
    assert 0.5 * sigma_b < floor < 1.0 * sigma_b  # 0.652 sigma_b


def test_accelerometer_biases_and_attitude_and_heading_errors_have_their_configured_size() -> None:
    cfg = sensors_cfg().ahrs
    # turn-on bias: one draw per run and axis, over 300 runs (std of the estimate 2.4 %)
    turn_on = np.array([Ahrs(cfg, np.random.default_rng(1000 + s), DT).accel_turn_on_bias_mps2 for s in range(300)])
    assert turn_on.std() == pytest.approx(cfg.accel_turn_on_bias_mg * 1e-3 * G, rel=0.2)  # seeded: 0.985 of it
    # the Gauss-Markov terms are discretised exactly, so an AHRS stepped at 2 Hz has their statistics:
    # 2 runs of 100 h give 2400 correlation times of the slowest (300 s) term, its std to about 1.5 %
    slow = replace(load_config(), {"sensors": {"ahrs": {"rate_hz": 2.0}}}).sensors.ahrs
    acc_bias, rp, h_gm, h_total = [], [], [], []
    for seed in range(2):
        ahrs = Ahrs(slow, np.random.default_rng(200 + seed), 0.5)
        for _ in range(4):
            e = ahrs.draw_errors(180_000)
            acc_bias.append(e.accel_bias_mps2)
            rp.append(e.attitude_rad)
            h_gm.append(e.heading_gm_rad)
            h_total.append(e.heading_rad)
    rms = lambda x: float(np.sqrt(np.mean(np.concatenate(x) ** 2)))  # noqa: E731
    assert rms(acc_bias) == pytest.approx(cfg.accel_bias_instability_ug * 1e-6 * G, rel=0.2)  # seeded: 1.003 of it
    assert rms(rp) == pytest.approx(cfg.roll_pitch_error_deg * DEG, rel=0.2)  # 0.998
    assert rms(h_gm) == pytest.approx(cfg.heading_gm_rms_deg * DEG, rel=0.2)  # 0.989
    want_total = math.hypot(cfg.heading_gm_rms_deg, cfg.heading_white_deg) * DEG
    assert rms(h_total) == pytest.approx(want_total, rel=0.2)  # 0.991


def test_heading_deviation_curve_has_the_configured_rms_over_headings_and_differs_per_run() -> None:
    # GIVEN an AHRS whose only heading error is its deviation curve
    cfg = sensors_cfg({"ahrs": {"heading_gm_rms_deg": 0.0, "heading_white_deg": 0.0,
                                "roll_pitch_error_deg": 0.0}}).ahrs
    headings = np.linspace(-math.pi, math.pi, 720, endpoint=False)
    curves = []
    for seed in range(20):
        ahrs = Ahrs(cfg, np.random.default_rng(seed), DT)
        # WHEN it turns through every heading
        err = np.array([ssa(ahrs.sample(truth(k * DT, heading_rad=h)).heading_rad - h)
                        for k, h in enumerate(headings)])
        # THEN the error's RMS over headings is the configured figure, and it is not a constant offset
        assert math.sqrt(np.mean(err**2)) / DEG == pytest.approx(cfg.heading_deviation_rms_deg, rel=1e-9)
        assert deviation_rms(ahrs.deviation_coeffs_rad) / DEG == pytest.approx(cfg.heading_deviation_rms_deg)
        assert np.ptp(err) > 0.5 * DEG
        curves.append(err)
    assert len({c.tobytes() for c in curves}) == 20


def test_wave_heading_reaches_the_ahrs_heading() -> None:
    cfg = sensors_cfg().ahrs
    a, b = Ahrs(cfg, np.random.default_rng(8), DT), Ahrs(cfg, np.random.default_rng(8), DT)
    for k in range(100):
        calm = a.sample(truth(k * DT, heading_rad=1.0))
        wavy = b.sample(truth(k * DT, heading_rad=1.0, wave_heading_rad=0.01))
        assert wavy.heading_rad - calm.heading_rad == pytest.approx(0.01, abs=1e-12)
        assert wavy.roll_rad == calm.roll_rad


def test_counters_and_sample_time_fine_wrap() -> None:
    cfg = sensors_cfg().ahrs
    ahrs = Ahrs(cfg, np.random.default_rng(1), DT, sample_time_fine_start=2**32 - 150)
    s = [ahrs.sample(truth(k * DT)) for k in range(3)]
    assert [x.packet_counter for x in s] == [0, 1, 2]
    assert [x.sample_time_fine for x in s] == [2**32 - 150, 2**32 - 50, 50]
    assert all(x.status_word & 0x03 == 0x03 for x in s)
    assert [x.t_s for x in s] == [0.0, DT, 2 * DT]


def test_ahrs_refuses_a_rate_that_is_not_the_plant_step() -> None:
    with pytest.raises(ValueError, match=r"rate_hz = 100.0 Hz does not match the plant step dt_s = 0.005 s"):
        Ahrs(sensors_cfg().ahrs, np.random.default_rng(1), 0.005)


@pytest.mark.portable  # bit for bit, one build
def test_error_stream_does_not_depend_on_how_it_is_cut() -> None:
    cfg = sensors_cfg().ahrs
    whole = Ahrs(cfg, np.random.default_rng(6), DT).draw_errors(4000)
    cut = Ahrs(cfg, np.random.default_rng(6), DT)
    parts = [cut.draw_errors(1000), cut.draw_errors(3000)]
    np.testing.assert_array_equal(whole.gyro_radps, np.concatenate([p.gyro_radps for p in parts]))
    np.testing.assert_array_equal(whole.heading_rad, np.concatenate([p.heading_rad for p in parts]))


# --------------------------------------------------------------------------------------------------
# GPS and depth
# --------------------------------------------------------------------------------------------------


def test_gps_error_has_the_paper_variance_and_the_configured_split() -> None:
    cfg = sensors_cfg().gps
    gps = Gps(cfg, np.random.default_rng(12), ORIGIN)
    n = 40 * 3600  # 40 h of fixes at 1 Hz (called at the fix rate: the schedule only needs t_s to cross)
    err = np.empty((n, 2))
    for k in range(n):
        fix = gps.sample(truth(float(k), north_m=100.0, east_m=-50.0))
        assert fix is not None
        dn, de = ORIGIN.to_ned(fix.lat_deg, fix.lon_deg)
        err[k] = dn - 100.0, de + 50.0
    var = cfg.horizontal_variance_m2
    s2_gm, s2_w = var * cfg.correlated_fraction, var * (1.0 - cfg.correlated_fraction)
    a = math.exp(-1.0 / cfg.correlation_time_s)
    gamma = s2_gm * a ** np.arange(2000)
    gamma[0] += s2_w
    # honest tolerance: the sampling spread of the variance of this correlated error, both axes pooled
    sd = sample_variance_sd(gamma, n) / math.sqrt(2.0)
    tol = 4.0 * sd
    assert tol < 0.2 * var  # the test still means something
    per_axis = np.mean(err**2, axis=0)
    assert abs(per_axis.mean() - var) < tol  # seeded: -0.91 sd (4)
    assert np.all(np.abs(per_axis - var) < 4.0 * sample_variance_sd(gamma, n))  # -1.27, -0.02 sd (4)
    # the split: first differences see the white part twice plus the Gauss-Markov step
    dvar = float(np.mean(np.diff(err, axis=0) ** 2))
    assert dvar == pytest.approx(2.0 * (s2_w + s2_gm * (1.0 - a)), rel=0.05)  # seeded: 1.0002 of it


def test_gps_fixes_at_its_rate_only_near_the_surface() -> None:
    cfg = sensors_cfg().gps
    gps = Gps(cfg, np.random.default_rng(1), ORIGIN)
    # surface for 60 s, dive to 0.31 m for 60 s, back at 0.29 m for 60 s, called at every plant step
    got: list[float] = []
    for k in range(18_000):
        t = k * DT
        depth = 0.31 if 60.0 <= t < 120.0 else 0.29
        fix = gps.sample(truth(t, down_m=depth))
        if fix is not None:
            got.append(t)
    want = [float(s) for s in range(180) if not 60 <= s < 120]
    np.testing.assert_allclose(got, want, atol=1e-9)
    submerged = Gps(cfg, np.random.default_rng(1), ORIGIN)
    assert all(submerged.sample(truth(k * DT, down_m=1.0)) is None for k in range(10_000))


def test_gps_fix_fields() -> None:
    cfg = sensors_cfg().gps
    gps = Gps(cfg, np.random.default_rng(2), ORIGIN)
    speeds, courses = [], []
    for k in range(2000):
        t = 100.0 + k
        fix = gps.sample(truth(t, north_m=300.0, east_m=400.0, vel_ned=(1.0, 1.0, 0.05)))
        assert fix is not None and fix.valid
        dn, de = ORIGIN.to_ned(fix.lat_deg, fix.lon_deg)
        assert math.hypot(dn - 300.0, de - 400.0) < 20.0
        assert fix.utc_time_s == pytest.approx((cfg.utc_start_s + t) % 86400.0)
        assert (fix.num_sats, fix.hdop, fix.fix_quality, fix.t_s) == (cfg.num_sats, cfg.hdop, 1, t)
        speeds.append(fix.speed_mps)
        courses.append(fix.course_deg)
    assert np.mean(speeds) == pytest.approx(math.sqrt(2.0), abs=0.01)
    assert np.mean(courses) == pytest.approx(45.0, abs=0.2)
    assert np.std(speeds) == pytest.approx(cfg.velocity_noise_mps, rel=0.2)  # seeded: 0.975 of it


def test_depth_sensor_rate_and_noise() -> None:
    cfg = sensors_cfg().depth
    sensor = DepthSensor(cfg, np.random.default_rng(3))
    samples = [sensor.sample(truth(k * DT, down_m=2.0)) for k in range(20_000)]
    got = [s for s in samples if s is not None]
    assert len(got) == 20_000 * DT * cfg.rate_hz
    assert [s.t_s for s in got[:3]] == pytest.approx([0.0, 0.1, 0.2])
    z = np.array([s.depth_m for s in got]) - 2.0
    assert z.std() == pytest.approx(cfg.noise_m, rel=0.1)  # seeded: 0.983 of it
    assert abs(z.mean()) < 4.0 * cfg.noise_m / math.sqrt(len(z))  # seeded: 0.78 of its sd


# --------------------------------------------------------------------------------------------------
# One seed, one run
# --------------------------------------------------------------------------------------------------


def test_same_seed_same_samples_different_seed_differs() -> None:
    cfg = sensors_cfg()

    def run(seed: int) -> list:
        suite = SensorSuite(cfg, np.random.default_rng(seed), DT, ORIGIN)
        out = []
        for k in range(5000):
            ts = truth(k * DT, heading_rad=0.001 * k, down_m=0.1, vel_ned=(1.9, 0.0, 0.0),
                       north_m=1.9 * k * DT)
            out.append(suite.sample(ts))
        return out

    a, b, c = run(7), run(7), run(8)
    assert a == b
    imu_a = np.array([s[0].gyro_frd_radps for s in a])
    imu_c = np.array([s[0].gyro_frd_radps for s in c])
    assert not np.any(imu_a == imu_c)
    assert [s[1] for s in a if s[1]] != [s[1] for s in c if s[1]]
    assert [s[2] for s in a if s[2]] != [s[2] for s in c if s[2]]
