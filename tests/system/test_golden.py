"""The golden log (change indication, as PX4 does with its replay data): a short SITL tlog committed under
tests/data/golden/ with the MA-INS estimate its replay gives. When the estimator's output moves, this fails and
says by how much and from which sample on; ``make golden`` regenerates the expected estimate on purpose and
says by how much it moved (tools/analysis/golden.py).

What each test checks: the expected estimate and the estimate logged in the tlog were computed on the machine
that recorded them, so the replay here is held to them within the cross-machine allowances argued in
tools/analysis/golden.py (``TOL_POSITION_M``, ``TOL_SPEED_MPS``), not bit for bit. These tests run in ``make
test-portable`` too, with the CPU's optional features masked."""

from __future__ import annotations

import numpy as np
import pytest

from app.replay import ReplayInput, ReplayResult, compare, load_run, replay
from tools.analysis.golden import (
    EXPECTED,
    FIELDS,
    GOLDEN,
    LOG_XZ,
    TOL_POSITION_M,
    TOL_SPEED_MPS,
    arrays_of,
    moved,
    unpack,
)

pytestmark = pytest.mark.portable


@pytest.fixture(scope="module")
def replayed(tmp_path_factory: pytest.TempPathFactory) -> tuple[ReplayInput, ReplayResult]:
    # GIVEN the committed SITL log (a circle manoeuvre with the current identified onboard, then the mission)
    # WHEN it is replayed through the vehicle tick
    inp = load_run(unpack(GOLDEN, tmp_path_factory.mktemp("golden")))
    return inp, replay(inp)


def _first_over(d: np.ndarray, tol: float) -> int | None:
    over = np.flatnonzero(~(d <= tol))  # NaN counts as over
    return int(over[0]) if over.size else None


def first_move(expected: dict[str, np.ndarray], got: dict[str, np.ndarray], tol_m: float = TOL_POSITION_M,
               tol_mps: float = TOL_SPEED_MPS) -> str | None:
    """None when ``got`` is ``expected`` within the allowances; else where and by how much it moved."""
    if len(got["t_s"]) != len(expected["t_s"]):
        return f"{len(got['t_s'])} estimates, expected {len(expected['t_s'])}"
    if not np.array_equal(got["t_s"], expected["t_s"]):  # the AHRS timeline is read from the log: exact
        k = int(np.flatnonzero(got["t_s"] != expected["t_s"])[0])
        return f"sample {k}: t_s {got['t_s'][k]!r}, expected {expected['t_s'][k]!r}"
    hint = "; if the change is meant, `make golden` and commit"
    d = np.hypot(got["north_m"] - expected["north_m"], got["east_m"] - expected["east_m"])
    k = _first_over(d, tol_m)
    if k is not None:
        over = int(np.count_nonzero(~(d <= tol_m)))
        return (f"the MA-INS estimate moved from sample {k} (t = {expected['t_s'][k]:.2f} s) on: {d[k]:.3e} m "
                f"there, at most {np.nanmax(d):.3e} m (at t = {expected['t_s'][int(np.nanargmax(d))]:.2f} s) "
                f"over {over} of {d.size} samples (allowed {tol_m:g} m){hint}")
    dv = np.abs(got["current_speed_mps"] - expected["current_speed_mps"])
    k = _first_over(dv, tol_mps)
    if k is not None:
        return (f"the current speed estimate moved from sample {k} on: {dv[k]:.3e} m/s, at most "
                f"{np.nanmax(dv):.3e} m/s (allowed {tol_mps:g} m/s){hint}")
    # std_north_m is NaN where the filter has no estimate yet: the same samples on both sides
    a, b = got["std_north_m"], expected["std_north_m"]
    ds = np.where(np.isnan(a) & np.isnan(b), 0.0, np.abs(a - b))
    k = _first_over(ds, tol_m)
    if k is not None:
        return f"std_north_m moved from sample {k} on: {ds[k]:.3e} m (allowed {tol_m:g} m){hint}"
    return None


def test_the_golden_files_stay_small() -> None:
    size = sum((GOLDEN / f).stat().st_size for f in (LOG_XZ, "config.json", EXPECTED))
    assert size < 5e6, size


