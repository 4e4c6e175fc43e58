"""MT Manager's ASCII export (tools.trials.mt_manager): the samples the Xbus capture of the same messages gives,
within the text's printed precision; the reader chosen by content; bad files refused with where and what; lines
that do not read skipped and counted; clock jumps placed by the counter and counted, in both readers."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import pytest

from drivers.vocab.geo import Origin
from drivers.xbus import MID, XbusStreamDecoder, encode_frame
from tests.support.trial_recordings import MT_MANAGER_HEADER, OFFSET_S, UTC0_S, mt_manager_text, mti_bytes, nmea_bytes
from tools.trials.importer import import_run
from tools.trials.mt_manager import read_mt_manager_text, read_mti
from tools.trials.readers import TrialInputError, read_mti_capture

N = 300  # 3 s at 100 Hz


def _close(a: tuple[float, ...], b: tuple[float, ...], tol: float) -> bool:
    return all(abs(x - y) <= tol for x, y in zip(a, b, strict=True))


@pytest.fixture(scope="module")
def capture() -> bytes:
    return mti_bytes(N, 100.0, utc=True, config_head=True)[0]


def test_export_gives_the_captures_samples_within_its_printed_precision(tmp_path: Path, capture: bytes) -> None:
    """6 decimals (MT Manager's default): each value within 5e-7 of the float32 the capture carries; after the
    driver's frame conversions (a quaternion's components summed in pairs times sqrt(1/2), angles through atan2
    and asin) within 1e-6 and 1e-5 rad. Times, counters, status and UTC are integers: exact."""
    (tmp_path / "mti.bin").write_bytes(capture)
    (tmp_path / "mti.txt").write_text(mt_manager_text(capture))
    want = read_mti_capture(tmp_path / "mti.bin", rate_hz=50.0)
    got = read_mt_manager_text(tmp_path / "mti.txt", rate_hz=50.0)  # the header's 100 Hz, not this
    assert (got.rate_hz, got.rate_source, got.source, got.ignored_columns) == (100.0, "export", "mt-manager-text", [])
    assert len(got.samples) == len(want.samples) == N and not got.skipped
    for a, b in zip(got.samples, want.samples, strict=True):
        assert (a.t_s, a.packet_counter, a.sample_time_fine, a.status_word) == (
            b.t_s, b.packet_counter, b.sample_time_fine, b.status_word)
        assert _close(a.quat_wxyz, b.quat_wxyz, 1e-6)
        for u, v in ((a.gyro_frd_radps, b.gyro_frd_radps), (a.accel_frd_mps2, b.accel_frd_mps2),
                     (a.mag_frd, b.mag_frd), (a.free_accel_ned_mps2, b.free_accel_ned_mps2)):
            assert _close(u, v, 5e-7 + 1e-12 * max(map(abs, v)))
        assert _close((a.roll_rad, a.pitch_rad, a.heading_rad), (b.roll_rad, b.pitch_rad, b.heading_rad), 1e-5)
    assert got.utc_of_day_s == want.utc_of_day_s and got.utc_date == want.utc_date == "2024-06-01"


def test_euler_columns_comma_separated_and_fewer_decimals(tmp_path: Path, capture: bytes) -> None:
    """Roll, Pitch, Yaw (deg, 4 decimals: 5e-5 deg, 8.7e-7 rad), commas: the same angles; the quaternion is
    the Euler angles' (the same rotation, its sign free)."""
    (tmp_path / "mti.bin").write_bytes(capture)
    (tmp_path / "mti.csv").write_text(mt_manager_text(capture, sep=",", decimals=4, euler=True))
    want = read_mti_capture(tmp_path / "mti.bin", rate_hz=100.0)
    got = read_mt_manager_text(tmp_path / "mti.csv", rate_hz=100.0)
    assert len(got.samples) == N
    for a, b in zip(got.samples, want.samples, strict=True):
        assert _close((a.roll_rad, a.pitch_rad, a.heading_rad), (b.roll_rad, b.pitch_rad, b.heading_rad), 2e-6)
        sign = math.copysign(1.0, sum(x * y for x, y in zip(a.quat_wxyz, b.quat_wxyz, strict=True)))
        assert _close(tuple(sign * x for x in a.quat_wxyz), b.quat_wxyz, 2e-6)


def test_import_chooses_the_reader_by_content_not_by_name(tmp_path: Path, capture: bytes) -> None:
    nmea, _ = nmea_bytes(Origin(43.1, 5.9, 0.0), 3, UTC0_S + 0.5)
    (tmp_path / "gps.nmea").write_bytes(nmea)
    (tmp_path / "export.bin").write_text(mt_manager_text(capture))  # text, named as a capture
    (tmp_path / "capture.txt").write_bytes(capture)  # a capture, named as text
    assert read_mti(tmp_path / "export.bin", rate_hz=100.0).source == "mt-manager-text"
    assert read_mti(tmp_path / "capture.txt", rate_hz=100.0).source == "xbus"
    res = import_run(tmp_path / "export.bin", tmp_path / "gps.nmea", tmp_path / "run")
    assert res.alignment == "utc" and res.offset_s == pytest.approx(OFFSET_S, abs=1e-6)
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert (s["mti"]["format"], s["mti"]["rate_from"], s["written"]["samples"]) == ("mt-manager-text", "export", N)


