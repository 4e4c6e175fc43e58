"""PWM maps of drivers/autopilot.py and the ArduPilot override semantics of sim/autopilot_emulator.py,
without sockets: messages are built and decoded with pymavlink, the emulator's clock is a fake."""

from __future__ import annotations

from typing import Any

import pytest

from app.config import Config, replace
from drivers.autopilot import (
    actuator_pwms,
    command_to_pwm,
    pwm_to_command,
    rc_override_values,
)
from drivers.mavlink_link import mavutil
from drivers.vocab.link_settings import ActuatorPwmConfig
from drivers.vocab.messages import ActuatorCommand
from sim.autopilot_emulator import AutopilotEmulator

MAV_CMD_COMPONENT_ARM_DISARM = mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM
MAV_CMD_DO_SET_SERVO = mavutil.mavlink.MAV_CMD_DO_SET_SERVO


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def decoded(msg: Any, sysid: int, compid: int = 190) -> Any:
    """``msg`` as the emulator would receive it from ``sysid``: packed, then parsed."""
    mav = mavutil.mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return mav.decode(bytearray(msg.pack(mav)))


def override(vals: list[int], sysid: int = 255, target: int = 1) -> Any:
    return decoded(mavutil.mavlink.MAVLink_rc_channels_override_message(target, 1, *vals), sysid)


def command_long(cmd: int, p1: float, p2: float = 0.0, sysid: int = 255) -> Any:
    return decoded(mavutil.mavlink.MAVLink_command_long_message(1, 1, cmd, 0, p1, p2, 0, 0, 0, 0, 0), sysid)


def chans(**set_: int) -> list[int]:
    """18 channel values: 1-8 ignored (65535), 9-18 ignored (0), then ``c<n>=value``."""
    vals = [65535] * 8 + [0] * 10
    for k, v in set_.items():
        vals[int(k[1:]) - 1] = v
    return vals


@pytest.fixture()
def emu(cfg: Config) -> tuple[AutopilotEmulator, FakeClock]:
    clock = FakeClock()
    ap_cfg = replace(cfg, {"links": {"autopilot": {"emulator": {"override_timeout_s": 3.0}}}}).links.autopilot
    e = AutopilotEmulator(ap_cfg, "udpin:127.0.0.1:0", clock=clock)
    e._on_command_long(command_long(MAV_CMD_COMPONENT_ARM_DISARM, 1.0))  # link not open: the ACK is dropped
    assert e.armed
    return e, clock


# --------------------------------------------------------------------------------------------------
# PWM maps
# --------------------------------------------------------------------------------------------------


def test_pwm_map_trim_limits_and_reversal() -> None:
    act = ActuatorPwmConfig(channel=1, pwm_min=1000, pwm_trim=1400, pwm_max=1900, full_scale=0.5)
    assert command_to_pwm(0.0, act) == 1400
    assert command_to_pwm(0.5, act) == 1900 and command_to_pwm(-0.5, act) == 1000
    assert command_to_pwm(0.25, act) == 1650 and command_to_pwm(-0.25, act) == 1200  # asymmetric sides
    assert command_to_pwm(9.0, act) == 1900 and command_to_pwm(-9.0, act) == 1000  # clipped
    assert command_to_pwm(float("nan"), act) == 1400
    rev = act.model_copy(update={"reversed": True})
    assert command_to_pwm(0.25, rev) == 1200 and command_to_pwm(-0.5, rev) == 1900
    for v in (-0.5, -0.1, 0.0, 0.2, 0.5):
        assert pwm_to_command(command_to_pwm(v, act), act) == pytest.approx(v, abs=0.5 / 400)
        assert pwm_to_command(command_to_pwm(v, rev), rev) == pytest.approx(v, abs=0.5 / 400)


def test_actuator_pwms_follow_config_and_thruster_switch(cfg: Config) -> None:
    ap = cfg.links.autopilot
    pwms = actuator_pwms(ActuatorCommand(0.0, thruster_rpm=450.0, rudder_rad=0.2618, stern_plane_rad=-0.1309), ap)
    assert pwms == {ap.thruster.channel: 1700, ap.rudder.channel: 1700, ap.stern_plane.channel: 1400}
    off = actuator_pwms(ActuatorCommand(0.0, 450.0, 0.0, 0.0, thruster_on=False), ap)
    assert off[ap.thruster.channel] == ap.thruster.pwm_trim


def test_override_values_ignore_the_other_channels() -> None:
    vals = rc_override_values({1: 1600, 3: 1700, 10: 1200})
    assert vals[0] == 1600 and vals[2] == 1700 and vals[9] == 1200
    assert vals[1] == 65535 and vals[3:8] == [65535] * 5  # 1-8: 65535 ignores
    assert vals[8] == 0 and vals[10:] == [0] * 8  # 9-18: 0 ignores
    rel = rc_override_values({1: 1600, 10: 1200}, release=True)
    assert rel[0] == 0 and rel[9] == 65534  # the two release codes