def test_the_golden_log_replays_to_its_expected_estimate(replayed: tuple[ReplayInput, ReplayResult]) -> None:
    """Against committed values (expected.npz, computed on another machine): within the allowances."""
    expected = dict(np.load(GOLDEN / EXPECTED))
    got = arrays_of(replayed[1])
    # THEN the MA-INS gives the committed estimate, sample for sample, to 1e-6 m and 1e-7 m/s
    assert set(expected) == set(FIELDS)
    assert first_move(expected, got) is None, first_move(expected, got)


def test_the_golden_replay_is_the_logged_onboard_estimate(replayed: tuple[ReplayInput, ReplayResult]) -> None:
    """The estimate the app computed in flight, logged in the tlog, is what the replay gives: across the
    restart at the end of the circle manoeuvre too (the current identified again from the same fixes). The
    flight ran on the machine that recorded the log, so this is a cross-machine comparison: within
    ``TOL_POSITION_M``. (A replay on the machine and build that flew the run is bit for bit, to the 1e-9 m
    ``hrc-auv replay --check`` holds it to by default: tests/system/test_sitl_stack.py.)"""
    inp, res = replayed
    assert len(res.current_ids) == 1  # identified once, at the end of the circle
    assert any(tr.to_state.name == "CURRENT_ID" for tr in inp.transitions)
    d = compare(inp.contents, res, tol_m=TOL_POSITION_M)["mains"]
    assert d.compared > 14000 and d.identical, d


def test_a_moved_estimate_is_reported_with_its_sample_and_size() -> None:
    t = np.arange(5) * 0.01
    base = {"t_s": t, "north_m": np.zeros(5), "east_m": np.zeros(5), "current_speed_mps": np.zeros(5),
            "std_north_m": np.array([np.nan, 1.0, 1.0, 1.0, 1.0])}
    assert first_move(base, dict(base)) is None
    # within the allowances: not a move
    assert first_move(base, dict(base, north_m=np.full(5, 0.9e-6), current_speed_mps=np.full(5, 0.9e-7))) is None
    msg = first_move(base, dict(base, north_m=np.array([0.0, 0.0, 0.0, 2e-6, 5e-6])))
    assert msg is not None and "sample 3" in msg and "2.000e-06" in msg and "5.000e-06" in msg
    msg = first_move(base, dict(base, current_speed_mps=np.array([0.0, 0.0, 3e-7, 0.0, 0.0])))
    assert msg is not None and "current speed" in msg and "sample 2" in msg and "3.000e-07" in msg
    msg = first_move(base, dict(base, std_north_m=np.array([np.nan, 1.0, 1.0, 1.0, 1.0 + 4e-6])))
    assert msg is not None and "std_north_m" in msg and "sample 4" in msg
    msg = first_move(base, dict(base, east_m=np.array([0.0, np.nan, 0.0, 0.0, 0.0])))  # a NaN is a move
    assert msg is not None and "sample 1" in msg
    assert "3 estimates" in (first_move(base, {k: v[:3] for k, v in base.items()}) or "")


def test_make_golden_says_by_how_much_each_array_moved() -> None:
    t = np.arange(4) * 0.01
    old = {"t_s": t, "north_m": np.zeros(4), "std_north_m": np.array([np.nan, 1.0, 1.0, 1.0])}
    new = dict(old, north_m=np.array([0.0, 0.0, 3e-10, -5e-10]), east_m=np.ones(4))
    lines = moved(old, new)
    assert "t_s: unchanged, bit for bit" in lines
    assert "std_north_m: unchanged, bit for bit" in lines  # NaN on the same sample on both sides
    assert ("north_m: moved by at most 5.000e-10 (at sample 3), first at sample 2, 2 of 4 samples; within the "
            "cross-machine allowance 1e-06") in lines
    assert moved(old, dict(old, north_m=np.array([0.0, 2e-6, 0.0, 0.0])))[1].endswith("over the cross-machine "
                                                                                    "allowance 1e-06")
    assert "east_m: new array (4 samples)" in lines
    assert moved(new, old)[-1] == "east_m: dropped"
    assert moved(old, dict(old, north_m=np.zeros(5)))[1] == "north_m: 4 samples before, 5 now"
    assert "north_m" in moved(old, dict(old, north_m=np.array([0.0, np.nan, 0.0, 0.0])))[1]
    assert moved(None, new) == ["no expected estimate before: all arrays new"]
