"""The golden log: a short SITL run and the MA-INS estimate its replay must give (change indication).

``tests/data/golden/`` holds ``run.tlog.xz`` (the app's tlog of a SITL flight: S2, seed 1, a 135 s circle
manoeuvre, the current identified onboard and acting ``nav.fit_apply_delay_s`` (10 s) after the circle's end,
then 15 s more toward the first waypoint, the MA-INS alone),
``config.json`` (the app's config of that run) and ``expected.npz`` (the replayed MA-INS estimate, per AHRS
sample: t_s, north_m, east_m, current_speed_mps, std_north_m). ``tests/system/test_golden.py`` replays the log
and fails, saying by how much and from which sample on, when the estimate moves.

    python -m tools.cli.golden            # after a deliberate change of the estimator: expected.npz again
    python -m tools.cli.golden --refly    # after a change of the log format or the SITL: fly the run again too

(``make golden`` and ``make golden-refly``.) Each prints, per array, by how much the new expected.npz moved
from the one it replaces (the largest difference and the first sample that moved): paste that into the commit
message with the change and say why.
"""

from __future__ import annotations

import lzma
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from app.replay import load_run, replay

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = ROOT / "tests" / "data" / "golden"
LOG_XZ = "run.tlog.xz"
CONFIG = "config.json"
EXPECTED = "expected.npz"
FIELDS = ("t_s", "north_m", "east_m", "current_speed_mps", "std_north_m")
# How far a replay on another machine may be from expected.npz (and from the estimate the tlog logged, flown on the
# machine that recorded it). One build on one machine replays bit for bit; across CPUs the last bits move. Measured on a
# 2-core AMD EPYC with AVX-512, FMA and AVX2, each library masked alone against the native build: numba built for a
# generic x86-64 instead of the host gives the same estimate bit for bit (its kernels are built without fastmath, so no
# FMA contraction); glibc's libm without FMA/AVX2 moves one diagnostic sample by one ulp, nothing downstream; OpenBLAS's
# kernel (``OPENBLAS_CORETYPE``) moves the end by 1.1e-10 m, numpy's SIMD loops (AVX-512 against its baseline) by
# 5.6e-10 m. Everything agrees bit for bit up to the filters' restart from the identified current at t = 146 s (the
# circle manoeuvre ends at 136 s, its fits act ``nav.fit_apply_delay_s`` later; the current is identified with numpy and
# OpenBLAS); the seconds left are dead reckoning without a fix to pull a difference back, so the roundings the library
# calls differ by (u = 1.1e-16 relative per operation) grow over the steps to the end: from 3.6e-15 m at sample 13502 to
# at most 5.6e-10 m (position), 5.4e-11 m/s (current speed), 3.4e-10 m (std_north_m) at the end, the largest over four
# builds (the recording machine's, this one's native, masked, and per library). The fit is not the main source: moving
# the identified current by 1e-12 relative (the worst-case rounding bound of its sums) moves the end by 2.4e-12 m only.
# A sum of k terms in another order may differ by up to k*u instead of the few u these show: with k up to ~10 in the
# filter's small matrix products and ~100 for a library that differs in more than the last bits (another libm, vector
# width), the allowances are about 2000x the worst measured. Still a micrometre: a change of the estimator meant moves
# far more (a circle-fit settle time of 40 s instead of 20 moves the estimate by up to 0.76 m, 21 mm one sample after it
# acts: test_replay_cli.py). These figures were measured on the log flown when the current acted at the circle's end,
# with 14 s after it; the current now acts 10 s later, with 15 s after it: the same dead reckoning.
TOL_POSITION_M = 1e-6  # north/east (their horizontal distance) and std_north_m; measured worst 5.6e-10 m
TOL_SPEED_MPS = 1e-7  # current_speed_mps; measured worst 5.4e-11 m/s
# each array's allowance (tests/system/test_golden.py; north and east as their horizontal distance there)
ALLOWANCE = {"t_s": 0.0, "north_m": TOL_POSITION_M, "east_m": TOL_POSITION_M, "current_speed_mps": TOL_SPEED_MPS,
             "std_north_m": TOL_POSITION_M}

