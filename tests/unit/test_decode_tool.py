"""``hrc-auv decode``: real captures (gpsd's NMEA logs, the MTi-300 golden packets) as text, binary and hex
dumps; the counts at the end match what is in the file; a missing or unreadable file exits with 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tools.cli import main

pytestmark = pytest.mark.portable  # numbers against references and each other (make test-portable)

DATA = Path(__file__).resolve().parent.parent / "data"
NMEA = DATA / "nmea"
GOLDEN = DATA / "xsens_mti300_golden_packets.json"


def _run_json(capsys: pytest.CaptureFixture[str], *argv: str) -> list[dict]:
    assert main(["decode", *argv, "--json"]) == 0
    return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


def test_nmea_real_capture_json(capsys: pytest.CaptureFixture[str]) -> None:
    """garmin48.log: 92 sentences, one GSV cut short on line 84 (its checksum lost a digit)."""
    out = _run_json(capsys, "nmea", str(NMEA / "garmin48.log"))
    counts = out[-1]
    assert counts["type"] == "counts" and counts["format"] == "text"
    assert (counts["frames"], counts["good"], counts["bad_checksum"], counts["truncated"]) == (92, 91, 0, 1)
    assert counts["comment_lines"] == 14
    fixes = [o for o in out if o["type"] == "fix"]
    assert len(fixes) == counts["fixes"] == counts["valid_fixes"] == 7
    assert fixes[0]["utc_time_s"] == 22 * 3600 + 53 * 60 + 8
    assert fixes[0]["lat_deg"] == pytest.approx(-(45 + 27.458 / 60), abs=1e-12)
    (reject,) = [o for o in out if o["type"] == "reject"]
    assert reject["line"] == 84 and reject["reason"] == "truncated" and reject["raw"].endswith("*7")


def test_nmea_real_capture_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["decode", "nmea", str(NMEA / "ublox-zed-f9p-nmea.log")]) == 0
    text = capsys.readouterr().out
    assert "frames 1015, good 1015, bad_checksum 0, truncated 0" in text
    assert "00:39:56.00" in text and "-45.87756717" in text


def test_nmea_hex_dump_one_sentence_per_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """GIVEN the first 20 sentences of the SiRF capture as a hex dump, one of them with a wrong checksum and
    one cut in half, THEN each line is judged alone and the counts say so."""
    lines = [ln for ln in (NMEA / "sirfstarv-nmea.log").read_bytes().splitlines() if ln.startswith(b"$")][:20]
    lines[3] = lines[3][:-2] + (b"00" if lines[3][-2:] != b"00" else b"11")
    lines[7] = lines[7][: len(lines[7]) // 2]
    dump = tmp_path / "gps.hex"
    dump.write_text("# SiRF, one sentence per line\n" + "\n".join(ln.hex(" ") for ln in lines) + "\n")
    out = _run_json(capsys, "nmea", str(dump), "--sentences")
    counts = out[-1]
    assert counts["format"] == "hex"
    assert (counts["frames"], counts["good"], counts["bad_checksum"], counts["truncated"]) == (20, 18, 1, 1)
    assert [o["line"] for o in out if o["type"] == "reject"] == [5, 9]  # comment line first
    assert sum(o["type"] == "sentence" for o in out) == 18
    assert counts["fixes"] >= 3


def _golden_frames() -> list[dict]:
    if not GOLDEN.exists():
        pytest.skip(f"{GOLDEN} missing (the Xbus tests copy the MTi-300 golden packets there)")
    return json.loads(GOLDEN.read_text())["packets"]


def test_xbus_hex_dump_of_the_golden_packets(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    packets = _golden_frames()
    lines = [p["frame_hex"] for p in packets]
    bad = bytearray.fromhex(lines[0])
    bad[10] ^= 0x01  # one bit error in the data
    cut = bytes.fromhex(lines[1])[:40]
    dump = tmp_path / "mti.hex"
    dump.write_text("\n".join([*lines, bad.hex(" "), cut.hex()]) + "\n")
    out = _run_json(capsys, "xbus", str(dump))
    counts = out[-1]
    assert counts["format"] == "hex"
    assert (counts["frames"], counts["good"], counts["bad_checksum"], counts["truncated"]) == (8, 6, 1, 1)
    frames = [o for o in out if o["type"] == "frame"]
    assert [f["packets"]["PacketCounter"] for f in frames] == [p["reference"]["PacketCounter"] for p in packets]
    assert frames[0]["packets"]["Quaternion"] == pytest.approx(packets[0]["reference"]["Quaternion"], abs=1e-7)
    assert [(o["line"], o["reason"]) for o in out if o["type"] == "reject"] == [(7, "bad_checksum"), (8, "truncated")]


def test_xbus_binary_capture_with_line_noise(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    packets = _golden_frames()
    cap = tmp_path / "mti.bin"
    cap.write_bytes(b"".join(b"\x00\x13noise" + bytes.fromhex(p["frame_hex"]) for p in packets))
    out = _run_json(capsys, "xbus", str(cap), "--ned")
    counts = out[-1]
    assert counts["format"] == "binary"
    assert (counts["frames"], counts["good"], counts["mtdata2"]) == (6, 6, 6)
    assert counts["garbage_bytes"] == 6 * len(b"\x00\x13noise")
    first = next(o for o in out if o["type"] == "frame")
    assert first["imu"]["t_s"] == pytest.approx(packets[0]["reference"]["SampleTimeFine"] / 1e4)


def test_wrong_protocol_gets_a_hint_and_exits_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # the file was read: finding no frame in it is the command's answer (1), not bad input (2)
    assert main(["decode", "xbus", str(NMEA / "garmin17n.log")]) == 1
    err = capsys.readouterr().err
    assert "no valid xbus frame" in err and "decode nmea" in err


def test_no_valid_frame_exits_1_and_still_writes_the_counts(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    cap = tmp_path / "bad.hex"
    cap.write_text("FA FF 30 00 00\n")  # a WakeUpAck frame with a wrong checksum (D1 is right)
    assert main(["decode", "xbus", str(cap), "--json"]) == 1
    out = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert out[-1]["type"] == "counts" and out[-1]["good"] == 0 and out[-1]["bad_checksum"] == 1
    cap.write_text("FA FF 30 00 D1\n")  # the same frame, checksum right: exit 0
    assert main(["decode", "xbus", str(cap), "--json"]) == 0


def test_a_bad_option_exits_2_naming_it(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["decode", "xbus", str(NMEA / "garmin17n.log"), "--sentences"]) == 2
    assert "--sentences" in capsys.readouterr().err
    assert main(["decode", "ubx", "capture.bin"]) == 2
    assert "'ubx'" in capsys.readouterr().err


@pytest.mark.parametrize("what", ["missing", "directory", "empty"])
def test_unusable_file_exits_2_with_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                  what: str) -> None:
    path = tmp_path / "capture.bin"
    if what == "directory":
        path.mkdir()
    elif what == "empty":
        path.write_bytes(b"")
    assert main(["decode", "nmea", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err
    assert {"missing": "no such file", "directory": "is a directory", "empty": "empty"}[what] in err
