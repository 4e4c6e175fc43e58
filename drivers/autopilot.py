"""The autopilot face (docs/drivers.md, 'The autopilot'): drive thruster, rudder and stern plane through an
ArduPilot-style autopilot over MAVLink, and read back what it puts out.

* Heartbeats at ``heartbeat_rate_hz`` from the GCS identity the autopilot accepts (``gcs_sysid``, ArduPilot
  SYSID_MYGCS, 255 by default): ArduPilot takes RC_CHANNELS_OVERRIDE only from that sysid.
* Actuator commands at a fixed ``command_rate_hz``: RC_CHANNELS_OVERRIDE into outputs set to RC
  passthrough (default), or MAV_CMD_DO_SET_SERVO per actuator (``command_mode``). Channels we do not
  drive are sent as "ignore" (65535 for 1-8, 0 for 9-18). Each actuator's value maps to PWM through its
  ``ActuatorPwmConfig`` (trim, limits, reversal, full scale). A command control has not refreshed for
  ``command_stale_s`` stops the stream, so the autopilot's override timeout (RC_OVERRIDE_TIME) neutralises
  the outputs; DO_SET_SERVO has no such timeout (a dead companion leaves the last PWM).
* Arming and disarming: COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM, resent until a COMMAND_ACK, then the
  armed flag of the autopilot's HEARTBEAT must agree.
* Read-back: SERVO_OUTPUT_RAW, HEARTBEAT (armed), SYS_STATUS (battery) into ``ActuatorFeedback``, in the
  receive loop; SCALED_PRESSURE into ``DepthSample`` (``drivers.vocab.pressure``: sea water,
  1025 kg/m^3) as the link parses it (``MavlinkLink.listen``), before any task wakes: a depth the SITL sends
  ahead of an AHRS sample is stamped, and offered to ``subscribe_depth``, before the app steps that sample.
* Link loss: no autopilot HEARTBEAT for ``link_timeout_s`` is reported (log warning and a ``LinkEvent``),
  and reported again when heartbeats come back.

Samples carry ``t_s`` from the ``nav_clock`` the app passes at construction (its navigation timeline); the
timers here (rates, timeouts) are wall-clock monotonic, as timers facing links must be. The loops run in one
TaskGroup, ``run()`` (``start()``/``stop()`` hold it for callers that have no TaskGroup of their own).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Literal

from pymavlink.dialects.v20 import ardupilotmega as mav2

from drivers.mavframe import FramePacker
from drivers.mavlink_link import MavlinkLink
from drivers.subscription import Subscription, SubscriptionClosedError
from drivers.vocab.link_settings import ActuatorPwmConfig, AutopilotLinkConfig
from drivers.vocab.messages import ActuatorCommand, ActuatorFeedback, DepthSample
from drivers.vocab.pressure import press_abs_hpa_to_depth_m

log = logging.getLogger(__name__)

RC_CHANNELS = 18
RC_IGNORE_LOW = 65535  # channels 1-8: leave this channel's override as it is
RC_RELEASE_LOW = 0  # channels 1-8: hand back to the RC receiver
RC_IGNORE_HIGH = 0  # channels 9-18 (65535 ignores as well)
RC_RELEASE_HIGH = 65534  # channels 9-18

_RX_TYPES = ("HEARTBEAT", "SERVO_OUTPUT_RAW", "SYS_STATUS")  # the receive loop's, into ``on_message``
_DEPTH_TYPE = "SCALED_PRESSURE"  # decoded as the link parses it (``_on_pressure``)
# RC_CHANNELS_OVERRIDE packed from its values at the command rate (pymavlink's bytes, without its message object)
_OVERRIDE = FramePacker(mav2.MAVLink_rc_channels_override_message)


def _result_name(result: int) -> str:
    """A COMMAND_ACK result as pymavlink names it (MAV_RESULT_DENIED, ...); a code it lacks as its number."""
    entry = mav2.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None and not entry.name.endswith("ENUM_END") else f"MAV_RESULT_{result}"


class AutopilotError(RuntimeError):
    """The autopilot refused or did not answer; the message says which command and what came back."""


@dataclass(frozen=True, slots=True)
class LinkEvent:
    """``up``: first autopilot heartbeat; ``lost``: silent for ``link_timeout_s``; ``regained``: back."""

    kind: Literal["up", "lost", "regained"]
    wall_s: float  # monotonic
    silence_s: float  # for lost: time since the last heartbeat; for regained: length of the outage


def command_period_index(t_s: float, rate_hz: float, sample_dt_s: float = 0.01) -> int:
    """The command period the AHRS sample at navigation time ``t_s`` closes, at ``rate_hz`` commands a second.

    The app answers the *last* AHRS sample of each period (the one after which the next sample starts a new
    period) with one actuator command to the autopilot (``Autopilot.send_command``), and the first sample
    of all, so the command stream's rate comes from the sample timeline, not from a wall-clock timer. The
    SITL's lockstep (``sim/sitl.py``) waits for that answer at the same samples (both sides compute this
    function), and so everything it sends with the next sample (a GPS fix, a depth) reaches an app that has
    finished the sample before: the app places it on the timeline of the sample it last processed, the
    same in every run. ``sample_dt_s`` is the AHRS period; the 1e-6 absorbs float rounding of k dT."""
    return math.floor((t_s + sample_dt_s) * rate_hz + 1e-6)


def command_to_pwm(value: float, act: ActuatorPwmConfig) -> int:
    """Actuator value (rad or rpm) to PWM: linear from trim to max (positive) or to min (negative),
    clipped at +-full_scale; ``reversed`` swaps the sides. A NaN value gives the trim."""
    if not math.isfinite(value):
        return act.pwm_trim
    x = max(-1.0, min(1.0, value / act.full_scale))
    if act.reversed:
        x = -x
    span = (act.pwm_max - act.pwm_trim) if x >= 0.0 else (act.pwm_trim - act.pwm_min)
    return round(act.pwm_trim + x * span)


def pwm_to_command(pwm: int, act: ActuatorPwmConfig) -> float:
    """Inverse of ``command_to_pwm`` inside the limits (outside, clipped to +-full_scale)."""
    p = max(act.pwm_min, min(act.pwm_max, pwm))
    x = (p - act.pwm_trim) / ((act.pwm_max - act.pwm_trim) if p >= act.pwm_trim else (act.pwm_trim - act.pwm_min))
    if act.reversed:
        x = -x
    return x * act.full_scale


def actuator_pwms(cmd: ActuatorCommand, cfg: AutopilotLinkConfig) -> dict[int, int]:
    """{channel: PWM} for one command. The thruster switch off means zero rpm (trim)."""
    rpm = cmd.thruster_rpm if cmd.thruster_on else 0.0
    return {cfg.thruster.channel: command_to_pwm(rpm, cfg.thruster),
            cfg.rudder.channel: command_to_pwm(cmd.rudder_rad, cfg.rudder),
            cfg.stern_plane.channel: command_to_pwm(cmd.stern_plane_rad, cfg.stern_plane)}


def rc_override_values(pwms: dict[int, int], release: bool = False) -> list[int]:
    """The 18 chanN_raw of an RC_CHANNELS_OVERRIDE: our channels set (or released), the others ignored."""
    vals = [RC_IGNORE_LOW] * 8 + [RC_IGNORE_HIGH] * (RC_CHANNELS - 8)
    for ch, pwm in pwms.items():
        if release:
            vals[ch - 1] = RC_RELEASE_LOW if ch <= 8 else RC_RELEASE_HIGH
        else:
            vals[ch - 1] = int(pwm)
    return vals


class Autopilot:
    """The async autopilot device: ``start()``, ``set_command()``, ``arm()``, read-back, link events."""

    def __init__(self, link: MavlinkLink, cfg: AutopilotLinkConfig, *, nav_clock: Callable[[], float] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.link = link
        self.cfg = cfg
        self.clock = clock
        t0 = clock()
        self.nav_clock: Callable[[], float] = nav_clock if nav_clock is not None else (lambda: clock() - t0)
        self._command: ActuatorCommand | None = None
        self._command_wall_s = -math.inf
        self._stale_reported = False
        self.armed: bool | None = None  # None until the first autopilot heartbeat
        self.battery_v = math.nan
        self.feedback: ActuatorFeedback | None = None
        self.depth: DepthSample | None = None
        self.link_up = False
        self.events: list[LinkEvent] = []
        self.commands_sent = 0
        self._last_heartbeat_s: float | None = None
        self._lost_at_s: float | None = None
        self._armed_changed = asyncio.Event()
        self._command_set = asyncio.Event()  # set_command: the stream has something to send
        self._group: asyncio.TaskGroup | None = None  # start()'s, until stop()
        self._runner: asyncio.Task[None] | None = None
        self._feedback_subs: list[Subscription[ActuatorFeedback]] = []
        self._depth_subs: list[Subscription[DepthSample]] = []
        self._event_subs: list[Subscription[LinkEvent]] = []
        self._owns_link = False
        # for the life of the driver (across restarts of run()): no reading is lost between two runs
        link.listen(self._on_pressure, _DEPTH_TYPE, sysid=cfg.target_sysid)

    @classmethod
    def from_config(cls, cfg: AutopilotLinkConfig, *, uri: str,
                    nav_clock: Callable[[], float] | None = None) -> Autopilot:
        """An autopilot on a link of its own to ``uri`` (the app's ``links.autopilot_uri``), sending as the
        GCS it accepts (``cfg.gcs_sysid``, ``cfg.gcs_compid``)."""
        link = MavlinkLink(uri, source_system=cfg.gcs_sysid, source_component=cfg.gcs_compid, name="autopilot")
        ap = cls(link, cfg, nav_clock=nav_clock)
        ap._owns_link = True
        return ap

    # -- lifecycle --------------------------------------------------------------------------------
    async def run(self) -> None:
        """The driver's loops in one TaskGroup of its own, until cancelled (for an app that supervises its
        tasks: a loop that fails brings this coroutine down with it instead of dying unnoticed); with them
        the link's upkeep (``MavlinkLink.run``) when the driver opened the link itself."""
        if self._owns_link and not self.link.transport_up:
            await self.link.open()
        rx = self.link.subscribe(_RX_TYPES, sysid=self.cfg.target_sysid, maxsize=512)
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._rx_loop(rx), name="autopilot-rx")
                tg.create_task(self._heartbeat_loop(), name="autopilot-heartbeat")
                tg.create_task(self._command_loop(), name="autopilot-commands")
                tg.create_task(self._monitor_loop(), name="autopilot-link-monitor")
                if self._owns_link:
                    tg.create_task(self.link.run(), name="autopilot-link")
        finally:
            rx.close()

    async def start(self) -> None:
        """``run()`` in a TaskGroup held until ``stop()``, for tests and tools that have none of their own;
        ``start()`` and ``stop()`` are called from one task (as ``async with`` does), the group's parent."""
        if self._owns_link and not self.link.transport_up:  # a refused open is raised here, to the caller
            await self.link.open()
        group = asyncio.TaskGroup()
        await group.__aenter__()
        self._group = group
        self._runner = group.create_task(self.run(), name="autopilot")
        await asyncio.sleep(0)  # run() subscribes before start() returns, as the loops did

    async def stop(self) -> None:
        group, runner = self._group, self._runner
        self._group = self._runner = None
        try:
            if group is not None and runner is not None:
                runner.cancel()
                await group.__aexit__(None, None, None)
        finally:
            for subs in (self._feedback_subs, self._depth_subs, self._event_subs):
                for s in list(subs):
                    s.close()
            if self._owns_link:
                await self.link.close()

    async def __aenter__(self) -> Autopilot:
        await self.start()
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        await self.stop()

    # -- commands ---------------------------------------------------------------------------------
    def send_command(self, cmd: ActuatorCommand) -> None:
        """Send this command now, once (the app calls it at the first AHRS sample of each command period,
        ``command_period_index``). It stops the wall-clock stream of ``set_command``: with samples flowing the
        stream follows the sample timeline, and when they stop so do the commands, and the autopilot's
        override timeout takes over."""
        self._command = None
        self._command_wall_s = self.clock()
        if self.link.transport_up:
            self._send_command_once(cmd)

    def set_command(self, cmd: ActuatorCommand) -> None:
        """The command to stream from now on at the fixed wall-clock rate (``command_rate_hz``): for when
        there are no AHRS samples to pace the stream (an AHRS failsafe holding ABORT's outputs)."""
        self._command = cmd
        self._command_wall_s = self.clock()
        self._stale_reported = False
        self._command_set.set()

    def clear_command(self) -> None:
        """Stop streaming: the autopilot's override timeout then puts its outputs at trim."""
        self._command = None

    def release(self) -> None:
        """Stop streaming and hand our channels back at once (0 on 1-8, 65534 on 9-18)."""
        self._command = None
        pwms = actuator_pwms(ActuatorCommand(0.0, 0.0, 0.0, 0.0), self.cfg)
        if self.cfg.command_mode == "rc_override" and self.link.transport_up:
            self._send_override(rc_override_values(pwms, release=True))

    def pwms_for(self, cmd: ActuatorCommand) -> dict[int, int]:
        return actuator_pwms(cmd, self.cfg)

    def _send_override(self, vals: list[int]) -> None:
        self.link.send_packed(_OVERRIDE, self.cfg.target_sysid, self.cfg.target_compid, *vals)

    def _send_command_once(self, cmd: ActuatorCommand) -> None:
        pwms = actuator_pwms(cmd, self.cfg)
        if self.cfg.command_mode == "rc_override":
            self._send_override(rc_override_values(pwms))
        else:
            for ch, pwm in pwms.items():
                self.link.send(mav2.MAVLink_command_long_message(self.cfg.target_sysid, self.cfg.target_compid,
                                                                 mav2.MAV_CMD_DO_SET_SERVO, 0, ch, pwm, 0, 0, 0, 0, 0))
        self.commands_sent += 1

    async def _command_loop(self) -> None:
        period = 1.0 / self.cfg.command_rate_hz
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            cmd = self._command
            if cmd is None:
                # nothing to stream (the app paces its commands by the samples): sleep until set_command, then
                # go on from the tick of the stream's grid that follows, as if the loop had ticked all along
                self._command_set.clear()
                await self._command_set.wait()
                now = loop.time()
                if next_t < now:
                    next_t += math.ceil((now - next_t) / period) * period
                await asyncio.sleep(next_t - now)
                continue
            if self.link.transport_up:
                age = self.clock() - self._command_wall_s
                if age <= self.cfg.command_stale_s:
                    self._send_command_once(cmd)
                elif not self._stale_reported:
                    self._stale_reported = True
                    log.warning("autopilot: no new actuator command for %.2f s: stream stopped, the autopilot's "
                                "override timeout takes over", age)
            next_t += period
            delay = next_t - loop.time()
            if delay < -period:  # fell behind (a stalled loop): resynchronise rather than burst
                next_t = loop.time()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))

    async def _heartbeat_loop(self) -> None:
        period = 1.0 / self.cfg.heartbeat_rate_hz
        while True:
            if self.link.transport_up:
                self.link.send(mav2.MAVLink_heartbeat_message(mav2.MAV_TYPE_GCS, mav2.MAV_AUTOPILOT_INVALID, 0, 0,
                                                             mav2.MAV_STATE_ACTIVE, 3))
            await asyncio.sleep(period)

    # -- arming -----------------------------------------------------------------------------------
    async def arm(self, sent: bool = False) -> None:
        await self._arm_disarm(True, sent)

    async def disarm(self, sent: bool = False) -> None:
        await self._arm_disarm(False, sent)

    def send_arm(self, arm: bool) -> None:
        """The first MAV_CMD_COMPONENT_ARM_DISARM now, in the caller's step (then ``arm(sent=True)`` waits for
        its answer and resends if need be): the autopilot sees it before the next actuator command, at the
        same place of the stream in every run."""
        self.link.send(mav2.MAVLink_command_long_message(self.cfg.target_sysid, self.cfg.target_compid,
                                                         mav2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0 if arm else 0.0,
                                                         0, 0, 0, 0, 0, 0))

    async def _arm_disarm(self, arm: bool, sent: bool = False) -> None:
        what = "arm" if arm else "disarm"
        await self._command_long(mav2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0 if arm else 0.0, 0, 0, 0, 0, 0, 0), what,
                                 first_sent=sent)
        # The ACK says the autopilot took the command; its HEARTBEAT says what it is now.
        deadline = self.clock() + self.cfg.link_timeout_s
        while self.armed is not arm:
            remaining = deadline - self.clock()
            if remaining <= 0:
                raise AutopilotError(f"{what}: COMMAND_ACK accepted but the autopilot's HEARTBEAT still says "
                                     f"{'disarmed' if arm else 'armed'} after {self.cfg.link_timeout_s} s")
            self._armed_changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._armed_changed.wait(), remaining)

    async def _command_long(self, command: int, params: tuple[float, ...], what: str,
                            first_sent: bool = False) -> None:
        cfg = self.cfg
        result: int | None = None
        with self.link.subscribe("COMMAND_ACK", sysid=cfg.target_sysid, maxsize=64) as acks:
            for attempt in range(cfg.command_retries):
                if attempt or not first_sent:
                    self.link.send(mav2.MAVLink_command_long_message(cfg.target_sysid, cfg.target_compid, command,
                                                                     attempt, *params))
                deadline = self.clock() + cfg.ack_timeout_s
                while result is None:
                    remaining = deadline - self.clock()
                    if remaining <= 0:
                        break
                    try:
                        ack = await acks.get(remaining)
                    except (TimeoutError, SubscriptionClosedError):
                        break
                    if ack.command == command:
                        result = int(ack.result)
                if result is not None:
                    break
        if result is None:
            raise AutopilotError(f"{what}: no COMMAND_ACK from system {cfg.target_sysid} after "
                                 f"{cfg.command_retries} tries of {cfg.ack_timeout_s} s ({self.link.uri})")
        if result != mav2.MAV_RESULT_ACCEPTED:
            raise AutopilotError(f"{what}: refused by the autopilot: {_result_name(result)}")

    # -- read-back --------------------------------------------------------------------------------
    async def _rx_loop(self, rx: Subscription[Any]) -> None:
        with rx:
            async for msg in rx:
                self.on_message(msg)

    def on_message(self, msg: Any) -> None:
        """One message of ``_RX_TYPES`` from the autopilot's system (the receive loop's; the fuzzer calls it
        directly)."""
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            if msg.get_srcComponent() == self.cfg.target_compid:
                self._on_heartbeat(msg)
        elif mtype == "SERVO_OUTPUT_RAW":
            self._on_servo_output(msg)
        elif mtype == "SYS_STATUS" and msg.voltage_battery != 65535:  # UINT16_MAX: not sent by the autopilot
            self.battery_v = msg.voltage_battery / 1000.0

    def _on_pressure(self, msg: Any) -> None:
        """A SCALED_PRESSURE from the autopilot's system, as the link parses it: the depth, stamped with the
        navigation time now (NaN before the first AHRS sample), to every ``subscribe_depth``."""
        d = DepthSample(t_s=self.nav_clock(), depth_m=press_abs_hpa_to_depth_m(msg.press_abs))
        self.depth = d
        for s in list(self._depth_subs):
            s.offer(d)

    def _on_heartbeat(self, msg: Any) -> None:
        now = self.clock()
        armed = bool(msg.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED)
        if armed != self.armed:
            self.armed = armed
            self._armed_changed.set()
        self._last_heartbeat_s = now
        if not self.link_up:
            self.link_up = True
            if self._lost_at_s is None:
                self._event(LinkEvent("up", now, 0.0))
                log.info("autopilot: heartbeat from system %d on %s", self.cfg.target_sysid, self.link.uri)
            else:
                outage = now - self._lost_at_s
                self._event(LinkEvent("regained", now, outage))
                log.warning("autopilot: link regained after %.1f s without heartbeat", outage)

    def _on_servo_output(self, msg: Any) -> None:
        cfg = self.cfg

        def out(ch: int) -> int:
            return int(getattr(msg, f"servo{ch}_raw", 0) or 0)

        fb = ActuatorFeedback(t_s=self.nav_clock(), thruster_pwm=out(cfg.thruster.channel),
                              rudder_pwm=out(cfg.rudder.channel), stern_plane_pwm=out(cfg.stern_plane.channel),
                              armed=bool(self.armed), battery_v=self.battery_v)
        self.feedback = fb
        for s in list(self._feedback_subs):
            s.offer(fb)

    async def _monitor_loop(self) -> None:
        step = min(0.1, self.cfg.link_timeout_s / 10.0)
        deferred = False
        while True:
            due = self.clock() + step
            await asyncio.sleep(step)
            # woken more than a step late: this process stalled (a loaded machine, a pause), and heartbeats that
            # came meanwhile may still wait unread in the socket; the verdict waits one step for the reader, once
            # (a link really silent is still judged, a step later)
            if self.clock() - due > step and not deferred:
                deferred = True
                continue
            deferred = False
            last = self._last_heartbeat_s
            if self.link_up and last is not None:
                silence = self.clock() - last
                if silence > self.cfg.link_timeout_s:
                    self.link_up = False
                    self._lost_at_s = last
                    self._event(LinkEvent("lost", self.clock(), silence))
                    log.warning("autopilot: link lost: no heartbeat from system %d for %.1f s (%s)",
                                self.cfg.target_sysid, silence, self.link.uri)

    def _event(self, ev: LinkEvent) -> None:
        self.events.append(ev)
        for s in list(self._event_subs):
            s.offer(ev)

    # -- subscriptions ----------------------------------------------------------------------------
    def subscribe_feedback(self, maxsize: int = 64) -> Subscription[ActuatorFeedback]:
        return self._add_sub(self._feedback_subs, maxsize)

    def subscribe_depth(self, maxsize: int = 64) -> Subscription[DepthSample]:
        return self._add_sub(self._depth_subs, maxsize)

    def subscribe_events(self, maxsize: int = 64) -> Subscription[LinkEvent]:
        return self._add_sub(self._event_subs, maxsize)

    @staticmethod
    def _add_sub(subs: list[Subscription[Any]], maxsize: int) -> Subscription[Any]:
        def remove(s: Subscription[Any]) -> None:
            with contextlib.suppress(ValueError):
                subs.remove(s)

        sub: Subscription[Any] = Subscription(lambda _x: True, maxsize, remove)
        subs.append(sub)
        return sub
