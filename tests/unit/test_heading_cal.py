"""The AHRS heading deviation curve (app/nav/heading_cal.py): the turn fit, its standard errors, the
correction of a sample, the file.

GIVEN synthetic turns with the sensor model's compass errors (a deviation curve, a 0.3 deg / 300 s Gauss-Markov
term, 0.1 deg white) and gyro errors (18 deg/h / 300 s bias, 0.03 deg/s/sqrt(Hz) white), WHEN B..E are
fitted compass against gyro, THEN they come out within their standard errors (z-scores over a Monte
Carlo of the size of a normal distribution's), and a heading that never turns is refused, saying why.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from app.nav.heading_cal import (
    DeviationCurve,
    HeadingCalError,
    TurnAccumulator,
    basis,
    correct_imu,
    fit_turn,
    format_heading_cal,
    parse_heading_cal,
)
from drivers.vocab.messages import ImuSample

pytestmark = pytest.mark.portable  # numbers against references and each other (make test-portable)

DEG = math.pi / 180.0


def _gm(rng: np.random.Generator, n: int, dt: float, tau: float, std: float) -> np.ndarray:
    a = math.exp(-dt / tau)
    b = std * math.sqrt(1.0 - a * a)
    out = np.empty(n)
    x = std * rng.standard_normal()
    w = rng.standard_normal(n)
    for i in range(n):
        out[i] = x
        x = a * x + b * w[i]
    return out


def synthetic_turn(rng: np.random.Generator, coeffs_rad: np.ndarray, *, duration_s: float = 600.0,
                   rate_hz: float = 20.0, period_s: float = 95.0) -> tuple[np.ndarray, ...]:
    """Binned (t, compass unwrapped, gyro heading) of a steady turn with the sensor model's errors."""
    dt = 1.0 / rate_hz
    n = int(duration_s * rate_hz)
    t = np.arange(n) * dt
    omega = 2 * math.pi / period_s
    psi = 0.3 + omega * t
    bias = _gm(rng, n, dt, 300.0, 18.0 / 3600.0 * DEG)
    gyro = omega + bias + 0.03 * DEG * math.sqrt(rate_hz) * rng.standard_normal(n)
    compass = psi + basis(psi) @ coeffs_rad + _gm(rng, n, dt, 300.0, 0.3 * DEG) + 0.1 * DEG * rng.standard_normal(n)
    acc = TurnAccumulator()
    for k in range(n):
        acc.add(ImuSample(t_s=float(t[k]), quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0,
                          heading_rad=float((compass[k] + math.pi) % (2 * math.pi) - math.pi),
                          gyro_frd_radps=(0.0, 0.0, float(gyro[k])), accel_frd_mps2=(0.0, 0.0, -9.81)))
    return acc.arrays()


def test_b_to_e_come_out_within_their_standard_errors_over_a_monte_carlo() -> None:
    rng = np.random.default_rng(20261218)
    z = []
    for _ in range(24):
        c = np.array([0.5, 1.0, 1.0, 0.5, 0.5]) * rng.standard_normal(5) * 0.8 * DEG
        fit = fit_turn(*synthetic_turn(rng, c))
        assert fit.turns > 6.0
        got = np.array(fit.curve.coeffs_rad)
        se = np.array(fit.curve.se_rad)
        assert fit.curve.identified == (False, True, True, True, True)
        assert np.all(se[1:] < 0.08 * DEG), se  # a 10-minute circle: hundredths of a degree
        z.extend(((got[1:] - c[1:]) / se[1:]).tolist())
    z_arr = np.array(z)
    # honest standard errors: the z-scores' spread near 1 (Newey-West on 1 s bins), no gross miss.
    # Seeded: one outcome per build, so no false failures, only a margin against another machine's last bits:
    # z sd 1.27 (band 0.6-1.6), 1 of 96 beyond 3.5 (3 would fail), mean +0.07 (allowed 0.4), largest se 0.041 deg
    # (allowed 0.08). The 1.27 says the fit's standard errors are somewhat small even on 10-minute circles; on the
    # SITL's 240 s circles far more (tests/system/circle_fit_mc.py)
    assert 0.6 < float(np.std(z_arr)) < 1.6, np.std(z_arr)
    assert float(np.mean(np.abs(z_arr) > 3.5)) < 0.03
    assert abs(float(np.mean(z_arr))) < 0.4


