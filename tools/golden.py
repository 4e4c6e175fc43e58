"""The golden log: a short SITL run and the MA-INS estimate its replay must give (change indication).

``tests/data/golden/`` holds ``run.tlog.xz`` (the app's tlog of a SITL flight: S2, seed 1, a 135 s circle
manoeuvre, the current identified onboard, then 15 s toward the first waypoint, the MA-INS alone),
``config.json`` (the app's config of that run) and ``expected.npz`` (the replayed MA-INS estimate, per AHRS
sample: t_s, north_m, east_m, current_speed_mps, std_north_m). ``tests/system/test_golden.py`` replays the log
and fails, saying by how much and from which sample on, when the estimate moves.

    python -m tools.golden            # after a deliberate change of the estimator: expected.npz again
    python -m tools.golden --refly    # after a change of the log format or the SITL: fly the run again too

(``make golden`` and ``make golden-refly``.) Commit the files with the change and say why in the message.
"""

from __future__ import annotations

import argparse
import lzma
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "data" / "golden"
LOG_XZ = "run.tlog.xz"
CONFIG = "config.json"
EXPECTED = "expected.npz"
FIELDS = ("t_s", "north_m", "east_m", "current_speed_mps", "std_north_m")
# the flight: long enough for the circle fit (at least one turn after the 20 s settle), short enough to stay a
# few MB
SITL_ARGS = ("--scenario", "S2", "--seed", "1", "--speed", "max", "--param", "CID_DURATION_S=135",
             "--duration-s", "150", "--strategies", "mains", "--no-plot")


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
    from app.replay import load_run, replay

    return arrays_of(replay(load_run(log), ["mains"]))


def arrays_of(res: Any) -> dict[str, np.ndarray]:
    """A replay's (``app.replay.ReplayResult``) MA-INS estimate as expected.npz's arrays."""
    est = res.started("mains")
    return {f: np.array([getattr(e, f) for e in est]) for f in FIELDS}


def refly(folder: Path) -> None:
    with tempfile.TemporaryDirectory(prefix="hrc-auv-golden-") as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "tools.cli", "sitl", *SITL_ARGS, "--out", str(out), "--gcs",
               "udpout:127.0.0.1:14599"]
        subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
        with open(out / "app" / "run.tlog", "rb") as src, lzma.open(folder / LOG_XZ, "wb", preset=9) as dst:
            shutil.copyfileobj(src, dst)
        shutil.copyfile(out / "app" / CONFIG, folder / CONFIG)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.golden", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--refly", action="store_true", help="fly the SITL run again before writing expected.npz")
    p.add_argument("--folder", default=str(GOLDEN), help="where the golden files live (default %(default)s)")
    args = p.parse_args(argv)
    folder = Path(args.folder)
    folder.mkdir(parents=True, exist_ok=True)
    if args.refly:
        refly(folder)
    with tempfile.TemporaryDirectory(prefix="hrc-auv-golden-") as tmp:
        arrays = expected_arrays(unpack(folder, Path(tmp)))
    np.savez_compressed(folder / EXPECTED, **arrays)
    n = len(arrays["t_s"])
    size = sum((folder / f).stat().st_size for f in (LOG_XZ, CONFIG, EXPECTED))
    print(f"{folder}: {n} MA-INS estimates, {arrays['t_s'][0]:.2f}-{arrays['t_s'][-1]:.2f} s; "
          f"{size / 1e6:.2f} MB in all")
    return 0


if __name__ == "__main__":
    sys.exit(main())
