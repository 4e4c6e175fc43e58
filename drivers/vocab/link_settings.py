"""The drivers' link settings: what each device driver is configured with, declared here once with unit,
bounds and meaning, below the drivers so that none of them needs the app to know its own settings.

``drivers/gps.py`` takes a ``GpsLinkConfig``, ``drivers/mti.py`` an ``MtiLinkConfig``, ``drivers/autopilot.py``
an ``AutopilotLinkConfig`` (with one ``ActuatorPwmConfig`` per actuator). The app's ``Config`` holds them under
``links`` (``links.gps``, ``links.mti``, ``links.autopilot``: ``app/config.py``), with the same keys and the
same refusals as any other section; the URIs stay in the app's ``links`` table beside them.
"""

from __future__ import annotations

from typing import Literal

from pydantic import model_validator

from drivers.vocab.schema import P, Section


class GpsLinkConfig(Section):
    """The GPS driver (drivers/gps.py): reconnects and placing fixes on the navigation timeline."""

    reconnect_interval_s: float = P(1.0, "s", "wait between attempts to reopen a lost GPS port", gt=0.0, le=60.0)
    stale_timeout_s: float = P(5.0, "s", "no good fix for this long: the GPS is lost; no byte: its port is "
                               "also reopened", gt=0.1, le=600.0)
    latency_s: float = P(0.0, "s", "fix validity to first byte of its epoch, minimum (receiver data sheet)",
                         ge=0.0, le=2.0)
    time_window_epochs: int = P(16, "-", "epochs over which the UTC-to-timeline offset takes its minimum",
                                ge=1, le=1000)
    time_reset_s: float = P(1.0, "s", "offset jump that restarts the UTC-to-timeline mapping", gt=0.0, le=60.0)


class MtiLinkConfig(Section):
    """The MTi driver (drivers/mti.py): configuration handshake and reconnects. The output rate is given
    apart (the app's ``sensors.ahrs.rate_hz``)."""

    ack_timeout_s: float = P(0.5, "s", "wait for each MTi acknowledgement before resending", gt=0.01, le=10.0)
    retries: int = P(3, "-", "sends of one configuration message before the link is reopened", ge=1, le=20)
    stale_timeout_s: float = P(1.0, "s", "no MTData2 for this long while measuring: the AHRS is lost and the "
                               "MTi configured again", gt=0.05, le=60.0)
    reconnect_interval_s: float = P(0.5, "s", "wait between attempts to reopen a lost MTi port", gt=0.0,
                                    le=60.0)
    # A corrupted length byte claims up to 2 kB (an extended length): the decoder would hold the frames after
    # it, or in Config state (the device silent) the acknowledgement, until that many bytes came. Streaming at
    # 115200 Bd the bytes of one frame come back to back (a USB adapter's latency timer delays them by at most
    # 16 ms), so a frame whose rest has not come for this long never will.
    partial_frame_timeout_s: float = P(0.05, "s", "a partial Xbus frame with no byte for this long is judged "
                                       "truncated and its bytes searched again for frames", gt=0.001, le=1.0)


class ActuatorPwmConfig(Section):
    """One actuator's PWM map on the autopilot (drivers/autopilot.py). The value is clipped to
    [-full_scale, full_scale]; positive values go linearly from pwm_trim to pwm_max, negative ones from
    pwm_trim to pwm_min (reversed swaps the sides). ``channel`` is both the RC input the override drives and
    the servo output that follows it (SERVOn_FUNCTION = RCINn, n = channel: ArduPilot's RC passthrough)."""

    channel: int = P(1, "-", "RC channel / servo output number, 1-based", ge=1, le=16)
    pwm_min: int = P(1100, "us", "PWM at -full_scale (+full_scale when reversed)", ge=800, le=2200)
    pwm_trim: int = P(1500, "us", "PWM at zero: the neutral the autopilot falls back to", ge=800, le=2200)
    pwm_max: int = P(1900, "us", "PWM at +full_scale (-full_scale when reversed)", ge=800, le=2200)
    reversed: bool = False
    full_scale: float = P(0.5236, "rad or rpm", "command magnitude at pwm_max / pwm_min: rad for a fin, "
                          "rpm for the thruster", gt=0.0, le=1e5)

    @model_validator(mode="after")
    def _ordered(self) -> ActuatorPwmConfig:
        if not self.pwm_min < self.pwm_trim < self.pwm_max:
            raise ValueError(f"needs pwm_min < pwm_trim < pwm_max, got {self.pwm_min}, {self.pwm_trim}, "
                             f"{self.pwm_max} us")
        return self


class AutopilotLinkConfig(Section):
    """The MAVLink autopilot face (drivers/autopilot.py; docs/drivers.md, 'The autopilot'): what the driver
    sends as, to whom, how often, and each actuator's PWM map. The app's ``links.autopilot`` table adds the
    simulated autopilot's and the navigation feed's settings to these (``app.config.AutopilotConfig``)."""

    command_mode: Literal["rc_override", "do_set_servo"] = "rc_override"
    command_rate_hz: float = P(20.0, "Hz", "fixed rate of the actuator command stream", gt=1.0, le=100.0)
    command_stale_s: float = P(1.0, "s", "stop streaming a command control has not refreshed for this long "
                               "(the autopilot's override timeout then neutralises the outputs)", gt=0.05, le=60.0)
    heartbeat_rate_hz: float = P(1.0, "Hz", "GCS heartbeat rate toward the autopilot", gt=0.1, le=10.0)
    gcs_sysid: int = P(255, "-", "sysid we send from: the one the autopilot accepts as its GCS (SYSID_MYGCS)",
                       ge=1, le=255)
    gcs_compid: int = P(190, "-", "component we send from (190: MAV_COMP_ID_MISSIONPLANNER)", ge=0, le=255)
    target_sysid: int = P(1, "-", "the autopilot's system id", ge=1, le=255)
    target_compid: int = P(1, "-", "the autopilot's component id", ge=0, le=255)
    link_timeout_s: float = P(3.0, "s", "no autopilot HEARTBEAT for this long: the link is reported lost",
                              gt=0.1, le=120.0)
    ack_timeout_s: float = P(1.0, "s", "wait for a COMMAND_ACK before resending a command", gt=0.01, le=30.0)
    command_retries: int = P(3, "-", "sends of an arm/disarm command before giving up", ge=1, le=20)
    thruster: ActuatorPwmConfig = ActuatorPwmConfig(channel=3, full_scale=900.0)
    rudder: ActuatorPwmConfig = ActuatorPwmConfig(channel=1)
    stern_plane: ActuatorPwmConfig = ActuatorPwmConfig(channel=2)

    @model_validator(mode="after")
    def _distinct_channels(self) -> AutopilotLinkConfig:
        chans = (self.thruster.channel, self.rudder.channel, self.stern_plane.channel)
        if len(set(chans)) != 3:
            raise ValueError(f"thruster, rudder and stern_plane need distinct channels, got {chans}")
        return self
