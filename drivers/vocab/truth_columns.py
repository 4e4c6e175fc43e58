"""The truth's row layout: the columns of ``truth.csv`` and of the truth arrays the simulator records and the
replay and run reports read (names with their units; ``TC`` maps a name to its column).

The simulator fills the rows (``sim/world.py``: ``World.record``), ``hrc-auv simulate`` and the SITL write
them with ``truth_csv_line`` under a header of ``TRUTH_COLUMNS``, and the app reads them back
(``app/replay.py``, ``app/runlog.py``) without depending on the simulator.
"""

from __future__ import annotations

import numpy as np

TRUTH_COLUMNS: tuple[str, ...] = (
    "t_s", "north_m", "east_m", "down_m", "roll_rad", "pitch_rad", "heading_rad",
    "u_mps", "v_mps", "w_mps", "ur_mps", "vr_mps", "wr_mps", "p_radps", "q_radps", "r_radps",
    "current_north_mps", "current_east_mps", "current_speed_mps", "current_dir_rad", "wave_heading_rad",
    "rpm", "rudder_rad", "stern_plane_rad", "rpm_cmd", "rudder_cmd_rad", "stern_plane_cmd_rad",
)
TC = {name: i for i, name in enumerate(TRUTH_COLUMNS)}


def truth_csv_line(row: np.ndarray) -> str:
    """One truth.csv line of a ``TRUTH_COLUMNS`` row: repr-exact floats, so two runs with one seed give
    byte-identical files (``hrc-auv simulate`` and the SITL write the same format)."""
    return ",".join(map(repr, row.tolist())) + "\n"
