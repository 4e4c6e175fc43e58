"""What ``hrc-auv simulate``, ``sitl`` and ``replay`` write alike: nav.csv's rows, and a ``--rerun serve``
recording held open after the fact.

Its own module so that those front-ends share it without importing one another.
"""

from __future__ import annotations

import sys
import time
from typing import Any

from drivers.vocab.messages import NavEstimate

NAV_COLUMNS = ("t_s", "strategy", "north_m", "east_m", "heading_rad", "u_mps", "v_mps", "current_speed_mps",
               "current_dir_rad", "std_north_m", "std_east_m")


def nav_csv_line(name: str, e: NavEstimate) -> str:
    """One nav.csv row (``NAV_COLUMNS``), floats repr-exact (simulate, sitl and replay write the same file)."""
    return (f"{e.t_s!r},{name},{e.north_m!r},{e.east_m!r},{e.heading_rad!r},{e.u_mps!r},{e.v_mps!r},"
            f"{e.current_speed_mps!r},{e.current_dir_rad!r},{e.std_north_m!r},{e.std_east_m!r}\n")


def hold_if_serving(target: Any, logger: Any) -> None:
    """``--rerun serve`` after the fact: the server lives as long as the process, so wait for Ctrl-C."""
    if target.mode != "serve":
        return
    url = getattr(logger.rec, "serve_url", "?")
    print(f"serving the recording at {url} (rerun --connect {url}); Ctrl-C to stop", file=sys.stderr)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
