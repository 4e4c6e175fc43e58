"""Clock jumps in the sea-trial recordings beyond the midnight roll-over (tools.trials.clock): the rule on bare
times, then each case through the NMEA and autopilot readers and the run folder's summary, with its message."""

from __future__ import annotations

import json
import math
import re
import struct
from pathlib import Path

import pytest

from app.config import load_config
from drivers.nmea import format_time, wrap_sentence
from drivers.vocab.geo import Origin
from tests.support.trial_recordings import UTC0_S, dataflash_bin, nmea_bytes, servo_tlog, write_trial
from tools.trials import readers
from tools.trials.clock import OK, ORDER, OUTLIER, follow_clock
from tools.trials.importer import import_run
from tools.trials.readers import TrialInputError, read_autopilot_log, read_nmea_log

DAY_S = 86400.0
ORIGIN = Origin(43.1, 5.9, 0.0)


def _lines(data: bytes) -> int:
    return data.count(b"\n")


# -- the rule -------------------------------------------------------------------------------------------------


def test_midnight_roll_over_is_a_second_forward() -> None:
    tr = follow_clock([86398.0, 86399.0, 0.0, 1.0], jump_s=10.0, day_s=DAY_S)
    assert tr.placed == [86398.0, 86399.0, 86400.0, 86401.0] and tr.rollovers == [2]
    assert tr.status == [OK] * 4 and tr.steps == [] and tr.back is None


def test_a_line_out_of_order_and_a_repeat() -> None:
    tr = follow_clock([10.0, 11.0, 10.5, 11.0, 12.0], jump_s=10.0, day_s=DAY_S)
    assert tr.status == [OK, OK, ORDER, ORDER, OK]


@pytest.mark.parametrize("times, bad", [
    ([100.0, 101.0, 102.0, 50.0, 103.0, 104.0], 3),  # a time back, then the clock comes back
    ([100.0, 101.0, 9000.0, 102.0, 103.0], 2),  # a time ahead, then back
    ([100.0, 101.0, 102.0, 5.0], 3),  # a jump with nothing after it
])
def test_a_jump_that_comes_back_is_an_outlier(times: list[float], bad: int) -> None:
    tr = follow_clock(times, jump_s=10.0, day_s=DAY_S)
    assert [k for k, s in enumerate(tr.status) if s == OUTLIER] == [bad] and tr.back is None and not tr.steps


def test_a_jump_forward_that_runs_on_is_a_step_kept() -> None:
    tr = follow_clock([100.0, 101.0, 500.0, 501.0, 502.0, 503.0], jump_s=10.0)
    assert tr.status == [OK] * 6 and tr.steps == [(2, 399.0)]


@pytest.mark.parametrize("times, day_s, back", [
    ([100.0, 101.0, 102.0, 50.0, 51.0, 52.0, 53.0], None, (3, 2, 52.0)),  # a ground station's clock set back
    ([36000.0, 36001.0, 5.0, 6.0, 7.0, 8.0], DAY_S, (2, 1, 35996.0)),  # 10:00 -> 00:00:05: a reset, not midnight
])
def test_a_jump_back_that_runs_on_stops_the_track(times: list[float], day_s: float | None,
                                                  back: tuple[int, int, float]) -> None:
    tr = follow_clock(times, jump_s=10.0, day_s=day_s)
    assert tr.back == back


# -- the GPS's NMEA -------------------------------------------------------------------------------------------


def _gga_no_fix(utc_s: float) -> bytes:
    """A receiver's GGA before its first fix: a time (its own clock's), no position, quality 0."""
    return wrap_sentence(f"GPGGA,{format_time(utc_s)},,,,,0,00,,,M,,M,,")


def test_nmea_across_midnight_is_placed_on_the_next_day(tmp_path: Path) -> None:
    nmea, _ = nmea_bytes(ORIGIN, 6, DAY_S - 3.0)
    (tmp_path / "gps.nmea").write_bytes(nmea)
    got = read_nmea_log(tmp_path / "gps.nmea")
    assert [f.t_s for f in got.fixes] == [DAY_S - 3.0 + k for k in range(6)] and got.midnight_rollovers == 1
    assert not got.skipped and not got.clock_steps


