"""The SITL's capture (sim/capture.py) without a SITL: the DataFlash log it writes is read back by pymavlink's
DFReader (its FMT records, GPS time and the RCOU and ATT records, to their resolution), the ground station's
tlog by pymavlink's tlog reader, each on the clocks the capture says; and the clocks come from the seed."""

from __future__ import annotations

import math
from datetime import date
from pathlib import Path

import pytest

import drivers  # noqa: F401  (MAVLINK20 before pymavlink's mavutil)
from app.config import load_config
from sim.capture import AUTOPILOT_BOOT_S, DATAFLASH_FILE, MTI_ZERO_AFTER_S, TLOG_FILE, CaptureClocks, CaptureWriter
from tools.trials.readers import read_autopilot_dataflash, read_autopilot_log, read_autopilot_tlog

CFG = load_config()
AP = CFG.links.autopilot
DAY = date(2024, 1, 1)


def _pwm(rudder_us: int) -> tuple[int, ...]:
    pwm = [1500] * 16
    pwm[AP.thruster.channel - 1] = 1700
    pwm[AP.rudder.channel - 1] = rudder_us
    return tuple(pwm)


def _write(tmp_path: Path, clocks: CaptureClocks, n: int = 50) -> list[float]:
    w = CaptureWriter(tmp_path, clocks, AP.emulator.sysid)
    times = [0.1 * k for k in range(n)]
    for k, t in enumerate(times):
        w.servo(t, _pwm(1400 + k))
        w.attitude(t, 0.01, -0.02, 0.05 * k - 1.0, (0.0, 0.0, 0.5))
        w.dataflash_outputs(t, _pwm(1400 + k))
        w.dataflash_attitude(t, 0.01, -0.02, 0.05 * k - 1.0)
        if k % 2 == 0:
            w.dataflash_gps(t, 23.15, -82.36, 0.0, 1.5, 30.0, True)
    w.close()
    return times


def test_the_dataflash_log_reads_back_with_dfreader_on_gps_time(tmp_path: Path) -> None:
    from pymavlink import DFReader

    clocks = CaptureClocks.from_seed(7, CFG.sensors.gps.utc_start_s, DAY)
    times = _write(tmp_path, clocks)
    dfr = DFReader.DFReader_binary(str(tmp_path / DATAFLASH_FILE), zero_time_base=False)
    seen = {"RCOU": [], "ATT": [], "GPS": []}
    while (m := dfr.recv_match(type=list(seen))) is not None:
        seen[m.get_type()].append(m)
    assert [len(v) for v in seen.values()] == [50, 50, 25]
    day0 = 86400.0 * math.floor(seen["RCOU"][0]._timestamp / 86400.0)
    for k, m in enumerate(seen["RCOU"]):
        # DFReader's clock: the first GPS record's GPS time (less its 18 leap seconds) against its TimeUS
        assert m._timestamp - day0 == pytest.approx(clocks.mti_zero_utc_s + times[k], abs=1e-6)
        assert m.TimeUS == round((clocks.autopilot_boot_s + times[k]) * 1e6)
        assert getattr(m, f"C{AP.rudder.channel}") == 1400 + k
    yaws = [m.Yaw for m in seen["ATT"]]
    assert yaws == pytest.approx([math.degrees(0.05 * k - 1.0) % 360.0 for k in range(50)], abs=0.006)  # 0.01 deg
    assert seen["ATT"][0].Roll == pytest.approx(math.degrees(0.01), abs=0.006)
    # the importer's reader: the commands through the PWM maps, on UTC of day
    log = read_autopilot_dataflash(tmp_path / DATAFLASH_FILE, AP)
    assert [c.t_s for c in log.commands] == pytest.approx([clocks.mti_zero_utc_s + t for t in times], abs=1e-6)
    assert len(log.yaw_rad) == 50 and not log.skipped


def test_the_ground_station_tlog_reads_back_on_utc_with_the_boot_clock_inside(tmp_path: Path) -> None:
    clocks = CaptureClocks.from_seed(11, CFG.sensors.gps.utc_start_s, DAY)
    times = _write(tmp_path, clocks)
    log = read_autopilot_tlog(tmp_path / TLOG_FILE, AP)
    assert [c.t_s for c in log.commands] == pytest.approx([clocks.mti_zero_utc_s + t for t in times], abs=1e-6)
    assert log.yaw_rad == pytest.approx([math.remainder(0.05 * k - 1.0, math.tau) for k in range(50)], abs=1e-6)
    assert read_autopilot_log(tmp_path / TLOG_FILE, AP).source == "SERVO_OUTPUT_RAW"  # told from a .bin by content
    from pymavlink import mavutil

    conn = mavutil.mavlogfile(str(tmp_path / TLOG_FILE))
    m = conn.recv_match(type="SERVO_OUTPUT_RAW")
    assert m.time_usec == round(clocks.autopilot_boot_s * 1e6) and m.get_srcSystem() == AP.emulator.sysid
    conn.close()


def test_the_clocks_come_from_the_seed_several_seconds_apart() -> None:
    got = [CaptureClocks.from_seed(s, 36000.0, DAY) for s in range(1, 6)]
    assert got == [CaptureClocks.from_seed(s, 36000.0, DAY) for s in range(1, 6)]  # the seed's, every time
    assert len({c.mti_zero_utc_s for c in got}) == 5
    for c in got:
        assert MTI_ZERO_AFTER_S[0] <= c.mti_zero_after_s < MTI_ZERO_AFTER_S[1]
        assert AUTOPILOT_BOOT_S[0] <= c.autopilot_boot_s < AUTOPILOT_BOOT_S[1]
        assert round(c.mti_zero_after_s * 100) == pytest.approx(c.mti_zero_after_s * 100, abs=1e-6)  # 10 ms steps
        assert c.mti_zero_utc_s == pytest.approx(36000.0 + c.mti_zero_after_s)
    assert got[0].to_json()["mti_zero_utc"].startswith("2024-01-01T10:00:")
