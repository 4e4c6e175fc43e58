"""The sea-trial importer (tools.trials): its readers against the drivers on real captures, a round trip of
emulator bytes through import and replay, and its refusals of bad files.

Precision of the round trip: the MTi's float32 packets carry each component to float32 (relative 6e-8, ENU
quaternion mixing aside: 1e-7 absolute), SampleTimeFine to 0.1 ms; the NMEA the emulator writes carries time
to 0.01 s and positions to 1e-5 arc minute (1.7e-7 deg, 2 cm)."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import re
import struct
from pathlib import Path
from typing import Any

import pytest

from app.replay import load_run, replay
from drivers.gps import GpsDevice
from drivers.mti import MtiDevice
from drivers.tlog import read_tlog
from drivers.vocab.geo import Origin
from drivers.vocab.messages import NavHealth
from drivers.xbus import MID, XbusStreamDecoder
from tests.support.trial_recordings import MTI_T0_S, OFFSET_S, UTC0_S, mti_bytes, nmea_bytes, write_trial
from tools.trials.importer import import_run
from tools.trials.readers import TrialInputError, read_mti_capture, read_nmea_log

DATA = Path(__file__).resolve().parent.parent / "data"
GOLDEN = DATA / "xsens_mti300_golden_packets.json"
NMEA_LOGS = sorted((DATA / "nmea").glob("*.log")) + sorted((DATA / "nmea-gpsd-corpus").glob("*.log"))


def _same(a: Any, b: Any) -> bool:
    return repr(dataclasses.astuple(a)) == repr(dataclasses.astuple(b))  # NaN equal to NaN


# -- real captures, through the importer's readers and through the drivers ------------------------------------


def test_real_mti300_packets_decode_as_the_driver_does(tmp_path: Path) -> None:
    packets = json.loads(GOLDEN.read_text())["packets"]
    data = b"".join(bytes.fromhex(p["frame_hex"]) for p in packets)
    cap = tmp_path / "mti300.bin"
    cap.write_bytes(data)
    got = read_mti_capture(cap, rate_hz=100.0)
    dev = MtiDevice("serial:/dev/null:115200", output_rate_hz=100)  # the driver's own path, no port opened
    frames = [*XbusStreamDecoder().feed(data)]
    want = [s for s in (dev._sample(f) for f in frames if f.mid == MID.MT_DATA2) if s is not None]
    assert len(want) == len(got.samples) >= 5
    assert all(_same(a, b) for a, b in zip(got.samples, want, strict=True))
    assert sum(got.skipped[k] for k in got.skipped if "payload" in k) == dev.stats.bad_payloads


def test_bulk_read_gives_the_drivers_samples_on_a_mixed_capture(tmp_path: Path) -> None:
    """The payloads of the configured layout are read in bulk (tools.trials.xbus_bulk), the others one by one;
    each sample and UtcTime equals the driver's generic path on the same stream, clock placement included."""
    from drivers.xbus import (
        SampleTimeUnwrapper,
        decode_mtdata2,
        encode_frame,
        imu_sample_from_mtdata2,
    )
    from tools.trials.xbus_bulk import bulk_samples, split_capture

    mti, _ = mti_bytes(400, 100.0, utc=True, config_head=True)
    frames = [*XbusStreamDecoder().feed(mti)]
    mt = [f for f in frames if f.mid == MID.MT_DATA2]
    odd = mt[50].data[:-15]  # a payload without its UtcTime: another size, the generic path
    swapped = bytearray(mt[60].data)
    swapped[1] ^= 0x01  # its PacketCounter's format bits set (0x1021), same size: the headers' check sends it to
    # the generic path, which reads it as a PacketCounter still
    lost = set(range(100, 110))  # ten samples lost on the line: a gap the counter bears out
    out = bytearray(encode_frame(frames[0].mid, frames[0].data))
    payloads = []
    for k, f in enumerate(mt):
        if k in lost:
            continue
        data = odd if k == 50 else bytes(swapped) if k == 60 else f.data
        payloads.append(data)
        out += encode_frame(MID.MT_DATA2, data)
    (tmp_path / "mti.bin").write_bytes(bytes(out))
    cap = split_capture(bytes(out))
    rows = bulk_samples(cap.payloads, cap.template).row  # type: ignore[union-attr]
    # both paths taken: the odd size by the stream decoder, the changed header in the matrix but not in bulk
    assert sum(not isinstance(m, int) for m in cap.mt) >= 1 and int((rows < 0).sum()) == 1
    got = read_mti_capture(tmp_path / "mti.bin", rate_hz=100.0)
    unwrapper = SampleTimeUnwrapper(period_ticks=100)
    want = [imu_sample_from_mtdata2(decode_mtdata2(data), unwrapper) for data in payloads]
    assert len(got.samples) == len(want) == 390  # 400 less the 10 lost
    assert all(_same(a, b) for a, b in zip(got.samples, want, strict=True))
    assert got.samples[100].t_s - got.samples[99].t_s == pytest.approx(0.11)  # the gap kept, as the driver does
    utc = [u - s.t_s for s, u in zip(got.samples, got.utc_of_day_s, strict=True)]
    assert math.isnan(utc[50]) and sum(math.isnan(u) for u in utc) == 1
    assert max(abs(u - OFFSET_S) for u in utc if not math.isnan(u)) < 1e-6
    assert got.utc_date == "2024-06-01"


