"""Control: the PID (saturation, slew limit, anti-windup, derivative on the rate) and the autopilot's signs."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.config import ControlConfig, PidConfig, load_config
from app.config import replace as cfg_replace
from app.control import ActuatorOverride, Autopilot, ControlMeasurement, Pid
from drivers.vocab.messages import GuidanceReference

LIMIT = 0.5236  # +-30 deg as the config states it
RATE = 0.5236  # the servo's 30 deg/s


def _ref(heading_deg: float = 0.0, depth_m: float = 0.0, on: bool = True, rate_degps: float = 0.0,
         rpm: float = math.nan) -> GuidanceReference:
    return GuidanceReference(t_s=0.0, heading_ref_rad=math.radians(heading_deg), depth_ref_m=depth_m,
                             thruster_on=on, heading_ref_rate_radps=math.radians(rate_degps),
                             thruster_rpm_setpoint=rpm)


def test_pid_proportional_and_derivative_on_the_rate() -> None:
    pid = Pid(PidConfig(kp=2.0, ki=0.0, kd=3.0, output_limit=1.0))
    assert pid.update(0.1, 0.0, 0.0) == pytest.approx(0.2)
    # the D term multiplies the rate given (ref rate - measured rate), not a difference of errors:
    # a jump of the error does not kick the output beyond kp * jump
    assert pid.update(0.3, -0.05, 0.01) == pytest.approx(2.0 * 0.3 - 3.0 * 0.05)
    pid2 = Pid(PidConfig(kp=0.0, kd=1.0, feedforward=7.0, output_limit=1.0))
    assert pid2.update(0.0, 0.0, 0.0, ref_rate=0.01) == pytest.approx(0.07)


def test_pid_saturates_at_its_limit() -> None:
    pid = Pid(PidConfig(kp=10.0, ki=0.0, output_limit=LIMIT))
    assert pid.update(1.0, 0.0, 0.0) == pytest.approx(LIMIT)
    assert pid.update(-1.0, 0.0, 0.1) == pytest.approx(-LIMIT)
    assert pid.last is not None and pid.last.saturated


def test_pid_slew_limit_holds() -> None:
    pid = Pid(PidConfig(kp=10.0, output_limit=LIMIT, output_rate_limit=RATE))
    pid.update(1.0, 0.0, 0.0)  # first call: dt = 0, the output stays where reset left it
    assert pid.output == 0.0
    outs = [pid.update(1.0, 0.0, 0.01 * k) for k in range(1, 150)]
    steps = [b - a for a, b in zip([0.0, *outs[:-1]], outs, strict=True)]
    assert max(steps) <= RATE * 0.01 + 1e-12
    assert outs[-1] == pytest.approx(LIMIT)  # 1 s to full deflection at 30 deg/s


def _saturate_then_reverse(cfg: PidConfig, naive: bool) -> float:
    """Seconds the output needs to leave + saturation after the error reverses, following 100 s saturated."""
    pid = Pid(cfg)
    t = 0.0
    integral = 0.0
    for _ in range(10000):  # 100 s with an error the output cannot meet
        t += 0.01
        pid.update(0.5, 0.0, t)
        integral += cfg.ki * 0.5 * 0.01
    if naive:  # what a plain integrator would have accumulated, clamp aside
        pid.integral = integral
    for k in range(100000):
        t += 0.01
        if pid.update(-0.05, 0.0, t) < cfg.output_limit - 1e-9:
            return k * 0.01
    return math.inf


def test_anti_windup_releases_the_saturation_at_once() -> None:
    # GIVEN an error held for 100 s that the saturated output cannot meet, THEN the error reverses
    cfg = PidConfig(kp=1.0, ki=0.05, output_limit=0.5, integrator_limit=1.0)
    clamped = _saturate_then_reverse(cfg, naive=False)
    wound = _saturate_then_reverse(cfg, naive=True)
    # THEN with conditional integration the output leaves the limit immediately; a wound-up one lags
    assert clamped <= 0.02
    assert wound > 10.0
    pid = Pid(cfg)
    for k in range(1, 10000):
        pid.update(0.5, 0.0, 0.01 * k)
    assert pid.integral <= cfg.output_limit - cfg.kp * 0.5 + 1e-9  # stopped integrating once saturated


def test_integrator_clamp_band_and_time_steps() -> None:
    cfg = PidConfig(kp=0.0, ki=1.0, output_limit=1.0, integrator_limit=0.1)
    pid = Pid(cfg)
    for k in range(1000):
        pid.update(0.05, 0.0, 0.01 * k)
    assert pid.integral == pytest.approx(0.1)  # clamped
    banded = Pid(PidConfig(kp=0.0, ki=1.0, output_limit=1.0, integral_band=0.05))
    for k in range(100):
        banded.update(0.2, 0.0, 0.01 * k)  # outside the band: no integration
    assert banded.integral == 0.0
    banded.update(0.04, 0.0, 2.0)  # a 1 s gap integrates as MAX_INTEGRATION_STEP_S at most
    assert banded.integral == pytest.approx(0.04 * 0.5)
    banded.update(0.04, 0.0, 2.0)  # same t: dt = 0
    assert banded.integral == pytest.approx(0.02)
    with pytest.raises(ValueError, match="not finite"):
        banded.update(math.nan, 0.0, 3.0)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-math.pi, math.pi), st.floats(-0.2, 0.2), st.floats(-3.0, 12.0),
                          st.floats(-0.5, 0.5), st.floats(-0.3, 0.3)), min_size=2, max_size=80))
def test_autopilot_fins_respect_saturation_and_servo_rate(samples: list[tuple[float, ...]]) -> None:
    # GIVEN any measurements at 100 Hz, THEN the fins stay within +-30 deg and move at most 30 deg/s
    ap = Autopilot(load_config().control)
    dt = 0.01
    prev = (0.0, 0.0)
    for k, (psi, r, z, theta, q) in enumerate(samples):
        cmd = ap.step(_ref(heading_deg=90.0, depth_m=5.0),
                      ControlMeasurement(heading_rad=psi, yaw_rate_radps=r, depth_m=z, pitch_rad=theta,
                                         pitch_rate_radps=q), k * dt)
        for now, before in ((cmd.rudder_rad, prev[0]), (cmd.stern_plane_rad, prev[1])):
            assert abs(now) <= LIMIT + 1e-12
            assert abs(now - before) <= RATE * dt + 1e-12
        prev = (cmd.rudder_rad, cmd.stern_plane_rad)


def _settled(ap: Autopilot, ref: GuidanceReference, meas: ControlMeasurement, n: int = 200):
    cmd = None
    for k in range(n):
        cmd = ap.step(ref, meas, k * 0.01)
    assert cmd is not None
    return cmd


def test_autopilot_signs() -> None:
    cfg = load_config().control
    # heading 10 deg to port of the reference: positive rudder (turns to starboard)
    cmd = _settled(Autopilot(cfg), _ref(heading_deg=10.0), ControlMeasurement(heading_rad=0.0, yaw_rate_radps=0.0))
    assert cmd.rudder_rad > 0.0
    # across +-180: reference 179, heading -179 is 2 deg to starboard of it -> small negative rudder
    cmd = _settled(Autopilot(cfg), _ref(heading_deg=179.0),
                   ControlMeasurement(heading_rad=math.radians(-179.0), yaw_rate_radps=0.0))
    assert -math.radians(3.0) < cmd.rudder_rad < 0.0
    # turning to starboard already (r > 0) with no error: the rate term opposes it
    cmd = _settled(Autopilot(cfg), _ref(), ControlMeasurement(heading_rad=0.0, yaw_rate_radps=0.02))
    assert cmd.rudder_rad < 0.0
    # too shallow: the pitch reference is nose down and the stern plane dives (positive)
    ap = Autopilot(cfg)
    cmd = _settled(ap, _ref(depth_m=5.0), ControlMeasurement(heading_rad=0.0, yaw_rate_radps=0.0, depth_m=1.0))
    assert ap.pitch_ref_rad < 0.0 and cmd.stern_plane_rad > 0.0
    # too deep: rise
    cmd = _settled(Autopilot(cfg), _ref(depth_m=2.0),
                   ControlMeasurement(heading_rad=0.0, yaw_rate_radps=0.0, depth_m=5.0))
    assert cmd.stern_plane_rad < 0.0
    # nose already pitching up (q > 0) at depth: the pitch rate term pushes the nose down
    cmd = _settled(Autopilot(cfg), _ref(depth_m=5.0),
                   ControlMeasurement(heading_rad=0.0, yaw_rate_radps=0.0, depth_m=5.0, pitch_rate_radps=0.05))
    assert cmd.stern_plane_rad > 0.0


def test_thruster_on_off_at_the_battery_rpm_or_a_setpoint() -> None:
    cfg = load_config().control
    meas = ControlMeasurement(heading_rad=0.0, yaw_rate_radps=0.0)
    cmd = Autopilot(cfg).step(_ref(on=True, rpm=300.0), meas, 0.0)
    assert cmd.thruster_on and cmd.thruster_rpm == cfg.thruster_rpm  # on/off drive ignores the setpoint
    cmd = Autopilot(cfg).step(_ref(on=False), meas, 0.0)
    assert not cmd.thruster_on and cmd.thruster_rpm == 0.0
    sp = cfg_replace(load_config(), {"control": {"thruster_mode": "rpm_setpoint"}}).control
    assert Autopilot(sp).step(_ref(on=True, rpm=300.0), meas, 0.0).thruster_rpm == 300.0
    assert Autopilot(sp).step(_ref(on=True), meas, 0.0).thruster_rpm == sp.thruster_rpm


def test_override_goes_through_the_servo_limits_and_returns_bumplessly() -> None:
    cfg = ControlConfig()
    ap = Autopilot(cfg)
    meas = ControlMeasurement(heading_rad=0.0, yaw_rate_radps=0.0)
    ov = ActuatorOverride(rudder_rad=0.45, thruster_on=True, thruster_rpm=500.0)
    cmds = [ap.step(_ref(), meas, 0.01 * k, ov) for k in range(200)]
    assert cmds[1].rudder_rad == pytest.approx(cfg.heading.output_rate_limit * 0.01)  # slews, no jump
    assert cmds[-1].rudder_rad == pytest.approx(0.45)
    assert cmds[-1].thruster_rpm == 500.0
    # back to closed loop with no error: the rudder leaves 0.45 rad at the servo rate, not in one step
    back = ap.step(_ref(), meas, 2.0)
    assert back.rudder_rad == pytest.approx(0.45 - cfg.heading.output_rate_limit * 0.01)
    abort = ActuatorOverride(rudder_rad=0.0, stern_plane_rad=-1.0, thruster_on=False)
    for k in range(300):
        c = ap.step(_ref(), meas, 3.0 + 0.01 * k, abort)
    assert c.stern_plane_rad == pytest.approx(-cfg.pitch.output_limit) and not c.thruster_on
