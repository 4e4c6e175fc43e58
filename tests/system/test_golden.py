"""The golden log (change indication, as PX4 does with its replay data): a short SITL tlog committed under
tests/data/golden/ with the MA-INS estimate its replay gives. When the estimator's output moves, this fails and
says by how much and from which sample on; ``make golden`` regenerates the expected estimate on purpose
(tools/golden.py)."""

from __future__ import annotations

import numpy as np
import pytest

from app.replay import ReplayInput, ReplayResult, load_run, replay
from tools.golden import EXPECTED, FIELDS, GOLDEN, LOG_XZ, arrays_of, unpack

TOL_M = 1e-9


@pytest.fixture(scope="module")
def replayed(tmp_path_factory: pytest.TempPathFactory) -> tuple[ReplayInput, ReplayResult]:
    # GIVEN the committed SITL log (a circle manoeuvre with the current identified onboard, then the mission)
    # WHEN it is replayed through the vehicle tick
    inp = load_run(unpack(GOLDEN, tmp_path_factory.mktemp("golden")))
    return inp, replay(inp)


def first_move(expected: dict[str, np.ndarray], got: dict[str, np.ndarray], tol_m: float) -> str | None:
    """None when ``got`` is ``expected``; else where and by how much it moved."""
    if len(got["t_s"]) != len(expected["t_s"]):
        return f"{len(got['t_s'])} estimates, expected {len(expected['t_s'])}"
    if not np.array_equal(got["t_s"], expected["t_s"]):
        k = int(np.flatnonzero(got["t_s"] != expected["t_s"])[0])
        return f"sample {k}: t_s {got['t_s'][k]!r}, expected {expected['t_s'][k]!r}"
    d = np.hypot(got["north_m"] - expected["north_m"], got["east_m"] - expected["east_m"])
    over = np.flatnonzero(~(d <= tol_m))
    if over.size:
        k = int(over[0])
        return (f"the MA-INS estimate moved from sample {k} (t = {expected['t_s'][k]:.2f} s) on: {d[k]:.3e} m "
                f"there, at most {np.nanmax(d):.3e} m (at t = {expected['t_s'][int(np.nanargmax(d))]:.2f} s) "
                f"over {over.size} of {d.size} samples; if the change is meant, `make golden` and commit")
    dv = np.abs(got["current_speed_mps"] - expected["current_speed_mps"])
    if not np.all(dv <= 1e-12):
        k = int(np.flatnonzero(~(dv <= 1e-12))[0])
        return f"the current speed estimate moved from sample {k} on: {dv[k]:.3e} m/s"
    return None


def test_the_golden_files_stay_small() -> None:
    size = sum((GOLDEN / f).stat().st_size for f in (LOG_XZ, "config.json", EXPECTED))
    assert size < 5e6, size


def test_the_golden_log_replays_to_its_expected_estimate(replayed: tuple[ReplayInput, ReplayResult]) -> None:
    expected = dict(np.load(GOLDEN / EXPECTED))
    got = arrays_of(replayed[1])
    # THEN the MA-INS gives the committed estimate to 1e-9 m, sample for sample
    assert set(expected) == set(FIELDS)
    assert first_move(expected, got, TOL_M) is None, first_move(expected, got, TOL_M)


def test_the_golden_replay_is_the_logged_onboard_estimate(replayed: tuple[ReplayInput, ReplayResult]) -> None:
    """The estimate the app computed in flight, logged in the tlog, is what the replay gives: across the
    restart at the end of the circle manoeuvre too (the current identified again from the same fixes)."""
    inp, res = replayed
    assert len(res.current_ids) == 1  # identified once, at the end of the circle
    assert any(tr.to_state.name == "CURRENT_ID" for tr in inp.transitions)
    d = res.diffs["mains"]
    assert d.compared > 14000 and d.identical, d


def test_a_moved_estimate_is_reported_with_its_sample_and_size() -> None:
    t = np.arange(5) * 0.01
    base = {"t_s": t, "north_m": np.zeros(5), "east_m": np.zeros(5), "current_speed_mps": np.zeros(5),
            "std_north_m": np.ones(5)}
    moved = dict(base, north_m=np.array([0.0, 0.0, 0.0, 2e-9, 5e-9]))
    assert first_move(base, dict(base), TOL_M) is None
    msg = first_move(base, moved, TOL_M)
    assert msg is not None and "sample 3" in msg and "2.000e-09" in msg and "5.000e-09" in msg
