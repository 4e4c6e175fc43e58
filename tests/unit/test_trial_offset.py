"""``offset_s="auto"``: the clock offset between the MTi's capture and the UTC-stamped streams, estimated from
the heading turns (tools.trials.offset), on trials of legs and turns with a known offset, and its refusals.

Accuracy on these trials (10 min of 100 Hz MTi; legs of 15..45 s, turns at 6..12 deg/s): against the
autopilot's ATTITUDE yaw at 10 Hz, within 3.5 ms (standard error 1 ms; the 2.5 ms mean is the ground
station's stamping delay, 0..5 ms, which the offset rightly takes in); against the GPS course at 1 Hz with
0.5 deg of noise, within 12 ms (standard error 21..24 ms)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.config import load_config
from tests.support.trial_recordings import OFFSET_S, turning_trial
from tools.trials.importer import estimate_offset, import_run
from tools.trials.offset import OffsetError, estimate_shift
from tools.trials.readers import TrialInputError, read_autopilot_tlog, read_mti_capture, read_nmea_log


def _true_offset(seed: int) -> float:
    return OFFSET_S + 2.0 + 1.37 * seed  # several seconds off the nominal, a different fraction each seed


@pytest.mark.parametrize("seed", range(5))
def test_offset_from_the_gps_course_within_20_ms(tmp_path: Path, seed: int) -> None:
    turning_trial(tmp_path, seed, _true_offset(seed), duration_s=600.0)
    mti = read_mti_capture(tmp_path / "mti.bin", rate_hz=100.0)
    off, est = estimate_offset(mti, read_nmea_log(tmp_path / "gps.nmea"), None)
    assert "GPS course" in est.source
    assert abs(off - _true_offset(seed)) < 0.020
    assert abs(off - _true_offset(seed)) < 3 * est.std_error_s < 0.1
    assert est.correlation > 0.95 and est.runner_up < 0.6


@pytest.mark.parametrize("seed", range(5))
def test_offset_from_the_autopilot_yaw_within_20_ms(tmp_path: Path, seed: int) -> None:
    turning_trial(tmp_path, seed, _true_offset(seed), duration_s=300.0, attitude=True)
    mti = read_mti_capture(tmp_path / "mti.bin", rate_hz=100.0)
    ap = read_autopilot_tlog(tmp_path / "gcs.tlog", load_config().links.autopilot)
    off, est = estimate_offset(mti, read_nmea_log(tmp_path / "gps.nmea"), ap)
    assert "ATTITUDE" in est.source
    # the ground station stamps each record 0..5 ms late: the offset takes that in
    assert abs(off - (_true_offset(seed) + 0.0025)) < 0.005
    assert est.std_error_s < 0.005


def test_import_with_auto_offset_writes_the_estimate(tmp_path: Path) -> None:
    true = _true_offset(1)
    turning_trial(tmp_path, 1, true, duration_s=300.0)
    res = import_run(tmp_path / "mti.bin", tmp_path / "gps.nmea", tmp_path / "run",
                     autopilot_path=tmp_path / "gcs.tlog", offset_s="auto")
    assert res.alignment == "auto" and abs(res.offset_s - true) < 0.05
    s = json.loads((tmp_path / "run" / "summary.json").read_text())["time"]
    assert s["alignment"] == "auto" and s["offset_s"] == res.offset_s and s["utc_offset_s"] is None
    assert "GPS course" in s["estimate"]["source"] and 0 < s["estimate"]["std_error_s"] < 0.1
    assert res.fixes > 250


def _mti(heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return 100.0 + np.arange(len(heading)) / 100.0, heading


def test_no_turns_is_refused() -> None:
    t, psi = _mti(np.full(30000, 0.3))
    u = np.arange(5000.0, 5300.0)
    with pytest.raises(OffsetError, match=r"gps: the MTi.s heading hardly turns.*give offset_s"):
        estimate_shift(t, psi, u, np.full(len(u), 0.3) + np.random.default_rng(0).normal(0, 0.01, len(u)),
                       source="gps")


def test_a_repeated_pattern_is_refused_as_ambiguous() -> None:
    t = 100.0 + np.arange(60000) / 100.0  # 10 min of a zigzag of period 60 s: any period off fits as well
    psi = 0.8 * np.sin(2 * np.pi * t / 60.0)
    u = np.arange(5000.0, 5600.0)
    ref = 0.8 * np.sin(2 * np.pi * (u - 4900.0) / 60.0) + np.random.default_rng(1).normal(0, 0.005, len(u))
    with pytest.raises(OffsetError, match=r"gps: the correlation is ambiguous: .*repeated pattern"):
        estimate_shift(t, psi, u, ref, source="gps")


def test_unrelated_headings_are_refused() -> None:
    rng = np.random.default_rng(2)
    t = 100.0 + np.arange(60000) / 100.0
    psi = np.cumsum(rng.normal(0, 0.01, len(t)))
    u = np.arange(5000.0, 5600.0)
    ref = np.cumsum(rng.normal(0, 0.1, len(u)))
    with pytest.raises(OffsetError, match=r"gps: (no clear correlation|the correlation is ambiguous)"):
        estimate_shift(t, psi, u, ref, source="gps")


# -- a second clock: the autopilot log's own (a ground station's computer, an autopilot's) ---------------------

AHEAD_S = 37.25  # the ground station's clock ahead of UTC


def test_the_autopilot_log_on_a_clock_of_its_own(tmp_path: Path) -> None:
    """GIVEN a trial whose ground station's clock runs AHEAD_S ahead of UTC (its ATTITUDE logged) WHEN imported
    with the GPS's offset alone THEN the commands land AHEAD_S late (1700 samples before the first output
    skipped); with ``autopilot_offset_s`` given none is; with ``"auto"`` it is estimated from the ATTITUDE yaw
    within 5 ms of the true one plus the 2.5 ms mean stamping delay (measured 0.83 ms off on this seed,
    0.07-0.83 ms on seeds 0-4, standard error 1.2-1.5 ms), and both the GPS course (``offset_s="auto"``) and
    the yaw at once recover each clock."""
    true = _true_offset(2)
    turning_trial(tmp_path, 2, true, duration_s=300.0, attitude=True, autopilot_clock_ahead_s=AHEAD_S)
    d = tmp_path
    one = import_run(d / "mti.bin", d / "gps.nmea", d / "one", autopilot_path=d / "gcs.tlog", offset_s=true)
    # 37.25 s late less the 20 s the tlog starts before the MTi, to its whole UTC second: 17.25..18.25 s
    assert 1725 <= one.skipped["mti: sample before the autopilot's first output"] <= 1825
    given = import_run(d / "mti.bin", d / "gps.nmea", d / "given", autopilot_path=d / "gcs.tlog", offset_s=true,
                       autopilot_offset_s=true + AHEAD_S)
    assert "mti: sample before the autopilot's first output" not in given.skipped
    assert given.autopilot_alignment == "offset" and given.commands == given.samples == 30000
    auto = import_run(d / "mti.bin", d / "gps.nmea", d / "auto", autopilot_path=d / "gcs.tlog", offset_s=true,
                      autopilot_offset_s="auto")
    assert auto.autopilot_alignment == "auto" and auto.autopilot_estimate is not None
    assert abs(auto.autopilot_offset_s - (true + AHEAD_S + 0.0025)) < 0.005  # type: ignore[operator]
    s = json.loads((d / "auto" / "summary.json").read_text())["time"]["autopilot"]
    assert s["alignment"] == "auto" and s["offset_s"] == auto.autopilot_offset_s
    assert abs(s["less_gps_offset_s"] - AHEAD_S) < 0.01 and "ATTITUDE yaw" in s["estimate"]["source"]
    both = import_run(d / "mti.bin", d / "gps.nmea", d / "both", autopilot_path=d / "gcs.tlog", offset_s="auto",
                      autopilot_offset_s="auto")
    assert both.estimate is not None and "GPS course" in both.estimate.source  # not the autopilot's yaw
    assert abs(both.offset_s - true) < 0.02
    assert abs(both.autopilot_offset_s - (true + AHEAD_S + 0.0025)) < 0.005  # type: ignore[operator]
    # the one-clock import's summary says so
    assert json.loads((d / "one" / "summary.json").read_text())["time"]["autopilot"]["alignment"] == "gps"


def test_an_autopilot_offset_it_cannot_estimate_is_refused(tmp_path: Path) -> None:
    """Without ATTITUDE in the tlog, or without an autopilot log at all, ``autopilot_offset_s="auto"`` is refused
    naming the file and what would do."""
    true = _true_offset(0)
    turning_trial(tmp_path, 0, true, duration_s=120.0)
    d = tmp_path
    with pytest.raises(TrialInputError, match=r"gcs\.tlog: 0 ATTITUDE records with a yaw \(100 needed\).*"
                                              r"give autopilot_offset_s in seconds"):
        import_run(d / "mti.bin", d / "gps.nmea", d / "r", autopilot_path=d / "gcs.tlog", offset_s=true,
                   autopilot_offset_s="auto")
    with pytest.raises(TrialInputError, match="autopilot_offset_s 'auto': given without an autopilot log"):
        import_run(d / "mti.bin", d / "gps.nmea", d / "r", offset_s=true, autopilot_offset_s="auto")
    with pytest.raises(TrialInputError, match=r"autopilot_offset_s nan: a finite number of seconds or 'auto'"):
        import_run(d / "mti.bin", d / "gps.nmea", d / "r", autopilot_path=d / "gcs.tlog", offset_s=true,
                   autopilot_offset_s=float("nan"))
