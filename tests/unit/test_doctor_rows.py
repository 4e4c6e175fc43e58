"""``hrc-auv doctor``'s judgements (tools/preflight) on values it could read from a real vehicle: the
autopilot's parameters against the config, the MTi's StatusWord and rate, the clock, who counts as the app."""

from __future__ import annotations

import math

import pytest

from app.config import load_config, replace
from drivers.vocab.messages import ImuSample
from tools.preflight import FAIL, OK, WARN, Row, clock_row, mti_rate_row, mti_status_row, override_time_row, param_rows
from tools.preflight import checks as doctor

GOOD = {"SYSID_MYGCS": 255.0, "RC_OVERRIDE_TIME": 3.0,
        **{f"SERVO{n}_{k}": v for n in (1, 2, 3) for k, v in
           (("FUNCTION", 50.0 + n), ("MIN", 1100.0), ("TRIM", 1500.0), ("MAX", 1900.0))}}


def by_check(rows: list[Row]) -> dict[str, Row]:
    return {r.check: r for r in rows}


def test_a_well_set_up_autopilot_is_all_ok() -> None:
    rows = param_rows(load_config(), GOOD)
    assert [r.status for r in rows] == [OK] * 5, rows


def test_rc_passthru_works_too_and_the_wrong_function_names_the_fix() -> None:
    rows = by_check(param_rows(load_config(), {**GOOD, "SERVO1_FUNCTION": 1.0, "SERVO2_FUNCTION": 33.0}))
    assert rows["servo rudder (SERVO1)"].status == OK
    r = rows["servo stern_plane (SERVO2)"]
    assert r.status == FAIL and "function 33" in r.value and r.fix.startswith("set SERVO2_FUNCTION = 52 (RCIN2)")


def test_trim_and_limits_that_differ_from_the_config_warn() -> None:
    rows = by_check(param_rows(load_config(), {**GOOD, "SERVO3_TRIM": 1520.0, "SERVO3_MAX": 1800.0}))
    r = rows["servo thruster (SERVO3)"]
    assert r.status == WARN and "SERVO3_TRIM = 1500" in r.fix and "SERVO3_MAX >= 1900" in r.fix


def test_the_gcs_sysid_and_missing_parameters_fail() -> None:
    got = {k: v for k, v in GOOD.items() if k != "SERVO1_FUNCTION"}
    rows = by_check(param_rows(load_config(), {**got, "SYSID_MYGCS": 254.0}))
    assert rows["servo rudder (SERVO1)"].status == FAIL and "not answered" in rows["servo rudder (SERVO1)"].value
    r = rows["autopilot GCS sysid"]
    assert r.status == FAIL and r.fix.startswith("set SYSID_MYGCS = 255")
    # newer ArduPilot names it MAV_GCS_SYSID
    newer = {k: v for k, v in GOOD.items() if k != "SYSID_MYGCS"} | {"MAV_GCS_SYSID": 255.0}
    assert by_check(param_rows(load_config(), newer))["autopilot GCS sysid"].status == OK


def test_do_set_servo_mode_takes_its_functions_and_skips_the_override_time() -> None:
    cfg = replace(load_config(), {"links": {"autopilot": {"command_mode": "do_set_servo"}}})
    rows = by_check(param_rows(cfg, {**GOOD, "SERVO3_FUNCTION": 0.0, "SERVO1_FUNCTION": 33.0}))
    assert rows["servo thruster (SERVO3)"].status == OK  # 0 (Disabled) takes DO_SET_SERVO
    assert rows["servo rudder (SERVO1)"].status == FAIL
    assert "RC_OVERRIDE_TIME" not in rows


@pytest.mark.parametrize(("value", "status", "text"), [
    (3.0, OK, "3 s"), (0.0, FAIL, "disabled"), (-1.0, FAIL, "never time out"), (0.1, WARN, "3 command periods"),
    (10.0, WARN, "the config's 3 s"), (None, FAIL, "not answered")])
def test_rc_override_time(value: float | None, status: str, text: str) -> None:
    r = override_time_row(load_config(), value)
    assert r.status == status and text in r.value
    if status != OK:
        assert r.fix.startswith("set RC_OVERRIDE_TIME = 3 (s)")


def sample(k: int, status: int, t0: float = 0.0, rate: float = 100.0) -> ImuSample:
    return ImuSample(t_s=t0 + k / rate, quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0, heading_rad=0.0,
                     gyro_frd_radps=(0.0, 0.0, 0.0), accel_frd_mps2=(0.0, 0.0, -9.81), status_word=status,
                     packet_counter=k & 0xFFFF)


def test_mti_status_word() -> None:
    assert mti_status_row([sample(0, 0x3)]).status == OK
    assert mti_status_row([sample(0, 0x2)]).status == FAIL  # self-test bit clear
    assert mti_status_row([sample(0, 0x1)]).status == WARN  # filter not valid yet
    r = mti_status_row([sample(0, 0x3 | 1 << 19), sample(1, 0x3)])  # clipped once in the window
    assert r.status == WARN and "clipping" in r.value


def test_mti_rate_on_its_clock_and_lost_samples() -> None:
    s = [sample(k, 3) for k in range(201)]
    wall = [k / 100.0 for k in range(201)]
    assert mti_rate_row(s, wall, 100).status == OK
    gap = s[:50] + s[51:]  # one PacketCounter missing
    r = mti_rate_row(gap, wall[:50] + wall[51:], 100)
    assert r.status == WARN and "1 lost" in r.value
    slow = [sample(k, 3, rate=50.0) for k in range(101)]
    assert mti_rate_row(slow, [k / 50.0 for k in range(101)], 100).status == FAIL


def test_clock_against_gps_when_there_is_no_ntp(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(doctor, "ntp_synchronised", lambda: (False, math.nan))
    assert clock_row(1.5).status == OK
    r = clock_row(-3 * 3600.0)
    assert r.status == WARN and "3 h 00 min behind GPS UTC" in r.value and "sudo date -u -s" in r.fix
    assert clock_row(math.nan).status == WARN
    monkeypatch.setattr(doctor, "ntp_synchronised", lambda: (True, 0.02))
    assert clock_row(-3 * 3600.0).status == OK  # NTP's word wins over a receiver


def test_who_counts_as_the_app() -> None:
    assert doctor._is_app(["/opt/hrc-auv/.venv/bin/hrc-auv", "run", "--profile", "vehicle"])
    assert doctor._is_app(["python3", "-m", "app", "--profile", "sitl"])
    assert doctor._is_app(["python", "-m", "tools.cli", "run"])
    assert not doctor._is_app(["python", "-m", "sim.sitl", "--speed", "1"])
    assert not doctor._is_app(["/usr/bin/hrc-auv", "doctor"])