@pytest.mark.parametrize("log", NMEA_LOGS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_real_nmea_logs_decode_as_the_driver_does(log: Path) -> None:
    raw = log.read_bytes()
    dev = GpsDevice("serial:/dev/gps-import:4800", clock=lambda: math.nan)
    want = []
    for i, line in enumerate(raw.splitlines(keepends=True)):
        want.extend(dev.on_data(line, float(i)))
    want.extend(dev.on_loss())
    try:
        got = read_nmea_log(log)
    except TrialInputError as e:
        timed = [f.utc_time_s for f in want if math.isfinite(f.utc_time_s)]
        if "steps back" in str(e):  # a clock that steps back with valid fixes on both sides (gpsd's logs of two
            # sessions, bt451 and humminbird-M37): refused naming the line; the driver's fixes do step back
            assert re.match(rf"{re.escape(str(log))}: line \d+: the GPS's UTC time of day steps back", str(e))
            assert any(b < a - 10.0 and a - b < 43200.0 for a, b in itertools.pairwise(timed)), e
            return
        assert not timed, e  # a log with no timed fix at all: the driver has none either
        return
    by_utc: dict[float, Any] = {}
    for f in want:
        by_utc.setdefault(f.utc_time_s, f)
    fields = ("lat_deg", "lon_deg", "alt_m", "fix_quality", "num_sats", "hdop", "speed_mps", "course_deg")
    for f in got.fixes:
        d = by_utc[f.utc_time_s]
        assert repr([getattr(f, k) for k in fields]) == repr([getattr(d, k) for k in fields])
    skipped = sum(n for k, n in got.skipped.items() if k in TIME_SKIPS)
    assert len(got.fixes) + skipped == len(want)


TIME_SKIPS = ("gps: fix without a UTC time", "gps: fix repeated or out of order",
              "gps: fix off the log's clock (its time jumped and came back)",
              "gps: fix before the clock stepped back (no valid fix on that clock)",
              "gps: fix after the clock stepped back (no valid fix on that clock)")


# -- a round trip: emulator bytes, import, replay ------------------------------------------------------------------


@pytest.fixture
def trial(tmp_path: Path) -> dict[str, Any]:
    return write_trial(tmp_path)


def test_round_trip_utc_aligned_import_then_replay(trial: dict[str, Any]) -> None:
    d: Path = trial["dir"]
    res = import_run(d / "mti.bin", d / "gps.nmea", d / "run", autopilot_path=d / "gcs.tlog")
    assert res.alignment == "utc" and res.offset_s == pytest.approx(OFFSET_S, abs=1e-6)
    assert res.summary["mti"]["rate_from"] == "capture"
    c = read_tlog(res.log_path, steps=True)
    assert len(c.imu) == len(trial["src"]) == res.samples
    for got, want in zip(c.imu, trial["src"], strict=True):
        assert got.t_s == pytest.approx(want.t_s, abs=5e-5)  # SampleTimeFine: 0.1 ms ticks
        for a, b in ((got.quat_wxyz, want.quat_wxyz), (got.gyro_frd_radps, want.gyro_frd_radps),
                     (got.accel_frd_mps2, want.accel_frd_mps2), (got.mag_frd, want.mag_frd)):
            assert a == pytest.approx(b, abs=1e-6)  # float32 on the wire
    assert res.skipped["gps: fix before the first MTi sample"] == 1
    assert len(c.gps) == res.fixes == 30  # fixes at 10:00:00.5 .. 10:00:29.5 within the 30 s of samples
    for got in c.gps:
        want = next(f for f in trial["fixes"] if abs(f.utc_time_s - got.utc_time_s) < 1e-6)
        assert got.t_s == pytest.approx(want.utc_time_s - OFFSET_S, abs=1e-9)
        assert got.lat_deg == pytest.approx(want.lat_deg, abs=0.5e-5 / 60 + 1e-9)  # 5 minute decimals
        assert got.lon_deg == pytest.approx(want.lon_deg, abs=0.5e-5 / 60 + 1e-9)
    assert len(c.commands) == res.samples
    assert c.commands[-1].thruster_rpm == pytest.approx(600.0, abs=3.0)  # one PWM microsecond: 2.25 rpm
    assert c.commands[-1].rudder_rad == pytest.approx(0.1, abs=2e-3)
    inp = load_run(res.log_path)
    out = replay(inp, ["baseline", "ins", "mains"])
    assert out.steps == res.samples
    est = out.started("baseline")
    assert est and all(math.isfinite(e.north_m) for e in est)
    fix_ne = inp.origin.to_ned(c.gps[-1].lat_deg, c.gps[-1].lon_deg)
    assert math.hypot(est[-1].north_m - fix_ne[0], est[-1].east_m - fix_ne[1]) < 50.0


def test_offset_without_utc_and_rate_from_the_config(tmp_path: Path) -> None:
    mti, src = mti_bytes(500, 100.0, utc=False, config_head=False)
    nmea, _ = nmea_bytes(Origin(43.1, 5.9, 0.0), 4, UTC0_S + 1.0)
    (tmp_path / "mti.bin").write_bytes(mti)
    (tmp_path / "gps.nmea").write_bytes(nmea)
    with pytest.raises(TrialInputError, match=r"no UtcTime.*offset_s"):
        import_run(tmp_path / "mti.bin", tmp_path / "gps.nmea", tmp_path / "run")
    res = import_run(tmp_path / "mti.bin", tmp_path / "gps.nmea", tmp_path / "run", offset_s=OFFSET_S)
    assert (res.alignment, res.fixes, res.commands) == ("offset", 4, 0)
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["mti"]["rate_from"] == "config" and s["written"]["samples"] == 500
    assert any("model-aided" in n for n in s["notes"])
    c = read_tlog(res.log_path)
    assert c.gps[0].t_s == pytest.approx(MTI_T0_S + 1.0, abs=1e-9)
    assert c.imu[0].t_s == pytest.approx(src[0].t_s, abs=5e-5) and len(c.imu) == len(src)


# -- bad input -------------------------------------------------------------------------------------------------


def test_truncated_and_corrupted_mti_capture_is_counted(tmp_path: Path) -> None:
    mti, _ = mti_bytes(200, 100.0, utc=False, config_head=False)
    frame_len = len(mti) // 200
    bad = bytearray(mti[: -frame_len // 2])  # the last frame cut short
    bad[10 * frame_len + 20] ^= 0xFF  # one frame's checksum broken
    (tmp_path / "mti.bin").write_bytes(bytes(bad))
    got = read_mti_capture(tmp_path / "mti.bin", rate_hz=100.0)
    assert len(got.samples) == 198
    assert got.skipped["mti: frame cut short"] == 1 and got.skipped["mti: frame with a bad checksum"] == 1
    assert ("bad_checksum", 10 * frame_len) in got.rejects
    assert ("truncated", 199 * frame_len) in got.rejects


@pytest.mark.parametrize(("content", "message"), [
    (b"$GPGGA,100000.00,4306.00000,N,00554.00000,E,1,08,1.2,0.0,M,0.0,M,,*4A\r\n" * 5,
     r"mti\.bin: byte 0: expected a raw Xbus capture .*it is text \(an NMEA log"),
    (bytes(range(256)) * 4, r"mti\.bin: byte 0: expected a raw Xbus capture .*1024 bytes without a whole frame"),
    (b"", r"mti\.bin: byte 0: expected a raw Xbus capture"),
])
def test_bad_mti_file_is_refused_with_where_and_what(tmp_path: Path, content: bytes, message: str) -> None:
    (tmp_path / "mti.bin").write_bytes(content)
    with pytest.raises(TrialInputError, match=message):
        read_mti_capture(tmp_path / "mti.bin", rate_hz=100.0)


def test_bad_nmea_file_is_refused_with_where_and_what(tmp_path: Path) -> None:
    mti, _ = mti_bytes(20, 100.0, utc=False, config_head=False)
    (tmp_path / "gps.nmea").write_bytes(mti)
    with pytest.raises(TrialInputError, match=r"gps\.nmea: byte 0: expected an NMEA 0183 log .*binary"):
        read_nmea_log(tmp_path / "gps.nmea")
    (tmp_path / "gps.nmea").write_text("time,lat,lon\n1,2,3\n")
    with pytest.raises(TrialInputError, match=r"gps\.nmea: line 1: .*expected NMEA 0183 sentences"):
        read_nmea_log(tmp_path / "gps.nmea")


def test_repeated_and_out_of_order_nmea_lines_are_skipped_and_counted(tmp_path: Path) -> None:
    nmea, _ = nmea_bytes(Origin(43.1, 5.9, 0.0), 5, UTC0_S)
    epochs = nmea.split(b"$GPGGA")[1:]
    shuffled = b"".join(b"$GPGGA" + e for e in (epochs[0], epochs[1], epochs[1], epochs[3], epochs[2], epochs[4]))
    (tmp_path / "gps.nmea").write_bytes(shuffled + b"$GPGGA,1000")  # and a last line cut short
    got = read_nmea_log(tmp_path / "gps.nmea")
    assert [f.utc_time_s - UTC0_S for f in got.fixes] == [0.0, 1.0, 3.0, 4.0]
    # a repeated epoch is the same epoch to the driver's fix combiner (one fix); the late one is skipped
    assert got.skipped["gps: fix repeated or out of order"] == 1
    assert got.skipped["gps: truncated"] == 1


def test_autopilot_file_of_another_kind_is_refused(trial: dict[str, Any]) -> None:
    d: Path = trial["dir"]
    with pytest.raises(TrialInputError, match=r"gps\.nmea: byte 0: expected a ground-station tlog"):
        import_run(d / "mti.bin", d / "gps.nmea", d / "run", autopilot_path=d / "gps.nmea")
    (d / "other.tlog").write_bytes(b"\x00" * 8 + bytes(range(1, 200)))
    with pytest.raises(TrialInputError, match=r"other\.tlog: no SERVO_OUTPUT_RAW .*expected the autopilot's servo"):
        import_run(d / "mti.bin", d / "gps.nmea", d / "run", autopilot_path=d / "other.tlog")


def test_without_an_autopilot_log_the_ins_replays_and_the_model_aided_say_so(tmp_path: Path) -> None:
    mti, _ = mti_bytes(1000, 100.0, utc=True, config_head=True)
    nmea, fixes = nmea_bytes(Origin(43.1, 5.9, 0.0), 10, UTC0_S)
    (tmp_path / "mti.bin").write_bytes(mti)
    (tmp_path / "gps.nmea").write_bytes(nmea)
    res = import_run(tmp_path / "mti.bin", tmp_path / "gps.nmea", tmp_path / "run")
    assert res.commands == 0 and res.summary["written"]["commands_unknown"] == res.samples == 1000
    assert res.summary["strategies"] == ["ins"]
    inp = load_run(res.log_path)
    assert inp.origin.lat_deg == pytest.approx(fixes[0].lat_deg, abs=1e-6)  # the run's plane: its first fix
    assert all(s.command is not None and math.isnan(s.command.thruster_rpm) for s in inp.contents.steps)
    out = replay(inp, ["ins", "mains", "baseline"])
    assert out.steps == 1000 and out.skipped_no_command == 0
    ins = out.started("ins")
    assert ins and all(math.isfinite(e.north_m) for e in ins)
    assert not any(e.health & NavHealth.REJECTED_INPUT for e in ins)
    for name in ("mains", "baseline"):  # every command unknown: rejected, said in each estimate
        est = out.started(name)
        assert est and all(e.health & NavHealth.REJECTED_INPUT for e in est), name


# -- the other autopilot formats, the PWM maps, a receive-time column -------------------------------------------


def _commands_csv(path: Path, rows: list[str], header: str = "utc,rpm,rudder_deg,stern_plane_rad") -> None:
    path.write_text("# commands logged by the boat's PC\n" + header + "\n" + "\n".join(rows) + "\n")


def test_a_csv_of_commands(trial: dict[str, Any]) -> None:
    d: Path = trial["dir"]
    day = "2024-06-01T"
    rows = [f"{day}09:59:59.8Z,600,5.0,0.0", "garbage,,", f"{day}10:00:10Z,300,-5.0,0.02",
            f"{day}10:00:05Z,1,1,1", f"{day}10:00:20Z,0,0,0"]
    _commands_csv(d / "cmd.csv", rows)
    res = import_run(d / "mti.bin", d / "gps.nmea", d / "run", autopilot_path=d / "cmd.csv")
    assert res.summary["autopilot"]["commands_from"] == "CSV"
    assert res.skipped["autopilot: CSV row unreadable"] == 1
    assert res.skipped["autopilot: CSV row repeated or out of order"] == 1
    assert res.summary["autopilot"]["rejects"] == [["unreadable row", 4], ["out of order", 6]]
    c = read_tlog(res.log_path)
    by_t = {round(x.t_s - MTI_T0_S, 2): x for x in c.commands}
    assert by_t[9.99].thruster_rpm == 600.0 and by_t[9.99].rudder_rad == pytest.approx(math.radians(5.0))
    assert by_t[10.0].thruster_rpm == 300.0 and by_t[10.0].stern_plane_rad == pytest.approx(0.02)
    assert by_t[25.0].thruster_rpm == 0.0 and not by_t[25.0].thruster_on


def test_a_csv_of_commands_without_its_columns_is_refused(tmp_path: Path) -> None:
    from tools.trials.readers import read_autopilot_csv

    _commands_csv(tmp_path / "cmd.csv", ["1,2,3"], header="time,rpm,rudder")
    with pytest.raises(TrialInputError, match=r"cmd\.csv: line 2: the header \(time, rpm, rudder\) lacks a time "
                       r"column \(utc_s, unix_s, utc\), rudder_rad or rudder_deg, stern_plane_rad or stern_plane_deg"):
        read_autopilot_csv(tmp_path / "cmd.csv")
    _commands_csv(tmp_path / "cmd.csv", ["x,y,z,w"])
    with pytest.raises(TrialInputError, match=r"cmd\.csv: line 3: no readable command row"):
        read_autopilot_csv(tmp_path / "cmd.csv")


def test_actuator_output_status_when_no_servo_output_raw(trial: dict[str, Any], tmp_path: Path) -> None:
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    from app.config import load_config
    from drivers.autopilot import command_to_pwm
    from tests.support.trial_recordings import DAY

    d: Path = trial["dir"]
    ap = load_config().links.autopilot
    mav = mav2.MAVLink(None, srcSystem=ap.target_sysid, srcComponent=1)
    act = [0.0] * 32
    act[ap.thruster.channel - 1] = command_to_pwm(450.0, ap.thruster)
    act[ap.rudder.channel - 1] = command_to_pwm(-0.2, ap.rudder)
    act[ap.stern_plane.channel - 1] = command_to_pwm(0.0, ap.stern_plane)
    with open(d / "px4.tlog", "wb") as f:
        for k in range(305):
            us = round((DAY.timestamp() + UTC0_S - 0.2 + 0.1 * k) * 1e6)
            f.write(struct.pack(">Q", us) + mav2.MAVLink_actuator_output_status_message(us, 0xFF, act).pack(mav))
    res = import_run(d / "mti.bin", d / "gps.nmea", d / "run", autopilot_path=d / "px4.tlog")
    assert res.summary["autopilot"]["commands_from"] == "ACTUATOR_OUTPUT_STATUS" and res.commands == res.samples
    c = read_tlog(res.log_path).commands[-1]
    assert c.thruster_rpm == pytest.approx(450.0, abs=3.0) and c.rudder_rad == pytest.approx(-0.2, abs=2e-3)


def test_pwm_map_from_another_vehicle_file(trial: dict[str, Any], tmp_path: Path) -> None:
    d: Path = trial["dir"]
    toml = (Path(__file__).resolve().parents[2] / "config" / "hrc_auv.toml").read_text()
    head, rudder = toml.split("[links.autopilot.rudder]", 1)
    (tmp_path / "reversed.toml").write_text(
        head + "[links.autopilot.rudder]" + rudder.replace("reversed = false", "reversed = true", 1))
    res = import_run(d / "mti.bin", d / "gps.nmea", d / "run", autopilot_path=d / "gcs.tlog",
                     pwm_map=tmp_path / "reversed.toml")
    assert res.summary["autopilot"]["pwm_maps"] == str(tmp_path / "reversed.toml")
    assert read_tlog(res.log_path).commands[-1].rudder_rad == pytest.approx(-0.1, abs=2e-3)  # 0.1 rad logged


@pytest.mark.parametrize("stamp", ["1717236000.125 ", "2024-06-01T10:00:00.125Z,", "2024-06-01 10:00:00.125\t"])
def test_a_receive_time_column_is_dropped(tmp_path: Path, stamp: str) -> None:
    nmea, _ = nmea_bytes(Origin(43.1, 5.9, 0.0), 5, UTC0_S)
    (tmp_path / "plain.nmea").write_bytes(nmea)
    (tmp_path / "rx.nmea").write_bytes(b"".join(stamp.encode() + line for line in nmea.splitlines(keepends=True)))
    plain, rx = read_nmea_log(tmp_path / "plain.nmea"), read_nmea_log(tmp_path / "rx.nmea")
    assert rx.receive_time_lines == 15 and plain.receive_time_lines == 0
    assert all(_same(a, b) for a, b in zip(rx.fixes, plain.fixes, strict=True)) and len(rx.fixes) == 5
    assert rx.skipped == plain.skipped


def _boat_pwm(rpm: float, rudder_rad: float) -> dict[int, int]:
    from app.config import load_config
    from drivers.autopilot import command_to_pwm

    ap = load_config().links.autopilot
    return {ap.thruster.channel: command_to_pwm(rpm, ap.thruster),
            ap.rudder.channel: command_to_pwm(rudder_rad, ap.rudder),
            ap.stern_plane.channel: command_to_pwm(0.0, ap.stern_plane)}


def test_a_dataflash_log(trial: dict[str, Any]) -> None:
    from tests.support.trial_recordings import dataflash_bin

    d: Path = trial["dir"]
    times = [UTC0_S - 0.2 + 0.1 * k for k in range(305)]
    dataflash_bin(d / "ap.bin", times, _boat_pwm(450.0, -0.15), yaw_deg=[10.0] * len(times))
    res = import_run(d / "mti.bin", d / "gps.nmea", d / "run", autopilot_path=d / "ap.bin")
    assert res.summary["autopilot"]["commands_from"] == "RCOU" and res.commands == res.samples == 3000
    assert res.summary["autopilot"]["attitude_records"] == 305
    assert not res.skipped["mti: sample before the autopilot's first output"]
    c = read_tlog(res.log_path).commands
    assert c[-1].thruster_rpm == pytest.approx(450.0, abs=3.0) and c[-1].rudder_rad == pytest.approx(-0.15, abs=2e-3)


def test_a_dataflash_log_without_gps_time_or_garbage_is_refused(tmp_path: Path) -> None:
    from app.config import load_config
    from tests.support.trial_recordings import dataflash_bin
    from tools.trials.readers import read_autopilot_dataflash

    pwm = load_config().links.autopilot
    dataflash_bin(tmp_path / "ap.bin", [UTC0_S + 0.1 * k for k in range(20)], _boat_pwm(0.0, 0.0), gps_time=False)
    with pytest.raises(TrialInputError, match=r"ap\.bin: the DataFlash log holds no GPS time .*cannot be put on UTC"):
        read_autopilot_dataflash(tmp_path / "ap.bin", pwm)
    (tmp_path / "junk.bin").write_bytes(b"\xa3\x95" + bytes(range(256)) * 3)
    with pytest.raises(TrialInputError, match=r"junk\.bin: (byte 0: expected an ArduPilot DataFlash log|no RCOU)"):
        read_autopilot_dataflash(tmp_path / "junk.bin", pwm)


def test_a_corrupted_dataflash_record_is_skipped_and_counted(tmp_path: Path) -> None:
    from app.config import load_config
    from tests.support.trial_recordings import dataflash_bin
    from tools.trials.readers import read_autopilot_dataflash

    dataflash_bin(tmp_path / "ap.bin", [UTC0_S + 0.1 * k for k in range(50)], _boat_pwm(300.0, 0.0))
    data = bytearray((tmp_path / "ap.bin").read_bytes())
    at = data.index(b"\xa3\x95\x83", len(data) // 2)  # an RCOU record's head, mid-log
    data[at:at + 2] = b"\x00\x00"
    (tmp_path / "ap.bin").write_bytes(bytes(data))
    got = read_autopilot_dataflash(tmp_path / "ap.bin", load_config().links.autopilot)
    assert len(got.commands) == 49
    assert got.skipped["autopilot: DataFlash bad bytes skipped"] > 0


def _decoder_view(data: bytes) -> tuple[list[tuple[int, bytes, int]], int, int, list[tuple[str, int]]]:
    dec = XbusStreamDecoder(keep_rejects=True)
    frames = [*dec.feed(data), *dec.finish()]
    return ([(f.mid, f.data, f.offset) for f in frames], dec.counters.bad_checksum, dec.counters.truncated,
            [(k, o) for k, o, _ in dec.rejects])


def _split_view(data: bytes) -> tuple[list[tuple[int, bytes, int]], int, int, list[tuple[str, int]]]:
    from tools.trials.xbus_bulk import split_capture

    cap = split_capture(data)
    frames = [(f.mid, f.data, f.offset) for f in cap.frames]
    frames += [(MID.MT_DATA2, row.tobytes(), int(o)) for row, o in zip(cap.payloads, cap.row_offsets, strict=True)]
    return sorted(frames, key=lambda f: f[2]), cap.bad_checksum, cap.truncated, cap.rejects


def test_split_capture_finds_the_frames_the_stream_decoder_finds_on_damaged_captures() -> None:
    """tools.trials.xbus_bulk.split_capture takes the runs of like frames as one matrix; on 60 seeded damaged
    copies of a capture (bits flipped, bytes cut, garbage and preambles inserted, stretches repeated) it gives
    what one XbusStreamDecoder fed the whole copy gives: the frames, their offsets, the counts and the rejects."""
    import random

    from tools.trials.xbus_bulk import split_capture

    mti, _ = mti_bytes(300, 100.0, utc=True, config_head=True)
    assert len(split_capture(mti).payloads) == 299  # undamaged: one run after the first MTData2
    rng = random.Random(27)
    for _ in range(60):
        b = bytearray(mti)
        for _ in range(rng.randint(1, 6)):
            i = rng.randrange(len(b))
            op = rng.randrange(5)
            if op == 0:
                b[i] ^= 1 << rng.randrange(8)
            elif op == 1:
                del b[i:i + rng.randint(1, 200)]
            elif op == 2:
                b[i:i] = rng.randbytes(rng.randint(1, 40))
            elif op == 3:
                b[i:i] = bytes.fromhex("FAFF36") + rng.randbytes(rng.randint(0, 130))  # a false frame start
            else:
                j = rng.randrange(len(b))
                b[i:i] = b[j:j + rng.randint(1, 500)]
        data = bytes(b)
        assert _split_view(data) == _decoder_view(data)


def test_a_clean_tlog_through_the_scan_reads_as_through_pymavlink(tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """GIVEN a ground station's tlog with the autopilot's SERVO_OUTPUT_RAW (some without a mapped channel),
    ATTITUDE and ACTUATOR_OUTPUT_STATUS, another system's, and other traffic WHEN read through the compiled scan
    and through pymavlink's reader THEN the same commands, yaw, counts and source; a damaged copy is not the
    scan's to read (pymavlink's reader counts what it skips)."""
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    from app.config import load_config
    from drivers.autopilot import command_to_pwm
    from tests.support.trial_recordings import DAY
    from tools.trials import readers

    ap = load_config().links.autopilot
    mine = mav2.MAVLink(None, srcSystem=ap.target_sysid, srcComponent=1)
    other = mav2.MAVLink(None, srcSystem=ap.target_sysid + 1, srcComponent=1)
    rec = bytearray()
    for k in range(400):
        us = round((DAY.timestamp() + UTC0_S + 0.05 * k) * 1e6) + (k % 4)  # the link bits set too
        pwm = [0] * 16
        pwm[ap.thruster.channel - 1] = command_to_pwm(300.0 + k, ap.thruster)
        pwm[ap.rudder.channel - 1] = command_to_pwm(0.3 * math.sin(k / 30), ap.rudder)
        pwm[ap.stern_plane.channel - 1] = 0 if k % 37 == 0 else command_to_pwm(-0.1, ap.stern_plane)
        msgs = [mav2.MAVLink_servo_output_raw_message(us & 0xFFFFFFFF, 0, *pwm), mav2.MAVLink_heartbeat_message(
            12, 3, 0, 0, 4, 3)]
        if k % 2:
            msgs.append(mav2.MAVLink_attitude_message(k, 0.01, -0.02, math.remainder(k / 50, 2 * math.pi),
                                                      0.0, 0.0, 0.1))
        if k % 3 == 0:
            act = [float(p) for p in pwm] + [0.0] * 16
            msgs.append(mav2.MAVLink_actuator_output_status_message(us, 0xFF, act))
        for m in msgs:
            rec += struct.pack(">Q", us) + m.pack(mine)
        rec += struct.pack(">Q", us) + mav2.MAVLink_servo_output_raw_message(0, 0, *([1500] * 16)).pack(other)
    clean = tmp_path / "gcs.tlog"
    clean.write_bytes(bytes(rec))
    fast = readers._tlog_clean_scan(clean, bytes(rec), ap)
    monkeypatch.setattr(readers, "_tlog_clean_scan", lambda *_a: None)
    slow = readers.read_autopilot_tlog(clean, ap)
    assert fast is not None and len(fast.commands) == 400 - 11 and len(fast.yaw_t_s) == 200
    for f in ("commands", "yaw_t_s", "yaw_rad", "skipped", "source", "at", "yaw_at"):
        assert getattr(fast, f) == getattr(slow, f), f
    assert fast.skipped == {"autopilot: SERVO_OUTPUT_RAW without the mapped channels": 11,
                            "autopilot: ACTUATOR_OUTPUT_STATUS without the mapped channels": 4,
                            "autopilot: ACTUATOR_OUTPUT_STATUS (SERVO_OUTPUT_RAW used)": 130}
    damaged = bytes(rec[:5000]) + b"\x00garbage\xfd" + bytes(rec[5000:])
    assert readers._tlog_clean_scan(clean, damaged, ap) is None