# the flight: long enough for the circle fit (at least one turn after the 20 s settle) and 15 s of the filter
# restarted on its current (10 s after the circle's end), short enough to stay a few MB
SITL_ARGS = ("--scenario", "S2", "--seed", "1", "--speed", "max", "--param", "CID_DURATION_S=135",
             "--duration-s", "160", "--strategies", "mains", "--no-plot")


def unpack(folder: Path, dest: Path) -> Path:
    """The golden tlog and its config.json in ``dest`` (a replay reads the config beside the log)."""
    dest.mkdir(parents=True, exist_ok=True)
    log = dest / "run.tlog"
    with lzma.open(folder / LOG_XZ) as src, open(log, "wb") as out:
        shutil.copyfileobj(src, out)
    shutil.copyfile(folder / CONFIG, dest / CONFIG)
    return log


def expected_arrays(log: Path) -> dict[str, np.ndarray]:
    """The MA-INS estimate the replay of ``log`` gives now, as the arrays expected.npz holds."""
    return arrays_of(replay(load_run(log), ["mains"]))


def arrays_of(res: Any) -> dict[str, np.ndarray]:
    """A replay's (``app.replay.ReplayResult``) MA-INS estimate as expected.npz's arrays."""
    est = res.started("mains")
    return {f: np.array([getattr(e, f) for e in est]) for f in FIELDS}


def moved(old: dict[str, np.ndarray] | None, new: dict[str, np.ndarray]) -> list[str]:
    """One line per array of ``new``: by how much it moved from ``old`` (the expected.npz it replaces).

    The largest absolute difference, the first sample that moved and how many did, and whether the move is
    within the cross-machine allowance (``ALLOWANCE``: last bits, as another CPU gives) or over it (the
    estimator changed); NaN on the same sample on both sides counts as unmoved (std_north_m before the filter
    starts), a NaN on one side only as moved."""
    if old is None:
        return ["no expected estimate before: all arrays new"]
    lines = []
    for f, b in new.items():
        a = old.get(f)
        if a is None:
            lines.append(f"{f}: new array ({b.size} samples)")
            continue
        if a.shape != b.shape:
            lines.append(f"{f}: {a.size} samples before, {b.size} now")
            continue
        both_nan = np.isnan(a) & np.isnan(b)
        d = np.where(both_nan, 0.0, np.abs(b - a))
        d = np.where(np.isnan(d), np.inf, d)  # NaN on one side only
        idx = np.flatnonzero(d > 0)
        if idx.size == 0:
            lines.append(f"{f}: unchanged, bit for bit")
        else:
            tol = ALLOWANCE.get(f)
            judged = "" if tol is None else (f"; within the cross-machine allowance {tol:g}" if d.max() <= tol
                                             else f"; over the cross-machine allowance {tol:g}")
            lines.append(f"{f}: moved by at most {float(d.max()):.3e} (at sample {int(np.argmax(d))}), first at "
                         f"sample {int(idx[0])}, {idx.size} of {d.size} samples{judged}")
    lines += [f"{f}: dropped" for f in old if f not in new]
    return lines


def refly(folder: Path) -> None:
    """Fly the golden run again in the SITL and keep its log and config in ``folder``."""
    with tempfile.TemporaryDirectory(prefix="hrc-auv-golden-") as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "tools.cli", "sitl", *SITL_ARGS, "--out", str(out), "--gcs",
               "udpout:127.0.0.1:14599"]
        subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
        with open(out / "app" / "run.tlog", "rb") as src, lzma.open(folder / LOG_XZ, "wb", preset=9) as dst:
            shutil.copyfileobj(src, dst)
        shutil.copyfile(out / "app" / CONFIG, folder / CONFIG)