@pytest.mark.parametrize(("text", "message"), [
    ("\n".join(MT_MANAGER_HEADER) + "\n", r"mti\.txt: line 6: expected MT Manager's column line .*the file ends"),
    ("// Update Rate: 100.0Hz\nPacketCounter\tQuat_q0\tQuat_q1\tQuat_q2\tQuat_q3\n1\t1\t0\t0\t0\n",
     r"mti\.txt: line 2: the column line \(PacketCounter, Quat_q0.*\) lacks SampleTimeFine: expected MT Manager"),
    ("PacketCounter,SampleTimeFine,Acc_X,Acc_Y,Acc_Z\n1,100,0,0,9.8\n",
     r"mti\.txt: line 1: .* lacks an orientation \(Quat_q0\.\.Quat_q3, or Roll, Pitch, Yaw\)"),
    ("PacketCounter\tSampleTimeFine\tRoll\tPitch\tYaw\n1\t100\tabc\t0\t0\n2\t200\t0\n",
     r"mti\.txt: line 2: a value is not a number: expected lines of the columns' values"),
    ("PacketCounter\tSampleTimeFine\tRoll\tPitch\tYaw\n",
     r"mti\.txt: line 2: no data line: expected lines of the columns' values"),
    ("// Coordinate system: NED\nPacketCounter\tSampleTimeFine\tRoll\tPitch\tYaw\tFreeAcc_E\tFreeAcc_N\tFreeAcc_U\n",
     r"mti\.txt: line 2: the header says the local frame is NED but the free acceleration's columns are ENU's"),
])
def test_bad_export_is_refused_with_where_and_what(tmp_path: Path, text: str, message: str) -> None:
    (tmp_path / "mti.txt").write_text(text)
    with pytest.raises(TrialInputError, match=message):
        read_mti(tmp_path / "mti.txt", rate_hz=100.0)


def test_lines_that_do_not_read_are_skipped_counted_and_located(tmp_path: Path, capture: bytes) -> None:
    lines = mt_manager_text(capture).splitlines()
    head = len(MT_MANAGER_HEADER) + 1  # lines[head] is the data's first line, line head + 1 of the file
    lines[head + 10] = lines[head + 10].replace("\t", "\tx", 3)  # a value that is not a number
    lines[head + 20] = "\t".join(lines[head + 20].split("\t")[:5])  # cut short
    f = lines[head + 30].split("\t")
    f[1] = ""  # no SampleTimeFine
    lines[head + 30] = "\t".join(f)
    lines.insert(head + 40, "ExtraColumn")  # a stray line: fewer fields
    (tmp_path / "mti.txt").write_text("\n".join(lines) + "\n")
    got = read_mt_manager_text(tmp_path / "mti.txt", rate_hz=100.0)
    assert len(got.samples) == N - 3
    assert dict(got.skipped) == {
        "mti: export line skipped: a value is not a number": 1,
        "mti: export line skipped: fewer fields than the column line names": 2,
        "mti: export line skipped: no SampleTimeFine or no orientation": 1}
    assert [line for _, line in got.rejects] == [head + 11, head + 21, head + 31, head + 41]


def _with_clock_jump(capture: bytes, at: int, jump_ticks: int) -> bytes:
    """The capture with SampleTimeFine moved by ``jump_ticks`` from message ``at`` on (its counter runs on)."""
    out = bytearray()
    k = 0
    for f in XbusStreamDecoder().feed(capture):
        data = bytearray(f.data)
        if f.mid == MID.MT_DATA2:
            if k >= at:
                # SampleTimeFine is the second packet (after PacketCounter's 3 + 2 bytes), its value 4 bytes
                stf = int.from_bytes(data[8:12], "big")
                data[8:12] = ((stf + jump_ticks) & 0xFFFFFFFF).to_bytes(4, "big")
            k += 1
        out += encode_frame(f.mid, bytes(data))
    return bytes(out)


@pytest.mark.parametrize("jump_ticks", [50_000, -2_000_000])  # 5 s ahead; back 200 s (a clock reset)
def test_a_clock_jump_is_placed_by_the_counter_and_counted_in_both_readers(tmp_path: Path, capture: bytes,
                                                                          jump_ticks: int) -> None:
    """As the driver does (drivers.xbus.SampleTimeUnwrapper): a SampleTimeFine step the PacketCounter does not
    bear out moves the timeline by the counter's step, and counts; the clock then runs on from its new value."""
    jumped = _with_clock_jump(capture, 150, jump_ticks)
    (tmp_path / "mti.bin").write_bytes(jumped)
    (tmp_path / "mti.txt").write_text(mt_manager_text(jumped))
    for got in (read_mti_capture(tmp_path / "mti.bin", rate_hz=100.0),
                read_mt_manager_text(tmp_path / "mti.txt", rate_hz=100.0)):
        t = [s.t_s for s in got.samples]
        assert len(t) == N
        assert all(b - a == pytest.approx(0.01, abs=1e-9) for a, b in itertools.pairwise(t))
        key = "mti: SampleTimeFine jumps (placed by the counter, as the driver does)"
        assert got.skipped[key] == 1, got.skipped
