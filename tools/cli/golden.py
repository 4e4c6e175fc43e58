"""The golden log: a short SITL run and the MA-INS estimate its replay must give (change indication).

``tests/data/golden/`` holds ``run.tlog.xz`` (the app's tlog of a SITL flight: S2, seed 1, a 135 s circle
manoeuvre, the current identified onboard, then 15 s toward the first waypoint, the MA-INS alone),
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

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from tools.analysis.golden import CONFIG, EXPECTED, GOLDEN, LOG_XZ, expected_arrays, moved, refly, unpack


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.cli.golden", description=__doc__,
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
    old = dict(np.load(folder / EXPECTED)) if (folder / EXPECTED).is_file() else None
    np.savez_compressed(folder / EXPECTED, **arrays)
    n = len(arrays["t_s"])
    size = sum((folder / f).stat().st_size for f in (LOG_XZ, CONFIG, EXPECTED))
    print(f"{folder}: {n} MA-INS estimates, {arrays['t_s'][0]:.2f}-{arrays['t_s'][-1]:.2f} s; "
          f"{size / 1e6:.2f} MB in all")
    print("moved from the expected.npz it replaces:")
    for line in moved(old, arrays):
        print(f"  {line}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