def test_the_residual_after_the_curve_is_the_compass_noise_alone() -> None:
    rng = np.random.default_rng(7)
    c = np.array([0.0, 1.2, -0.8, 0.4, 0.3]) * DEG
    fit = fit_turn(*synthetic_turn(rng, c))
    before = float(np.std(fit.residual_before_rad))
    after = float(np.std(fit.residual_after_rad))
    assert before > 0.8 * DEG  # the curve's RMS over B..E is 1.1 deg
    assert after < 0.15 * DEG  # the white 0.1 deg, averaged over the bins, and what the spline left


def test_a_heading_that_does_not_turn_is_refused_saying_how_much_it_turned() -> None:
    t = np.arange(600.0)
    with pytest.raises(HeadingCalError, match=r"covers 0\.00 turns.*at least 1\.5 turns"):
        fit_turn(t, np.full_like(t, 0.3), np.zeros_like(t))


def test_the_corrected_sample_keeps_roll_and_pitch_and_its_quaternion_agrees_with_its_heading() -> None:
    curve = DeviationCurve(coeffs_rad=(0.01, 0.02, -0.015, 0.005, 0.004), identified=(True,) * 5)
    roll, pitch, yaw = 0.1, -0.05, 2.0
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    q = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
         cr * cp * sy - sr * sp * cy)
    imu = ImuSample(t_s=1.0, quat_wxyz=q, roll_rad=roll, pitch_rad=pitch, heading_rad=yaw,
                    gyro_frd_radps=(0.0, 0.0, 0.0), accel_frd_mps2=(0.0, 0.0, -9.81))
    out = correct_imu(imu, curve)
    psi = out.heading_rad
    # the true heading: psi + d(psi) is what the compass read
    assert psi + curve.deviation_rad(psi) == pytest.approx(yaw, abs=1e-9)
    w, x, y, z = out.quat_wxyz
    assert math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)) == pytest.approx(psi, abs=1e-12)
    assert math.asin(2 * (w * y - z * x)) == pytest.approx(pitch, abs=1e-12)
    assert math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)) == pytest.approx(roll, abs=1e-12)
    assert out.roll_rad == roll and out.pitch_rad == pitch
    # AND every other field of the sample is kept (each set apart from its default), the corrected two replaced
    full = dataclasses.replace(imu, free_accel_ned_mps2=(0.1, 0.2, 0.3), mag_frd=(0.4, 0.5, 0.6), status_word=7,
                               packet_counter=9, sample_time_fine=11)
    assert correct_imu(full, curve) == dataclasses.replace(full, heading_rad=out.heading_rad, quat_wxyz=out.quat_wxyz)
    assert {f.name for f in dataclasses.fields(ImuSample)} == {
        "t_s", "quat_wxyz", "roll_rad", "pitch_rad", "heading_rad", "gyro_frd_radps", "accel_frd_mps2",
        "free_accel_ned_mps2", "mag_frd", "status_word", "packet_counter", "sample_time_fine"}, \
        "a new ImuSample field: correct_imu must pass it on"


def test_the_inverse_holds_all_round_the_compass() -> None:
    curve = DeviationCurve(coeffs_rad=(0.02, 0.03, -0.03, 0.01, -0.01), identified=(True,) * 5)
    for psi_m in np.linspace(-math.pi, math.pi, 73):
        psi = curve.true_heading_rad(float(psi_m))
        assert psi + curve.deviation_rad(psi) == pytest.approx(psi_m, abs=1e-7)


