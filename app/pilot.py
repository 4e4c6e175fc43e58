"""Mission, guidance and autopilot in one pure step per AHRS sample: what the control service runs.

    MissionOutput = mission.step(nav, t)                 position from ``nav`` (the estimate, or truth)
    ActuatorCommand = autopilot.step(reference, measurement, t, override)

The autopilot's feedback comes from the sensors, never from the estimate: heading, yaw rate, pitch and
pitch rate from the AHRS, depth from the pressure sensor. Only the waypoint guidance uses ``nav``, so a
navigation fault moves the track, not the inner loops. Pure: no I/O, no wall clock.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from app.config import Config
from app.control.autopilot import Autopilot
from app.guidance.current import FlowEstimate
from app.mission import Mission, MissionIssue, MissionOutput, NavInput
from drivers.vocab.messages import ActuatorCommand, ImuSample, MissionItem


class PilotOutput(NamedTuple):  # one per sample: a named tuple costs a third of a frozen dataclass
    command: ActuatorCommand
    mission: MissionOutput


class Pilot:
    """One vehicle's mission state machine and autopilot, stepped together."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.mission = Mission.from_config(cfg)
        self.autopilot = Autopilot(cfg.control)

    def configure(self, cfg: Config) -> None:
        """New settings in flight (ground-station parameters); the state machine and the loops carry on."""
        self.cfg = cfg
        self.mission.configure(cfg.guidance, cfg.mission, cfg.control)
        self.autopilot.configure(cfg.control)

    def load(self, items: tuple[MissionItem, ...] | list[MissionItem], t_s: float = 0.0,
             home_ne: tuple[float, float] | None = None) -> list[MissionIssue]:
        return self.mission.load(items, t_s, home_ne=home_ne)

    def step(self, t_s: float, imu: ImuSample, depth_m: float, nav: NavInput,
             u_mps: float = math.nan, flow: FlowEstimate | None = None) -> PilotOutput:
        """One update: ``imu`` the sample of this step, ``depth_m`` the latest depth reading, ``nav`` the
        position the guidance steers on; ``u_mps`` the speed through the water if known (NaN: cruise);
        ``flow`` the speed through the water and the current the guidance may use (None: keeps the last)."""
        out = self.mission.step(nav, t_s, flow)
        u = u_mps if math.isfinite(u_mps) else self.cfg.nav.u0_mps
        gyro = imu.gyro_frd_radps
        # the measurement as values (``ControlMeasurement``'s fields), not an object per sample
        cmd = self.autopilot.step_values(out.reference, imu.heading_rad, gyro[2], depth_m, imu.pitch_rad, gyro[1],
                                         u, t_s, out.override)
        return PilotOutput(command=cmd, mission=out)
