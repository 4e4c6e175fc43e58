"""Control: PID autopilot for heading, depth and the thruster (pure)."""

from app.control.autopilot import ActuatorOverride, Autopilot, ControlMeasurement
from app.control.pid import Pid, PidTerms

__all__ = ["ActuatorOverride", "Autopilot", "ControlMeasurement", "Pid", "PidTerms"]
