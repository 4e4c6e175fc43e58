"""What the command line (``app/main.py``) and the composition root (``app/root.py``) share: the refusal to
start, and the names of the files kept beside the parameter file from one run to the next. A module of its
own so that the command line has them without importing the drivers and services (``run --help`` stays fast)."""

from __future__ import annotations

MISSION_STORE_NAME = "last_mission.plan"  # the last accepted mission: a restart comes up with it, disarmed
HEADING_CAL_NAME = "heading_calibration.toml"  # the AHRS deviation curve learnt in a circle, used by later runs


class AppError(Exception):
    """A refused start (bad option, bad mission file, a port that cannot be opened): one clear line, exit 2."""