def test_a_later_manoeuvre_replaces_only_the_terms_it_identified() -> None:
    box = DeviationCurve(coeffs_rad=(0.004, 0.0, 0.0, 0.0, 0.0), se_rad=(0.001,) + (math.inf,) * 4,
                         identified=(True, False, False, False, False), sources=("compass box", "", "", "", ""))
    turn = DeviationCurve(coeffs_rad=(0.0, 0.01, 0.02, 0.003, 0.004), se_rad=(math.inf, 1e-4, 1e-4, 1e-4, 1e-4),
                          identified=(False, True, True, True, True), sources=("",) + ("circle (gyro)",) * 4)
    m = box.merged(turn)
    assert m.coeffs_rad == (0.004, 0.01, 0.02, 0.003, 0.004)
    assert m.identified == (True,) * 5
    assert m.sources[0] == "compass box" and m.sources[1] == "circle (gyro)"


def test_the_file_round_trips_and_a_bad_one_is_refused_naming_the_key() -> None:
    curve = DeviationCurve(coeffs_rad=(0.0, 0.011, -0.012, 0.002, 0.003), se_rad=(math.inf, 3e-4, 3e-4, 4e-4, 4e-4),
                           identified=(False, True, True, True, True), sources=("",) + ("circle (gyro)",) * 4,
                           residual_rms_rad=0.0017, n_samples=600, source_log="run.tlog", date="2026-12-18T05:00:00Z")
    text = format_heading_cal(curve)
    back = parse_heading_cal(text)
    assert back.identified == curve.identified
    assert np.allclose(back.coeffs_rad, curve.coeffs_rad, rtol=1e-12, atol=0.0)
    assert np.allclose(back.se_rad[1:], curve.se_rad[1:], rtol=1e-12)
    assert back.source_log == "run.tlog"
    with pytest.raises(HeadingCalError, match=r"terms\.B\.value_deg = 45\.0, allowed \[-20, 20\] deg"):
        parse_heading_cal(text.replace(f"value_deg = {math.degrees(0.011)!r}", "value_deg = 45.0", 1))
    with pytest.raises(HeadingCalError, match="format"):
        parse_heading_cal(text.replace("hrc-auv-heading-calibration", "something-else"))
    with pytest.raises(HeadingCalError, match=r"\[terms\.C\] needs identified"):
        parse_heading_cal(text.replace("[terms.C]\nidentified = true", "[terms.C]\nidentified = 1"))
    with pytest.raises(HeadingCalError, match="not valid TOML"):
        parse_heading_cal("format = ")


def _box(rng: np.random.Generator, a_rad: float, headings_deg: tuple[float, ...], *, leg_s: int = 200,
         vc: tuple[float, float] = (0.1, 0.15)) -> tuple[np.ndarray, ...]:
    """1 Hz fixes on straight legs: the GPS velocity of a vehicle whose compass (B..E corrected) reads A high."""
    rows = []
    t = 0.0
    for h in headings_deg:
        for _ in range(leg_s):
            psi = math.radians(h) + 0.002 * rng.standard_normal()  # the heading hold's wander
            u = 1.9
            vn = u * math.cos(psi) + vc[0] + 0.05 * rng.standard_normal()
            ve = u * math.sin(psi) + vc[1] + 0.05 * rng.standard_normal()
            rows.append((t, psi + a_rad, u * 1.02, 0.0, vn, ve, 0.0))  # the model's speed 2 % high
            t += 1.0
        for _ in range(120):  # the turn to the next leg
            rows.append((t, math.nan, u, 0.0, math.nan, math.nan, 0.02))
            t += 1.0
    return tuple(np.array(c) for c in zip(*rows, strict=True))


