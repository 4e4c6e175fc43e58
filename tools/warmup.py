"""Compile the numba kernels once, into their on-disk cache, before many processes want them at once.

The plant, the sensors and the four navigation strategies are compiled with ``cache=True``; a process that finds
no cache compiles them itself (about 35 s of CPU on this project's 2-core machine). On a fresh clone ``make test``
would otherwise compile them in both test workers and in the SITL and app processes the first system tests
start, all at the same time. ``tests/conftest.py`` runs this once, in the controlling process, before the
workers start; with a warm cache it takes about 3 s. ``python -m tools.warmup`` does the same by hand.
"""

from __future__ import annotations

import sys
import time


def warm() -> float:
    """Fly two seconds of S2 with every strategy (the kernels of the world and the estimators) and a small
    2D KS test; the seconds it took."""
    t0 = time.perf_counter()
    import numpy as np

    from app.config import load_config
    from app.nav.ks2d import ks2d_test
    from sim.harness import Harness, MissionController
    from sim.scenarios import get_scenario

    cfg = load_config()
    sc = get_scenario("S2", cfg).with_overrides(duration_s=2.0)
    Harness(cfg, sc, seed=1, nav=["mains", "baseline", "ins", "vdnm-open-loop"],
            controller=MissionController(cfg, sc, steer_on="mains")).run()
    rng = np.random.default_rng(0)
    ks2d_test(rng.normal(size=(50, 2)), rng.normal(size=(60, 2)))
    return time.perf_counter() - t0


def main() -> int:
    print(f"numba kernels ready in {warm():.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
