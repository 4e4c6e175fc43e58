"""The autopilot: heading PID to rudder, depth cascade to stern plane, thruster on/off.

Lateral plane:   delta_r = PID_psi( ssa(psi_ref - psi), r_ref - r ) + kf r_ref
    positive rudder turns to starboard (r > 0), so a positive heading error asks for positive rudder.
    The derivative acts on the gyro's yaw rate ``r`` (no kick on reference steps); ``r_ref`` is the
    rate of the rate-limited heading reference, 0 for a raw step. The feed-forward ``kf r_ref`` is the
    rudder of a steady turn at ``r_ref`` (the plant's yaw-rate gain inverted), so a 0.8 deg/s reference
    ramp is tracked without the lag a type-1 loop would leave.

Longitudinal plane, a cascade (depth is a double integrator of pitch at cruise speed):
    theta_ref = -PID_z( z_ref - z, z_dot_ref - z_dot )        outer: depth error -> pitch reference
    delta_s   =  PID_theta( theta - theta_ref, -q )          inner: pitch error -> stern plane
    positive stern plane pitches the nose down (dives), and NED pitch is positive nose up, hence the
    signs: too deep (z > z_ref) -> theta_ref > 0 (nose up) -> theta < theta_ref -> delta_s < 0 (rise).
    The derivative of the depth loop is, in effect, the measured pitch: z_dot ~ -U sin(theta) at
    cruise, and the inner loop makes theta follow theta_ref with damping on the measured pitch rate q
    (AHRS). The outer loop's own ``kd`` acts on a measured depth rate when one is given, else on
    ``-U sin(theta)`` (a differentiated 10 Hz pressure depth would be noisier than both).

Thruster: on/off at the battery's rpm (the HRC-AUV's motor hangs on the battery through a switch),
or an rpm setpoint for other drives (``control.thruster_mode = "rpm_setpoint"``).

Both fin outputs are clipped to +-``output_limit`` (+-30 deg) and slew-limited to the servo rate
(``output_rate_limit``) inside each PID, and any open-loop override passes the same limits.
Pure: ``step(reference, measurement, t_s) -> ActuatorCommand``; no wall clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from app.config import ControlConfig
from app.control.pid import Pid
from drivers.vocab.messages import ActuatorCommand, GuidanceReference, ssa


@dataclass(frozen=True, slots=True)
class ControlMeasurement:
    """What the autopilot measures: AHRS attitude and rates, depth, and the speed through the water."""

    heading_rad: float
    yaw_rate_radps: float
    depth_m: float = 0.0
    pitch_rad: float = 0.0
    pitch_rate_radps: float = 0.0
    u_mps: float = 1.9
    depth_rate_mps: float = math.nan  # NaN: taken as -u sin(theta) + 0 (no heave measurement)


@dataclass(frozen=True, slots=True)
class ActuatorOverride:
    """Open-loop demands of the mission (circle manoeuvre, abort). ``None`` keeps that channel closed-loop."""

    rudder_rad: float | None = None
    stern_plane_rad: float | None = None
    thruster_on: bool | None = None
    thruster_rpm: float | None = None  # None: the configured drive's rpm when on


_NO_OVERRIDE = ActuatorOverride()


class Autopilot:
    """Heading, depth and thruster control for one vehicle; state is the three PIDs and the fin outputs."""

    def __init__(self, cfg: ControlConfig) -> None:
        self.cfg = cfg
        self.heading_pid = Pid(cfg.heading)
        self.depth_pid = Pid(cfg.depth)
        self.pitch_pid = Pid(cfg.pitch)
        self.rudder_rad = 0.0
        self.stern_plane_rad = 0.0
        self.t_last_s = math.nan
        self.pitch_ref_rad = 0.0
        self._rudder_closed = True
        self._stern_closed = True

    def configure(self, cfg: ControlConfig) -> None:
        """New gains and drive settings in flight (parameters from the ground station); state carries on."""
        self.cfg = cfg
        self.heading_pid.configure(cfg.heading)
        self.depth_pid.configure(cfg.depth)
        self.pitch_pid.configure(cfg.pitch)

    def reset(self, rudder_rad: float = 0.0, stern_plane_rad: float = 0.0) -> None:
        """Start from the actuators' present positions (bumpless), integrals emptied."""
        self.heading_pid.reset(output=rudder_rad)
        self.depth_pid.reset()
        self.pitch_pid.reset(output=stern_plane_rad)
        self.rudder_rad, self.stern_plane_rad = self.heading_pid.output, self.pitch_pid.output
        self.t_last_s = math.nan
        self.pitch_ref_rad = 0.0
        self._rudder_closed = self._stern_closed = True

    def thruster_rpm(self, on: bool, setpoint_rpm: float = math.nan) -> float:
        """The shaft speed to command: the battery's rpm when on (on/off drive), or the setpoint."""
        if not on:
            return 0.0
        if self.cfg.thruster_mode == "rpm_setpoint" and math.isfinite(setpoint_rpm):
            return max(0.0, setpoint_rpm)
        return self.cfg.thruster_rpm

    def _slew(self, current: float, target: float, rate: float, dt: float, limit: float) -> float:
        target = max(-limit, min(limit, target))
        if rate <= 0.0:
            return target
        step = rate * dt
        return max(current - step, min(current + step, target))

    def step(self, ref: GuidanceReference, meas: ControlMeasurement, t_s: float,
             override: ActuatorOverride | None = None) -> ActuatorCommand:
        """One control update at ``t_s`` (every AHRS sample). Returns the actuator command."""
        return self.step_values(ref, meas.heading_rad, meas.yaw_rate_radps, meas.depth_m, meas.pitch_rad,
                                meas.pitch_rate_radps, meas.u_mps, t_s, override, meas.depth_rate_mps)

    def step_values(self, ref: GuidanceReference, heading_rad: float, yaw_rate_radps: float, depth_m: float,
                    pitch_rad: float, pitch_rate_radps: float, u_mps: float, t_s: float,
                    override: ActuatorOverride | None = None, depth_rate_mps: float = math.nan) -> ActuatorCommand:
        """``step`` with the measurement as plain values (``ControlMeasurement``'s fields): what the pilot
        calls at every sample, without building the measurement."""
        t_last = self.t_last_s
        dt = 0.0 if not math.isfinite(t_last) else max(0.0, t_s - t_last)
        ov = override or _NO_OVERRIDE

        # --- lateral: heading -> rudder
        if ov.rudder_rad is None:
            if not self._rudder_closed:  # bumpless return to closed loop from where the rudder is
                self.heading_pid.reset(output=self.rudder_rad, t_s=t_last)
                self._rudder_closed = True
            err = ssa(ref.heading_ref_rad - heading_rad)
            r_ref = ref.heading_ref_rate_radps
            self.rudder_rad = self.heading_pid.update(err, r_ref - yaw_rate_radps, t_s, ref_rate=r_ref)
        else:
            c = self.cfg.heading
            self.rudder_rad = self._slew(self.rudder_rad, ov.rudder_rad, c.output_rate_limit, dt,
                                         c.output_limit)
            self._rudder_closed = False

        # --- longitudinal: depth -> pitch reference -> stern plane
        if ov.stern_plane_rad is None:
            if not self._stern_closed:
                self.pitch_pid.reset(output=self.stern_plane_rad, t_s=t_last)
                self.depth_pid.reset(t_s=t_last)
                self._stern_closed = True
            z_dot = depth_rate_mps
            if not math.isfinite(z_dot):
                z_dot = -u_mps * math.sin(pitch_rad)
            z_err = ref.depth_ref_m - depth_m
            self.pitch_ref_rad = -self.depth_pid.update(z_err, 0.0 - z_dot, t_s)
            self.stern_plane_rad = self.pitch_pid.update(pitch_rad - self.pitch_ref_rad, pitch_rate_radps, t_s)
        else:
            c = self.cfg.pitch
            self.stern_plane_rad = self._slew(self.stern_plane_rad, ov.stern_plane_rad,
                                              c.output_rate_limit, dt, c.output_limit)
            self._stern_closed = False

        if dt > 0.0 or not math.isfinite(t_last):
            self.t_last_s = t_s

        # --- thruster
        on = ref.thruster_on if ov.thruster_on is None else ov.thruster_on
        if ov.thruster_rpm is not None and on:
            rpm = max(0.0, ov.thruster_rpm)
        else:
            rpm = self.thruster_rpm(on, ref.thruster_rpm_setpoint)
        return ActuatorCommand(t_s=t_s, thruster_rpm=rpm, rudder_rad=self.rudder_rad,
                               stern_plane_rad=self.stern_plane_rad, thruster_on=on and rpm > 0.0)
