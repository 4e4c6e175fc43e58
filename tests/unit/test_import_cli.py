"""``hrc-auv import`` through the dispatcher: a run folder written, then replayed by ``hrc-auv replay``; a file
refused with exit status 2 and its message."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest

from tests.support.trial_recordings import OFFSET_S, write_trial
from tools.cli import EXIT_OK, EXIT_USAGE, main


@pytest.fixture
def trial(tmp_path: Path) -> dict[str, Any]:
    return write_trial(tmp_path)


def test_import_then_replay(trial: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    d: Path = trial["dir"]
    rc = main(["import", "--mti", str(d / "mti.bin"), "--gps", str(d / "gps.nmea"), "--autopilot",
               str(d / "gcs.tlog"), "-o", str(d / "run")])
    out = capsys.readouterr().out
    assert rc == EXIT_OK, out
    assert "3000 MTi samples, 30 fixes, 3000 commands (aligned by utc" in out
    assert "skipped 1: gps: fix before the first MTi sample" in out
    s = json.loads((d / "run" / "summary.json").read_text())
    assert s["time"]["offset_s"] == pytest.approx(OFFSET_S, abs=1e-6)
    rc = main(["replay", str(d / "run" / "run.tlog"), "--strategy", "baseline,mains", "--no-plot", "--json"])
    assert rc == EXIT_OK
    assert (d / "run" / "replay" / "nav.csv").is_file()


def test_import_refuses_a_swapped_file(trial: dict[str, Any], capsys: pytest.CaptureFixture[str]) -> None:
    d: Path = trial["dir"]
    rc = main(["import", "--mti", str(d / "gps.nmea"), "--gps", str(d / "mti.bin"), "-o", str(d / "run")])
    assert rc == EXIT_USAGE
    err = capsys.readouterr().err
    assert "gps.nmea: byte 0: expected a raw Xbus capture" in err
    assert not (d / "run").exists()


def test_import_with_auto_offset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tests.support.trial_recordings import turning_trial

    turning_trial(tmp_path, 3, OFFSET_S + 4.2, duration_s=300.0)
    rc = main(["import", "--mti", str(tmp_path / "mti.bin"), "--gps", str(tmp_path / "gps.nmea"), "--offset-s",
               "auto", "-o", str(tmp_path / "run")])
    out = capsys.readouterr().out
    assert rc == EXIT_OK, out
    assert "(aligned by auto, offset " in out and "(GPS course) against" in out and "standard error" in out


def test_import_refuses_a_bad_offset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["import", "--mti", "m", "--gps", "g", "--offset-s", "soon", "-o", str(tmp_path / "run")])
    assert rc == EXIT_USAGE
    assert "'soon': seconds (a finite number) or 'auto' expected" in capsys.readouterr().err


def test_import_with_a_second_clock_for_the_autopilot_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tests.support.trial_recordings import turning_trial

    turning_trial(tmp_path, 4, OFFSET_S + 3.1, duration_s=200.0, attitude=True, autopilot_clock_ahead_s=-61.5)
    rc = main(["import", "--mti", str(tmp_path / "mti.bin"), "--gps", str(tmp_path / "gps.nmea"), "--autopilot",
               str(tmp_path / "gcs.tlog"), "--offset-s", str(OFFSET_S + 3.1), "--autopilot-offset-s", "auto",
               "-o", str(tmp_path / "run")])
    out = capsys.readouterr().out
    assert rc == EXIT_OK, out
    got = re.search(r"the autopilot log on its own clock: offset [\d.]+ s \(([-+.\d]+) s from the GPS's, auto\)", out)
    assert got is not None and abs(float(got.group(1)) + 61.5) < 0.01, out  # the stamping delay: 2.5 ms
    assert "(ATTITUDE yaw) against" in out
