"""The kinematic vehicle the guidance tests fly: it heads exactly where the mission's rate-limited heading
reference points, at a constant speed through the water, carried by a constant current (no dynamics, no
sensors), so what a test measures is the guidance's geometry alone."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from app.config import Config
from app.guidance.current import FlowEstimate
from app.mission import Mission
from app.mission_files import read_mission

U_MPS = 1.9  # the paper's cruise speed through the water
DT_S = 0.5  # the guidance's step here: its heading reference is rate limited, so a coarse step still tracks it


@dataclass
class KinematicNav:
    """What the mission steers on: the vehicle's position and heading (north, east, down in m; rad)."""

    north_m: float = 0.0
    east_m: float = 0.0
    down_m: float = 0.0
    heading_rad: float = 0.0


def kinematic_flight(cfg: Config, plan: Path | str, current_ne: tuple[float, float], flow: FlowEstimate | None,
                     t_end_s: float = 6000.0) -> tuple[Mission, list[tuple[float, float, float]]]:
    """The mission of ``plan`` armed, started at 0 and flown from the origin until it leaves RUNNING or
    ``t_end_s``; the guidance gets ``flow`` (None: no current known); the track (t, north, east)."""
    m = Mission.from_config(cfg)
    m.load(read_mission(plan).items)
    m.arm(0.0)
    m.start(0.0)
    nav = KinematicNav()
    track: list[tuple[float, float, float]] = []
    for k in range(int(t_end_s / DT_S)):
        t = k * DT_S
        out = m.step(nav, t, flow)
        if out.state.name != "RUNNING":
            break
        psi = out.reference.heading_ref_rad
        nav.heading_rad = psi
        nav.north_m += DT_S * (U_MPS * math.cos(psi) + current_ne[0])
        nav.east_m += DT_S * (U_MPS * math.sin(psi) + current_ne[1])
        track.append((t, nav.north_m, nav.east_m))
    return m, track