def test_nmea_fix_whose_time_jumps_and_comes_back_is_skipped_naming_its_line(tmp_path: Path) -> None:
    a, _ = nmea_bytes(ORIGIN, 5, UTC0_S)
    odd, _ = nmea_bytes(ORIGIN, 1, UTC0_S - 3600.0)  # one epoch stamped an hour back (a receiver's glitch)
    b, _ = nmea_bytes(ORIGIN, 5, UTC0_S + 5.0)
    (tmp_path / "gps.nmea").write_bytes(a + odd + b)
    got = read_nmea_log(tmp_path / "gps.nmea")
    assert [f.t_s - UTC0_S for f in got.fixes] == [float(k) for k in range(10)]
    assert got.skipped == {"gps: fix off the log's clock (its time jumped and came back)": 1}
    line = 1 + _lines(a)  # the odd epoch's first sentence
    assert got.rejects == [("time jumped and came back", f"line {line}")]


def test_nmea_forward_gap_is_kept_and_listed(tmp_path: Path) -> None:
    a, _ = nmea_bytes(ORIGIN, 5, UTC0_S)
    b, _ = nmea_bytes(ORIGIN, 5, UTC0_S + 600.0)  # ten minutes without fixes
    (tmp_path / "gps.nmea").write_bytes(a + b)
    got = read_nmea_log(tmp_path / "gps.nmea")
    assert len(got.fixes) == 10 and not got.skipped
    assert got.clock_steps == [(f"line {1 + _lines(a)}", 596.0)]


def test_nmea_clock_stepping_back_with_fixes_both_sides_is_refused_naming_the_line(tmp_path: Path) -> None:
    a, _ = nmea_bytes(ORIGIN, 8, UTC0_S)
    b, _ = nmea_bytes(ORIGIN, 8, UTC0_S - 1800.0)  # a second session half an hour earlier, joined after
    (tmp_path / "gps.nmea").write_bytes(a + b)
    line = 1 + _lines(a)
    with pytest.raises(TrialInputError, match=(
            rf"gps\.nmea: line {line}: the GPS's UTC time of day steps back 1807\.00 s, from 10:00:07\.00 \(line "
            rf"{line - _lines(a) // 8}\) to 09:30:00\.00, and runs on from there: not a midnight roll-over "
            r"nor a line out of order \(up to 10 s\), with valid fixes on both sides.*expected a clock that runs "
            r"forward")):
        read_nmea_log(tmp_path / "gps.nmea")


def test_nmea_receiver_clock_before_its_first_fix_is_dropped_and_counted(tmp_path: Path) -> None:
    """GIVEN a receiver that sends its own clock's time before it has a fix (five epochs at 15:16, no position),
    then GPS time with fixes from 10:00 (as gpsd's iTrek log does) WHEN read THEN the five are dropped, counted,
    the step listed by its line; the fixes after it placed by their UTC."""
    rtc = b"".join(_gga_no_fix(54965.0 + k) for k in range(5))
    gps, _ = nmea_bytes(ORIGIN, 6, UTC0_S)
    (tmp_path / "gps.nmea").write_bytes(rtc + gps)
    got = read_nmea_log(tmp_path / "gps.nmea")
    assert [f.t_s for f in got.fixes] == [UTC0_S + k for k in range(6)]
    assert got.skipped == {"gps: fix before the clock stepped back (no valid fix on that clock)": 5}
    assert got.clock_steps == [("line 6", -(54969.0 - UTC0_S))]  # 15:16:09 -> 10:00:00


