"""Strapdown INS (app/nav/ins.py): mechanisation against closed forms, feedback reset, refused samples."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.nav.ins import INS_ANCHORED, INS_GAP, INS_OK, INS_REJECTED, StrapdownIns
from drivers.vocab.messages import ImuSample

pytestmark = pytest.mark.portable  # numbers against references and each other (make test-portable)

G = 9.81


def rot(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def sample(t: float, acc_ned: np.ndarray, roll: float = 0.0, pitch: float = 0.0, heading: float = 0.0) -> ImuSample:
    """The AHRS sample of a vehicle with kinematic acceleration ``acc_ned``: f_b = R^T (a - g_n)."""
    f = rot(roll, pitch, heading).T @ (np.asarray(acc_ned, float) - np.array([0.0, 0.0, G]))
    return ImuSample(t_s=t, quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=roll, pitch_rad=pitch, heading_rad=heading,
                     gyro_frd_radps=(0.0, 0.0, 0.0), accel_frd_mps2=(float(f[0]), float(f[1]), float(f[2])))


def test_level_at_rest_stays_at_rest() -> None:
    ins = StrapdownIns()
    s = sample(0.0, np.zeros(3))
    assert s.accel_frd_mps2 == pytest.approx((0.0, 0.0, -G))
    for k in range(1000):
        ins.step(sample(k * 0.01, np.zeros(3)))
    assert ins.north_m == pytest.approx(0.0, abs=1e-12)
    assert ins.vel_ned_mps == pytest.approx((0.0, 0.0), abs=1e-12)


@pytest.mark.parametrize(("roll", "pitch", "heading"), [(0.0, 0.0, 0.0), (0.2, -0.1, 1.3), (-0.3, 0.25, -2.9)])
def test_constant_acceleration_closed_form(roll: float, pitch: float, heading: float) -> None:
    # GIVEN a constant NED acceleration seen through any attitude
    a = np.array([0.3, -0.2, 0.05])
    ins = StrapdownIns(north_m=5.0, east_m=-2.0, vel_n_mps=1.0, vel_e_mps=0.5)
    n = 500
    for k in range(n + 1):
        ins.step(sample(k * 0.01, a, roll, pitch, heading))
    # THEN trapezoidal integration is exact for it: v = v0 + a t, p = p0 + v0 t + a t^2 / 2
    t = n * 0.01
    assert ins.vel_ned_mps == pytest.approx((1.0 + a[0] * t, 0.5 + a[1] * t), rel=1e-10)
    assert ins.north_m == pytest.approx(5.0 + 1.0 * t + 0.5 * a[0] * t * t, rel=1e-10)
    assert ins.east_m == pytest.approx(-2.0 + 0.5 * t + 0.5 * a[1] * t * t, rel=1e-10)


def test_body_velocity_is_rotated_by_the_heading() -> None:
    ins = StrapdownIns(vel_n_mps=0.0, vel_e_mps=2.0)
    ins.step(sample(0.0, np.zeros(3), heading=math.pi / 2))
    u, v = ins.body_velocity_mps
    assert (u, v) == pytest.approx((2.0, 0.0), abs=1e-12)
    ins.step(sample(0.01, np.zeros(3), heading=0.0))
    assert ins.body_velocity_mps == pytest.approx((0.0, 2.0), abs=1e-12)


def test_attitude_error_leaks_gravity() -> None:
    # the AHRS reports level while the vehicle is pitched 0.2 deg nose up: g sin(0.2 deg) leaks into north
    ins = StrapdownIns()
    th = math.radians(0.2)
    f = rot(0.0, th, 0.0).T @ np.array([0.0, 0.0, -G])
    for k in range(101):
        ins.step(ImuSample(t_s=k * 0.01, quat_wxyz=(1, 0, 0, 0), roll_rad=0.0, pitch_rad=0.0, heading_rad=0.0,
                           gyro_frd_radps=(0, 0, 0), accel_frd_mps2=tuple(f)))
    assert ins.vel_ned_mps[0] == pytest.approx(G * math.sin(th) * 1.0, rel=1e-6)  # reads as forward acceleration


def test_feedback_reset_and_return_codes() -> None:
    ins = StrapdownIns(max_gap_s=0.5)
    assert ins.step(sample(0.0, np.array([1.0, 0.0, 0.0]))) == INS_ANCHORED
    assert ins.step(sample(0.01, np.array([1.0, 0.0, 0.0]))) == INS_OK
    ins.reset(10.0, 20.0, 1.5, -0.5)
    assert (ins.north_m, ins.east_m, *ins.vel_ned_mps) == (10.0, 20.0, 1.5, -0.5)
    ins.step(sample(0.02, np.array([1.0, 0.0, 0.0])))
    assert ins.vel_ned_mps[0] == pytest.approx(1.5 + 0.01)
    # a gap longer than max_gap_s re-anchors without integrating across it
    before = ins.north_m
    assert ins.step(sample(1.0, np.array([1.0, 0.0, 0.0]))) == INS_GAP
    assert ins.north_m == before and ins.gaps == 1
    # a time going backwards too
    assert ins.step(sample(0.5, np.zeros(3))) == INS_GAP
    # a non-finite sample is refused and changes nothing
    state = ins.state.copy()
    bad = ImuSample(t_s=0.6, quat_wxyz=(1, 0, 0, 0), roll_rad=0.0, pitch_rad=math.nan, heading_rad=0.0,
                    gyro_frd_radps=(0, 0, 0), accel_frd_mps2=(0.0, 0.0, -G))
    assert ins.step(bad) == INS_REJECTED
    assert ins.rejected == 1
    changed = np.flatnonzero(ins.state != state)
    assert list(changed) == [17]  # only the REJECTED counter


def test_bias_and_heading_correction() -> None:
    ins = StrapdownIns()
    ins.set_accel_bias(0.05, 0.0)
    ins.set_heading_correction(0.1)
    f = (0.05, 0.0, -G)  # the bias alone
    for k in range(101):
        ins.step(ImuSample(t_s=k * 0.01, quat_wxyz=(1, 0, 0, 0), roll_rad=0.0, pitch_rad=0.0, heading_rad=0.3,
                           gyro_frd_radps=(0, 0, 0), accel_frd_mps2=f))
    assert ins.vel_ned_mps == pytest.approx((0.0, 0.0), abs=1e-12)
    assert ins.heading_rad == pytest.approx(0.2)
