"""``python -m tools.cli.golden [--refly]`` (``make golden``, ``make golden-refly``): the golden log's
expected.npz recorded again, after a deliberate change of the estimator (``--refly``: of the log format or
the SITL, so the run is flown again too). It prints, per array, by how much the new expected.npz moved from
the one it replaces; paste that into the commit message with the change and say why. What the golden log is:
``tools.analysis.golden``.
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