def test_nmea_clock_reset_after_the_fixes_is_dropped_and_counted(tmp_path: Path) -> None:
    """A receiver that loses GPS time and restarts its clock at 00:00 (gpsd's cold-boot log): the epochs after,
    without a fix, dropped and counted; the fixes before kept."""
    gps, _ = nmea_bytes(ORIGIN, 6, UTC0_S)
    reset = b"".join(_gga_no_fix(float(k)) for k in range(5))
    (tmp_path / "gps.nmea").write_bytes(gps + reset)
    got = read_nmea_log(tmp_path / "gps.nmea")
    assert [f.t_s for f in got.fixes] == [UTC0_S + k for k in range(6)]
    assert got.skipped == {"gps: fix after the clock stepped back (no valid fix on that clock)": 5}
    assert got.clock_steps == [(f"line {1 + _lines(gps)}", -(UTC0_S + 5.0))]


# -- the autopilot's logs -------------------------------------------------------------------------------------


def _tlog_times(step_at: int, step_s: float, n: int = 60) -> list[float]:
    return [UTC0_S + 0.1 * k + (step_s if k >= step_at else 0.0) for k in range(n)]


def _byte_of(tmp_path: Path, times: list[float], k: int) -> int:
    """Where record pair k (SERVO_OUTPUT_RAW, HEARTBEAT) of ``servo_tlog(times)`` starts: the length of the
    first k pairs written alone (the same bytes: a prefix of the times)."""
    servo_tlog(tmp_path / "prefix.tlog", times[:k], 0.1, 600.0)
    return len((tmp_path / "prefix.tlog").read_bytes())


@pytest.mark.parametrize("through", ["scan", "pymavlink"])
def test_tlog_clock_set_back_is_refused_naming_the_record(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                          through: str) -> None:
    """A ground station's clock set back 30 s (an NTP step) in the middle of its tlog: refused, naming the byte
    where the first record after the step starts and the one before; the same message through the scan and
    through pymavlink's reader."""
    if through == "pymavlink":
        monkeypatch.setattr(readers, "_tlog_clean_scan", lambda *_a: None)
    times = _tlog_times(30, -30.0)
    servo_tlog(tmp_path / "gcs.tlog", times, 0.1, 600.0)
    with pytest.raises(TrialInputError, match=(
            rf"gcs\.tlog: byte {_byte_of(tmp_path, times, 30)}: the log's clock steps back 29\.900 s from its "
            rf"SERVO_OUTPUT_RAW record at byte {_byte_of(tmp_path, times, 29)} and runs on from there.*two logs "
            r"joined.*expected a clock that runs forward")):
        read_autopilot_log(tmp_path / "gcs.tlog", load_config().links.autopilot)


def test_tlog_record_off_its_clock_is_skipped_and_a_gap_kept(tmp_path: Path) -> None:
    times = _tlog_times(40, 20.0)  # a 20 s gap in the link at record 40
    times[10] += 3600.0  # one record stamped an hour ahead
    servo_tlog(tmp_path / "gcs.tlog", times, 0.1, 600.0)
    got = read_autopilot_log(tmp_path / "gcs.tlog", load_config().links.autopilot)
    assert len(got.commands) == 59
    assert got.skipped == {"autopilot: SERVO_OUTPUT_RAW record off the log's clock (its time jumped and came back)": 1}
    assert got.rejects == [("time jumped and came back", _byte_of(tmp_path, times, 10))]
    assert [(w, round(d, 6)) for w, d in got.clock_steps] == [(_byte_of(tmp_path, times, 40), 20.1)]