def test_a_comes_out_of_a_compass_box_with_the_current_and_the_speed_scale_beside_it() -> None:
    from app.nav.heading_cal import fit_legs, straight_legs

    rng = np.random.default_rng(3)
    t, psi, u, v, vn, ve, rate = _box(rng, math.radians(0.4), (0.0, 90.0, 180.0, 270.0))
    legs = straight_legs(t, rate, max_rate_radps=0.005, min_leg_s=60.0)
    assert len(legs) == 4
    fit = fit_legs(t, psi, u, v, vn, ve, legs)
    a, se = fit.curve.coeffs_rad[0], fit.curve.se_rad[0]
    assert fit.curve.identified == (True, False, False, False, False)
    assert se < math.radians(0.15)
    assert abs(a - math.radians(0.4)) < 4 * se
    assert fit.current_north_mps == pytest.approx(0.1, abs=0.01)
    assert fit.current_east_mps == pytest.approx(0.15, abs=0.01)
    assert fit.speed_scale == pytest.approx(-0.02, abs=0.005)


def test_parallel_legs_cannot_tell_a_from_the_current_and_say_so() -> None:
    from app.nav.heading_cal import fit_legs, straight_legs

    rng = np.random.default_rng(4)
    t, psi, u, v, vn, ve, rate = _box(rng, 0.0, (10.0, 190.0))
    legs = straight_legs(t, rate, max_rate_radps=0.005, min_leg_s=60.0)
    with pytest.raises(HeadingCalError, match="within 0 deg of parallel"):
        fit_legs(t, psi, u, v, vn, ve, legs)


def test_one_heading_gives_a_against_a_known_current_and_the_current_s_error_reads_as_a() -> None:
    from app.nav.heading_cal import fit_leg_rows

    # GIVEN a single 300 s straight leg to the north (a transit), the compass 0.4 deg high, the current 0.2 m/s
    # across the track
    rng = np.random.default_rng(5)
    t, psi, u, v, vn, ve, rate = _box(rng, math.radians(0.4), (0.0,), leg_s=300, vc=(0.0, 0.2))
    rows = np.column_stack((t, psi, u, v, vn, ve, rate)).ravel()
    kw = {"max_rate_radps": 0.005, "min_leg_s": 60.0}
    # THEN without the current the fit refuses (one heading cannot tell A from the current across it) ...
    with pytest.raises(HeadingCalError, match="of parallel"):
        fit_leg_rows(rows, 7, **kw)
    # ... and with it exact, A comes out to the GPS velocity's white noise: 0.05 m/s a fix across the track over
    # the leg's 280 fixes after its settling, 0.05 / (1.9 sqrt(280)) rad = 0.09 deg; 4 of those: a false failure
    # 6e-5 of the time for a draw (seeded: 0.352 deg, 0.05 off). The Newey-West std error at the fit's 300-fix lag
    # says 0.031 deg: a lag as long as the leg takes most of the residual's own sum out (biased low)
    fit, n_legs = fit_leg_rows(rows, 7, current_ne_mps=(0.0, 0.2), **kw)
    a, se = fit.curve.coeffs_rad[0], fit.curve.se_rad[0]
    white = 0.05 / (1.9 * math.sqrt(fit.n_fixes / 2))
    assert n_legs == 1 and fit.curve.identified == (True, False, False, False, False)
    assert 0.0 < se < white
    assert abs(a - math.radians(0.4)) < 4 * white
    assert fit.speed_scale == pytest.approx(-0.02, abs=0.005)  # the model's 2 % along the track is the scale's
    # WHEN the current given is 0.01 m/s too strong across the track (east, the leg north), with that std error
    off, _ = fit_leg_rows(rows, 7, current_ne_mps=(0.0, 0.21), current_cov_m2ps2=np.diag([1e-4, 1e-4]), **kw)
    # THEN A moves by dc / u (0.30 deg), and its std error says so: the current's 0.01 m/s carried through the fit
    moved = off.curve.coeffs_rad[0] - a
    assert moved == pytest.approx(0.01 / 1.9, rel=0.05)
    assert off.curve.se_rad[0] == pytest.approx(math.hypot(se, 0.01 / 1.9), rel=0.05)
    # while the current along the track goes into the speed scale, not into A
    along, _ = fit_leg_rows(rows, 7, current_ne_mps=(0.01, 0.2), **kw)
    assert along.curve.coeffs_rad[0] == pytest.approx(a, abs=math.radians(0.01))