# --------------------------------------------------------------------------------------------------
# Emulator semantics (ArduPilot's: RC override timeout, sysid and target checks)
# --------------------------------------------------------------------------------------------------


def test_override_holds_until_timeout_then_trim(emu: tuple[AutopilotEmulator, FakeClock]) -> None:
    e, clock = emu
    e._on_override(override(chans(c1=1700, c2=1300, c3=1800)))
    assert e.pwm_outputs()[:4] == (1700, 1300, 1800, 1500)
    clock.t += 2.9
    assert e.pwm_outputs()[:3] == (1700, 1300, 1800)  # RC_OVERRIDE_TIME not yet over
    e._on_override(override(chans(c1=1650)))  # refreshes channel 1 only
    clock.t += 0.2
    assert e.pwm_outputs()[:3] == (1650, 1500, 1500)  # 2 and 3 timed out, 1 was refreshed
    clock.t += 3.0
    assert e.pwm_outputs()[:3] == (1500, 1500, 1500)


def test_wrong_sysid_and_wrong_target_are_ignored(emu: tuple[AutopilotEmulator, FakeClock]) -> None:
    e, _ = emu
    e._on_override(override(chans(c1=1900), sysid=42))
    e._on_override(override(chans(c1=1900), target=7))
    assert e.pwm_outputs()[0] == 1500
    assert e.stats.overrides_wrong_sysid == 1 and e.stats.overrides_other_target == 1
    e._on_override(override(chans(c1=1900), target=0))  # broadcast target counts
    assert e.pwm_outputs()[0] == 1900


def test_channel_codes(emu: tuple[AutopilotEmulator, FakeClock]) -> None:
    e, _ = emu
    e._on_override(override(chans(c1=1700, c2=1300, c10=1250, c11=1750)))
    e._on_override(override(chans()))  # all "ignore": nothing changes
    assert e.pwm_outputs()[:2] == (1700, 1300) and e.pwm_outputs()[9:11] == (1250, 1750)
    e._on_override(override(chans(c1=0, c10=65534, c11=65535)))  # release 1 and 10; 65535 on 11 ignores
    out = e.pwm_outputs()
    assert out[0] == 1500 and out[1] == 1300 and out[9] == 1500 and out[10] == 1750
    e._on_override(override(chans(c2=0)))
    assert e.pwm_outputs()[1] == 1500
    e._on_override(override(chans(c1=2500)))  # beyond SERVO1_MAX: clamped
    assert e.pwm_outputs()[0] == e.pwm_max[0]


def test_disarmed_outputs_sit_at_trim(emu: tuple[AutopilotEmulator, FakeClock]) -> None:
    e, _ = emu
    e._on_override(override(chans(c1=1700, c3=1800)))
    e._on_command_long(command_long(MAV_CMD_COMPONENT_ARM_DISARM, 0.0, sysid=42))  # any sysid may disarm
    assert not e.armed and e.pwm_outputs()[:3] == (1500, 1500, 1500)


def test_do_set_servo_holds_without_timeout(cfg: Config) -> None:
    clock = FakeClock()
    ap_cfg = cfg.links.autopilot
    e = AutopilotEmulator(ap_cfg, "udpin:127.0.0.1:0", clock=clock, servo_functions={5: 0, 6: 33})
    e._on_command_long(command_long(MAV_CMD_COMPONENT_ARM_DISARM, 1.0))
    e._on_command_long(command_long(MAV_CMD_DO_SET_SERVO, 5, 1234))  # function 0: allowed
    e._on_command_long(command_long(MAV_CMD_DO_SET_SERVO, 6, 1234))  # function 33 (a motor): refused
    e._on_command_long(command_long(MAV_CMD_DO_SET_SERVO, 1, 1800))  # RCIN1 passthrough: allowed
    e._on_command_long(command_long(MAV_CMD_DO_SET_SERVO, 17, 1800))  # no such output
    assert (e.stats.set_servo_accepted, e.stats.set_servo_refused) == (2, 2)
    clock.t += 600.0
    out = e.pwm_outputs()
    assert out[4] == 1234 and out[5] == 1500 and out[0] == 1800  # no timeout on DO_SET_SERVO
    e._on_override(override(chans(c1=1600)))  # a later override of the followed channel wins
    assert e.pwm_outputs()[0] == 1600


def test_plant_inputs_invert_the_pwm_maps(emu: tuple[AutopilotEmulator, FakeClock]) -> None:
    e, _ = emu
    ap = e.cfg
    cmd = ActuatorCommand(0.0, thruster_rpm=450.0, rudder_rad=0.2618, stern_plane_rad=-0.1309)
    pwms = actuator_pwms(cmd, ap)
    vals = [65535] * 8 + [0] * 10
    for ch, pwm in pwms.items():
        vals[ch - 1] = pwm
    e._on_override(override(vals))
    rpm, rudder, stern = e.plant_inputs()
    assert rpm == pytest.approx(450.0, abs=900 / 400) and rudder == pytest.approx(0.2618, abs=0.5236 / 400)
    assert stern == pytest.approx(-0.1309, abs=0.5236 / 400)