def test_tlog_yaw_record_off_its_clock_is_skipped_naming_its_byte(tmp_path: Path) -> None:
    """An ATTITUDE record stamped an hour ahead among steady ones: skipped and counted, its record's byte among
    the rejects (an ATTITUDE frame starts there); the commands untouched."""
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    from tests.support.trial_recordings import DAY

    ap = load_config().links.autopilot
    mav = mav2.MAVLink(None, srcSystem=ap.target_sysid, srcComponent=1)
    data = bytearray()
    for k in range(40):
        us = round((DAY.timestamp() + UTC0_S + 0.1 * k) * 1e6)
        data += struct.pack(">Q", us) + mav2.MAVLink_servo_output_raw_message(k, 0, *([1500] * 8)).pack(mav)
        late = 3600_000_000 if k == 20 else 0
        data += struct.pack(">Q", us + late) + mav2.MAVLink_attitude_message(k, 0.0, 0.0, 0.01 * k, 0.0, 0.0,
                                                                             0.0).pack(mav)
    (tmp_path / "gcs.tlog").write_bytes(bytes(data))
    got = read_autopilot_log(tmp_path / "gcs.tlog", ap)
    assert len(got.commands) == 40 and len(got.yaw_t_s) == 39
    assert got.skipped == {"autopilot: yaw record out of order or off the log's clock": 1}
    (what, at), = got.rejects
    assert what == "yaw record off its clock" and data[at + 8] == mav2.PROTOCOL_MARKER_V2
    assert data[at + 15] == mav2.MAVLINK_MSG_ID_ATTITUDE  # the frame's message id (its low byte)


def test_dataflash_clock_step_back_is_refused_naming_the_byte(tmp_path: Path) -> None:
    ap = load_config().links.autopilot
    pwm = {ap.thruster.channel: 1600, ap.rudder.channel: 1500, ap.stern_plane.channel: 1500}
    dataflash_bin(tmp_path / "ap.bin", _tlog_times(25, -3.0, 50), pwm)
    with pytest.raises(TrialInputError, match=r"ap\.bin: byte (\d+): the log's clock steps back 2\.900 s from its "
                                              r"RCOU record at byte (\d+) and runs on") as e:
        read_autopilot_log(tmp_path / "ap.bin", ap)
    data = (tmp_path / "ap.bin").read_bytes()
    at, before = (int(x) for x in re.findall(r"byte (\d+)", str(e.value))[:2])
    assert data[at:at + 3] == data[before:before + 3] == b"\xa3\x95\x83"  # each an RCOU record's head (type 131)
    assert at > before


def test_csv_of_times_of_day_across_midnight_and_a_row_back(tmp_path: Path) -> None:
    (tmp_path / "cmd.csv").write_text("utc_s,rpm,rudder_rad,stern_plane_rad\n86399.5,600,0.1,0\n"
                                      "86390.0,1,1,1\n0.5,300,-0.1,0\n")
    got = read_autopilot_log(tmp_path / "cmd.csv", load_config().links.autopilot)
    assert [c.t_s for c in got.commands] == [86399.5, 86400.5]
    assert got.skipped == {"autopilot: CSV row repeated or out of order": 1}
    assert got.rejects == [("out of order", 3)]


# -- in the run folder ------------------------------------------------------------------------------------------


def test_the_summary_counts_the_clocks_steps(tmp_path: Path) -> None:
    trial = write_trial(tmp_path)
    d: Path = trial["dir"]
    nmea = (d / "gps.nmea").read_bytes()
    odd, _ = nmea_bytes(ORIGIN, 1, UTC0_S - 7200.0)
    cut = nmea.index(b"$GPGGA", len(nmea) // 2)
    (d / "gps.nmea").write_bytes(nmea[:cut] + odd + nmea[cut:])
    res = import_run(d / "mti.bin", d / "gps.nmea", d / "run", autopilot_path=d / "gcs.tlog")
    s = json.loads((d / "run" / "summary.json").read_text())
    assert s["skipped"]["gps: fix off the log's clock (its time jumped and came back)"] == 1
    assert s["gps"]["rejects"] == [["time jumped and came back", f"line {1 + _lines(nmea[:cut])}"]]
    assert s["gps"]["midnight_rollovers"] == 0 and s["gps"]["clock_steps"] == []
    assert s["autopilot"]["clock_steps"] == [] and s["autopilot"]["where_unit"] == "byte"
    assert res.fixes > 20 and not math.isnan(res.offset_s)
