"""``hrc-auv replay`` on the golden SITL log (tests/data/golden): the outputs, a what-if parameter, a log cut
short or corrupted (replayed up to the damage, said where), refusals. The SITL log end to end (with truth)
is in test_sitl_stack.py.

What each test checks: the golden log's expected estimate (expected.npz) and the estimate logged in its tlog
were computed on the machine that recorded it, so a replay here is held to them within the cross-machine
allowances argued in tools/analysis/golden.py (``TOL_POSITION_M``), not bit for bit; two replays computed here, by one
build on one machine, are compared bit for bit. These tests run in ``make test-portable`` too."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.replay import load_run, replay
from tools.analysis.golden import EXPECTED, GOLDEN, TOL_POSITION_M, unpack
from tools.cli import main

pytestmark = pytest.mark.portable


@pytest.fixture(scope="module")
def golden(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return unpack(GOLDEN, tmp_path_factory.mktemp("golden"))


@pytest.fixture(scope="module")
def full_north(golden: Path) -> list[float]:
    """The whole golden log's MA-INS north estimate, replayed here (the same build as the test's other replays)."""
    return [e.north_m for e in replay(load_run(golden), ["mains"]).started("mains")]


def run_json(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, dict]:
    rc = main(["replay", *args, "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    return rc, json.loads(out[-1]) if out else {}


def test_replay_writes_nav_csv_png_and_a_summary_and_judges_against_gps(golden: Path, tmp_path: Path,
                                                                        capsys: pytest.CaptureFixture[str]) -> None:
    # the MA-INS as flown, and a strategy the run did not fly replayed beside it (nothing logged to compare)
    rc, r = run_json(capsys, str(golden), "--out", str(tmp_path / "r"), "--strategy", "mains,baseline", "--check",
                     "--tol-m", repr(TOL_POSITION_M))  # the tlog's estimate was computed on another machine
    assert rc == 0
    assert r["diff"]["mains"]["first_over_index"] is None
    assert set(r["diff"]) == {"mains"} and set(r["nav"]) == {"mains", "baseline"}
    assert r["config"].endswith("config.json")
    # no truth beside an app's log: judged against the GPS fixes (the GPS's own error is in the figure)
    assert r["against"].startswith("the GPS fixes") and 0.5 < r["nav"]["mains"]["rms_error_m"] < 10.0
    assert len(r["current_ids"]) == 1 and 0.1 < r["current_ids"][0]["V_c_mps"] < 0.4
    for name in ("nav.csv", "nav.png", "summary.json"):
        assert (tmp_path / "r" / name).stat().st_size > 0, name
    rows = np.loadtxt(tmp_path / "r" / "nav.csv", delimiter=",", skiprows=1, usecols=(0, 2, 3))
    expected = np.load(GOLDEN / EXPECTED)
    rows = rows[: expected["t_s"].size]  # the MA-INS first, then the baseline
    assert rows.shape[0] == expected["t_s"].size
    # repr-exact floats in the file; against the committed estimate within the cross-machine allowance
    np.testing.assert_allclose(rows[:, 1], expected["north_m"], rtol=0.0, atol=TOL_POSITION_M)


def test_a_what_if_parameter_moves_the_estimate_from_where_it_acts(golden: Path) -> None:
    # the circle fit skipping 40 s instead of 20 identifies another current: the estimate moves where it acts
    # (t = 146 s: the circle's end at 136 s plus nav.fit_apply_delay_s), not before (``--param CID_SETTLE_S=40
    # --check`` exits 1 on it)
    # (against the tlog's estimate, computed on another machine: over the cross-machine allowance, not 1e-9 m)
    res = replay(load_run(golden, params={"CID_SETTLE_S": 40.0}), tol_m=TOL_POSITION_M)
    d = res.diffs["mains"]
    assert not d.identical and 145.0 < d.first_over_t_s < 147.0 and d.worst_m > 1e3 * TOL_POSITION_M, d


def test_a_parameter_change_in_flight_is_applied_again_between_the_same_samples(golden: Path) -> None:
    """A ground station's PARAM_SET, logged by the recorder as the event it became, reaches the replayed tick
    after the sample it followed: the circle fit's settle time set to 40 s at t = 10 s (the circle started at 1 s,
    no fix collected yet: the onboard tick would collect from 41 s on) gives what the run started with 40 s gives,
    and nothing moves before the identified current acts. (Set after 21 s, the fixes already collected would stay: the
    replay does what the vehicle did.) The two replays are computed here, by one build: bit for bit."""
    from app.replay import logged_param_changes
    from app.vehicle import SetParams

    line = ("event " + repr(SetParams({"nav": {"current_id": {"settle_s": 40.0}}}, source="gcs 255"))
            + " -> ACCEPTED: parameters set")
    assert logged_param_changes([(60.0, 6, line), (61.0, 6, "event SetParams(overrides={'x': -> DENIED: no")]) \
        == [(60.0, SetParams({"nav": {"current_id": {"settle_s": 40.0}}}, source="gcs 255"))]
    inp = load_run(golden)
    inp.param_changes = logged_param_changes([(10.0, 6, line)])
    changed = replay(inp, tol_m=TOL_POSITION_M)
    from_start = replay(load_run(golden, params={"CID_SETTLE_S": 40.0}), tol_m=TOL_POSITION_M)
    a = [e.north_m for e in changed.started("mains")]
    b = [e.north_m for e in from_start.started("mains")]
    assert a == b
    d = changed.diffs["mains"]
    assert not d.identical and 145.0 < d.first_over_t_s < 147.0, d


def test_a_log_cut_short_replays_up_to_the_cut_and_says_where(golden: Path, tmp_path: Path,
                                                              full_north: list[float]) -> None:
    data = golden.read_bytes()
    cut = tmp_path / "cut" / "run.tlog"
    cut.parent.mkdir()
    cut.write_bytes(data[: int(len(data) * 0.3) + 7])  # mid-record
    (cut.parent / "config.json").write_bytes((golden.parent / "config.json").read_bytes())
    inp = load_run(cut)
    assert inp.damage is not None and "cut short after byte" in inp.damage
    res = replay(inp)
    expected = np.load(GOLDEN / EXPECTED)
    n = len(res.started("mains"))
    assert 0.2 * expected["t_s"].size < n < 0.4 * expected["t_s"].size
    got = [e.north_m for e in res.started("mains")]
    assert got == full_north[:n]  # the same estimate up to the cut: bit for bit, the whole log replayed here
    # and the committed one, computed on another machine, within the cross-machine allowance
    np.testing.assert_allclose(got, expected["north_m"][:n], rtol=0.0, atol=TOL_POSITION_M)


def test_a_corrupted_stretch_is_skipped_and_counted(golden: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    data = bytearray(golden.read_bytes()[: len(golden.read_bytes()) // 2])
    k = int(len(data) * 0.7)
    data[k:k + 400] = bytes((i * 37 + 11) & 0xFF for i in range(400))
    bad = tmp_path / "bad" / "run.tlog"
    bad.parent.mkdir()
    bad.write_bytes(bytes(data))
    (bad.parent / "config.json").write_bytes((golden.parent / "config.json").read_bytes())
    rc, r = run_json(capsys, str(bad), "--out", str(tmp_path / "r"), "--tol-m", repr(TOL_POSITION_M))
    assert rc == 0
    assert "corrupted stretch" in r["damage"] and "cut short" in r["damage"]
    d = r["diff"]["mains"]
    # the samples in the stretch are lost: the estimate is the logged one until there
    t_moved = d["first_over_t_s"]
    assert t_moved is None or t_moved > 0.6 * r["sim_time_s"]
    assert 0.4 * 15000 < r["steps"] < 0.55 * 15000  # half the file, less the stretch


def test_refusals_name_the_file_and_the_option(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(tmp_path / "nothing.tlog")]) == 2
    assert "no such tlog file" in capsys.readouterr().err
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(b"\x00" * 1000)
    assert main(["replay", str(junk)]) == 2
    assert "junk.tlog" in capsys.readouterr().err
    assert main(["replay", str(junk), "--strategy", "mains,nope"]) == 2
    assert "--strategy" in capsys.readouterr().err
    assert main(["replay", str(junk), "--param", "HDG_KP"]) == 2
    assert "NAME=VALUE" in capsys.readouterr().err
