"""A simulated ArduPilot-style autopilot on MAVLink (UDP), with the ArduPilot semantics the app relies on.

* RC_CHANNELS_OVERRIDE is accepted only from the GCS sysid (SYSID_MYGCS, ``gcs_sysid``, 255 by default)
  and only when addressed to this system (or to 0). Channels 1-8: 0 releases the override, 65535 leaves
  it as it is; channels 9-18: 0 and 65535 leave it, 65534 releases; any other value overrides.
  Each channel's override ends ``override_timeout_s`` (RC_OVERRIDE_TIME, 3 s by default) after the last
  message that set it; then the outputs that follow it go back to their trim.
* 16 servo outputs. Output n follows RC channel k when its function is RCINk (51 + k - 1; the default is
  output n = RCINn) or RC channel n when it is RCPassThru (1). MAV_CMD_DO_SET_SERVO works on outputs whose
  function is 0, 1, 22, 23 or 51-66 (others: MAV_RESULT_FAILED), holds with no timeout, and gives way to a
  later override of the channel the output follows. Values clamp to the output's [min, max].
* Disarmed, every output sits at its trim (a conservative reading of ArduSub's safety gating, so the
  thruster cannot spin); MAV_CMD_COMPONENT_ARM_DISARM (from any sysid, as ArduPilot) arms and disarms and
  is answered with COMMAND_ACK; a HEARTBEAT goes out at once when the armed state changes.
* Telemetry: HEARTBEAT at ``heartbeat_rate_hz`` (1 Hz; MAV_TYPE_SUBMARINE, ArduPilot, SAFETY_ARMED in base_mode), and at
  ``telemetry_rate_hz`` SERVO_OUTPUT_RAW, SYS_STATUS (battery voltage) and SCALED_PRESSURE from a settable
  depth source (``drivers.vocab.pressure.depth_to_press_abs_hpa``). With ``pressure_on_telemetry=False`` the wall-clock
  loop leaves SCALED_PRESSURE out and ``send_scaled_pressure(depth_m)`` sends one when told: the SITL sends
  each depth sample of its sensor model at that sample's moment on the simulated timeline.
* Counting the app's answers: ``actuator_messages`` counts the RC_CHANNELS_OVERRIDE accepted and the
  DO_SET_SERVO received; ``await wait_actuator_messages(n, timeout_s)`` returns once it reaches ``n`` (the
  SITL's lockstep waits on it). ``clock`` (injectable) stamps overrides for RC_OVERRIDE_TIME: the SITL passes
  its simulated clock, so the timeout runs in simulated seconds whatever the speed.
* Parameters: PARAM_REQUEST_READ (by name, or by index) and PARAM_REQUEST_LIST answered with PARAM_VALUE for
  SYSID_THISMAV, SYSID_MYGCS, RC_OVERRIDE_TIME and SERVOn_FUNCTION / _MIN / _TRIM / _MAX (ArduPilot's types, the
  value C-cast in the float, as ArduPilot sends it); an unknown name goes unanswered. ``params`` at construction
  (the SITL's ``--autopilot-param NAME=VALUE``) sets them and the emulator behaves by them: an autopilot set up
  wrong, for ``hrc-auv doctor`` to find.
* The app's navigation feed to the EKF (``links.autopilot.nav_feed``): SET_GPS_GLOBAL_ORIGIN (once per boot,
  answered with GPS_GLOBAL_ORIGIN), ODOMETRY, VISION_POSITION_ESTIMATE and GPS_INPUT, recorded with their
  arrival times by ``nav_feed`` (``sim/nav_feed_sink.py``); ``nav_feed.summary()`` is in the SITL's summary.

In-process: ``AutopilotEmulator(...)``, ``await start()``, read ``pwm_outputs()`` each plant step.
Standalone: ``python -m sim.autopilot_emulator --listen udpin:127.0.0.1:14555 [--override-timeout-s S] ...``
prints one ``listening`` line when ready and a JSON summary of its counters when it stops (SIGTERM/SIGINT).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import math
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav2

from app.config import AutopilotConfig, ConfigError, load_config, replace
from drivers.autopilot import pwm_to_command
from drivers.mavlink_link import LinkError, MavlinkLink
from drivers.uri import UriError, parse_uri
from drivers.vocab.pressure import depth_to_press_abs_hpa
from sim.nav_feed_sink import NAV_FEED_TYPES, NavFeedSink

log = logging.getLogger(__name__)

N_OUTPUTS = 16
N_RC = 18
FUNCTION_DISABLED = 0
FUNCTION_RC_PASSTHRU = 1
FUNCTION_RCIN1 = 51
DO_SET_SERVO_FUNCTIONS = frozenset({0, 1, 22, 23, *range(51, 67)})



@dataclass
class EmulatorStats:
    overrides_accepted: int = 0
    overrides_wrong_sysid: int = 0  # from a sysid that is not the GCS: ignored, as ArduPilot does
    overrides_other_target: int = 0
    set_servo_accepted: int = 0
    set_servo_refused: int = 0
    arm_commands: int = 0
    unsupported_commands: int = 0
    dropped_link_down: int = 0  # messages either way lost while the link was cut (``link_down``, a fault)


class AutopilotEmulator:
    """The simulated autopilot. ``cfg`` is the app's autopilot section: its ``emulator`` table, the GCS
    sysid it accepts, and the actuators' trims and limits for the outputs they use (others: 1100/1500/1900)."""

    def __init__(self, cfg: AutopilotConfig, listen_uri: str, *, clock: Callable[[], float] = time.monotonic,
                 servo_functions: dict[int, int] | None = None, pressure_on_telemetry: bool = True,
                 params: dict[str, float] | None = None) -> None:
        self.cfg = cfg
        self.sysid = cfg.emulator.sysid
        self.compid = 1
        self.gcs_sysid = cfg.gcs_sysid
        self.override_timeout_s = cfg.emulator.override_timeout_s
        self.battery_v = cfg.emulator.battery_v
        self.clock = clock
        self.link = MavlinkLink(listen_uri, source_system=self.sysid, source_component=self.compid,
                                name="autopilot-emulator", clock=clock)
        self.functions = [FUNCTION_RCIN1 + n for n in range(N_OUTPUTS)]  # output n+1 = RCIN(n+1)
        for out, func in (servo_functions or {}).items():
            self._check_output(out)
            self.functions[out - 1] = func
        self.trim = [1500] * N_OUTPUTS
        self.pwm_min = [1100] * N_OUTPUTS
        self.pwm_max = [1900] * N_OUTPUTS
        for act in (cfg.thruster, cfg.rudder, cfg.stern_plane):
            i = act.channel - 1
            self.trim[i], self.pwm_min[i], self.pwm_max[i] = act.pwm_trim, act.pwm_min, act.pwm_max
        for name, value in (params or {}).items():  # an autopilot set up otherwise (hrc-auv doctor's test)
            self.set_param(name, value)
        self._override: list[tuple[int, float] | None] = [None] * N_RC  # (pwm, wall time set)
        self._set_servo: list[tuple[int, float] | None] = [None] * N_OUTPUTS
        self.armed = False
        self._depth_source: Callable[[], float] = lambda: 0.0
        self.pressure_on_telemetry = pressure_on_telemetry
        self.stats = EmulatorStats()
        self._actuator_waiters: list[tuple[int, asyncio.Future[tuple[int, ...]]]] = []
        # wall (monotonic) time of each actuator message, when someone measures the answers' latency
        self.actuator_times: list[float] | None = None
        self._t0 = clock()
        # the link cut both ways (a fault injected, sim/faults.py): nothing sent, everything received dropped
        self.link_down = False
        self._tasks: list[asyncio.Task[None]] = []
        self._stop_listening: Callable[[], None] | None = None
        # the app's navigation feed to the EKF (sim/nav_feed_sink.py): origin, ODOMETRY & co, recorded
        self.nav_feed = NavFeedSink(self.sysid, clock, self._send)

    @staticmethod
    def _check_output(out: int) -> None:
        if not 1 <= out <= N_OUTPUTS:
            raise ValueError(f"servo output {out} outside 1..{N_OUTPUTS}")

    # -- parameters (ArduPilot names; PARAM_REQUEST_READ / PARAM_REQUEST_LIST answered, read-only on the link) --
    def param_names(self) -> list[str]:
        """The parameters served, in index order: the ones the app relies on (``hrc-auv doctor`` reads them)."""
        names = ["SYSID_THISMAV", "SYSID_MYGCS", "RC_OVERRIDE_TIME"]
        for n in range(1, N_OUTPUTS + 1):
            names += [f"SERVO{n}_FUNCTION", f"SERVO{n}_MIN", f"SERVO{n}_TRIM", f"SERVO{n}_MAX"]
        return names

    def param(self, name: str) -> tuple[float, int] | None:
        """(value, MAV_PARAM_TYPE as ArduPilot declares it) of one parameter, None when not served."""
        if name == "SYSID_THISMAV":
            return float(self.sysid), mav2.MAV_PARAM_TYPE_INT16
        if name == "SYSID_MYGCS":
            return float(self.gcs_sysid), mav2.MAV_PARAM_TYPE_INT16
        if name == "RC_OVERRIDE_TIME":
            return float(self.override_timeout_s), mav2.MAV_PARAM_TYPE_REAL32
        out, field = self._servo_param(name)
        if out is None:
            return None
        table = {"FUNCTION": self.functions, "MIN": self.pwm_min, "TRIM": self.trim, "MAX": self.pwm_max}[field]
        return float(table[out - 1]), mav2.MAV_PARAM_TYPE_INT16

    @staticmethod
    def _servo_param(name: str) -> tuple[int | None, str]:
        head, _, field = name.partition("_")
        if head.startswith("SERVO") and head[5:].isdigit() and field in ("FUNCTION", "MIN", "TRIM", "MAX"):
            n = int(head[5:])
            if 1 <= n <= N_OUTPUTS:
                return n, field
        return None, ""

    def set_param(self, name: str, value: float) -> None:
        """Set one served parameter before the start (the emulator then behaves by it: a SERVOn_FUNCTION that
        is not RCINn leaves output n off the override); ValueError naming the parameter otherwise."""
        if not math.isfinite(value):
            raise ValueError(f"autopilot parameter {name} = {value}: not a finite number")
        if name == "SYSID_MYGCS":
            self.gcs_sysid = int(value)
        elif name == "RC_OVERRIDE_TIME":
            self.override_timeout_s = float(value)
        else:
            out, field = self._servo_param(name)
            if out is None:
                settable = "SYSID_MYGCS, RC_OVERRIDE_TIME, SERVOn_FUNCTION, SERVOn_MIN, SERVOn_TRIM, SERVOn_MAX"
                raise ValueError(f"autopilot parameter {name!r}: not one the emulator can be set up with "
                                 f"({settable}, n 1-{N_OUTPUTS})")
            table = {"FUNCTION": self.functions, "MIN": self.pwm_min, "TRIM": self.trim, "MAX": self.pwm_max}[field]
            table[out - 1] = int(value)

    def _param_value(self, name: str) -> Any | None:
        got = self.param(name)
        if got is None:
            return None
        names = self.param_names()
        return mav2.MAVLink_param_value_message(name.encode(), got[0], got[1], len(names), names.index(name))

    def _on_param_request(self, msg: Any) -> None:
        if msg.target_system not in (0, self.sysid):
            return
        if msg.get_type() == "PARAM_REQUEST_LIST":
            for name in self.param_names():
                self._send(self._param_value(name))
            return
        names = self.param_names()
        name = msg.param_id if msg.param_index < 0 else (
            names[msg.param_index] if msg.param_index < len(names) else "")
        reply = self._param_value(name)
        if reply is not None:  # an unknown name goes unanswered, as ArduPilot does
            self._send(reply)

    async def _param_loop(self, rx: Any) -> None:
        with rx:
            async for msg in rx:
                if self.link_down:
                    self.stats.dropped_link_down += 1
                    continue
                self._on_param_request(msg)

    # -- what the simulator reads and sets ---------------------------------------------------------
    def set_depth_source(self, source: Callable[[], float]) -> None:
        """Where SCALED_PRESSURE takes its depth (m, positive down) from: the SITL passes the plant's."""
        self._depth_source = source

    def set_depth_m(self, depth_m: float) -> None:
        self._depth_source = lambda: depth_m

    def _send(self, msg: Any) -> bool:
        if self.link_down:
            self.stats.dropped_link_down += 1
            return False
        return self.link.send(msg)

    def send_scaled_pressure(self, depth_m: float) -> bool:
        """Send one SCALED_PRESSURE for ``depth_m`` (m, positive down) now; False when it could not go out
        (the udpin link has not heard the app yet)."""
        return self._send(self._scaled_pressure(depth_m, self.clock()))

    def _scaled_pressure(self, depth_m: float, now: float) -> Any:
        boot_ms = int((now - self._t0) * 1e6) // 1000  # as SERVO_OUTPUT_RAW's time_usec, in ms
        return mav2.MAVLink_scaled_pressure_message(boot_ms & 0xFFFFFFFF, depth_to_press_abs_hpa(depth_m), 0.0, 2000)

    # -- the app's answers, counted ----------------------------------------------------------------
    @property
    def actuator_messages(self) -> int:
        """Actuator commands received from the app: overrides accepted plus DO_SET_SERVO (accepted or refused)."""
        s = self.stats
        return s.overrides_accepted + s.set_servo_accepted + s.set_servo_refused

    async def wait_actuator_messages(self, count: int, timeout_s: float) -> tuple[int, ...] | None:
        """Wait until ``actuator_messages`` reaches ``count``: the 16 outputs as that message left them (a
        message that comes after it, an arm command say, shows from the next answer on: the SITL's lockstep
        holds these over the period, the same in every run); None after ``timeout_s`` (wall) without."""
        if self.actuator_messages >= count:
            return self.pwm_outputs()
        fut: asyncio.Future[tuple[int, ...]] = asyncio.get_running_loop().create_future()
        waiter = (count, fut)
        self._actuator_waiters.append(waiter)
        try:
            async with asyncio.timeout(timeout_s):
                return await fut
        except TimeoutError:
            return None
        finally:
            with contextlib.suppress(ValueError):
                self._actuator_waiters.remove(waiter)

    def _actuator_message(self) -> None:
        n = self.actuator_messages
        if self.actuator_times is not None:
            self.actuator_times.append(time.monotonic())
        snapshot: tuple[int, ...] | None = None
        for count, fut in self._actuator_waiters:
            if n >= count and not fut.done():
                if snapshot is None:
                    snapshot = self.pwm_outputs()
                fut.set_result(snapshot)

    def _source_channel(self, out_index: int) -> int | None:
        func = self.functions[out_index]
        if func == FUNCTION_RC_PASSTHRU:
            return out_index + 1
        if FUNCTION_RCIN1 <= func < FUNCTION_RCIN1 + 16:
            return func - FUNCTION_RCIN1 + 1
        return None

    def _active_override(self, ch: int, now: float) -> tuple[int, float] | None:
        ov = self._override[ch - 1]
        if ov is None:
            return None
        if now - ov[1] > self.override_timeout_s:
            self._override[ch - 1] = None  # RC_OVERRIDE_TIME elapsed: the override is over
            return None
        return ov

    def output_pwm(self, out: int, now: float | None = None) -> int:
        """PWM of servo output ``out`` (1-based) now."""
        self._check_output(out)
        t = self.clock() if now is None else now
        i = out - 1
        if not self.armed:
            return self.trim[i]
        ch = self._source_channel(i)
        ov = self._active_override(ch, t) if ch is not None else None
        ss = self._set_servo[i]
        if ss is not None and (ov is None or ss[1] >= ov[1]):
            pwm = ss[0]
        elif ov is not None:
            pwm = ov[0]
        else:
            pwm = self.trim[i]
        return min(self.pwm_max[i], max(self.pwm_min[i], pwm))

    def pwm_outputs(self, now: float | None = None) -> tuple[int, ...]:
        """The 16 servo outputs' PWM now (what the simulator turns into fin angles and shaft speed)."""
        t = self.clock() if now is None else now
        return tuple(self.output_pwm(n + 1, t) for n in range(N_OUTPUTS))

    def plant_inputs(self, now: float | None = None, pwm: tuple[int, ...] | None = None) -> tuple[float, float, float]:
        """(thruster_rpm, rudder_rad, stern_plane_rad) the outputs command through the actuators' PWM maps;
        ``pwm``: outputs already read with ``pwm_outputs`` (the SITL logs them too), else read now."""
        if pwm is None:
            pwm = self.pwm_outputs(now)
        c = self.cfg
        return (pwm_to_command(pwm[c.thruster.channel - 1], c.thruster),
                pwm_to_command(pwm[c.rudder.channel - 1], c.rudder),
                pwm_to_command(pwm[c.stern_plane.channel - 1], c.stern_plane))

    # -- lifecycle ---------------------------------------------------------------------------------
    async def start(self) -> None:
        await self.link.open()
        # the commands are taken in the link's reader callback, as they are parsed: an answer the SITL waits
        # for then resolves its wait without a task's wake-up in between
        self._stop_listening = self.link.listen(self._on_command, ("RC_CHANNELS_OVERRIDE", "COMMAND_LONG"))
        self._tasks = [asyncio.create_task(self._heartbeat_loop(), name="emulator-heartbeat"),
                       asyncio.create_task(self._telemetry_loop(), name="emulator-telemetry")]
        params_rx = self.link.subscribe(("PARAM_REQUEST_READ", "PARAM_REQUEST_LIST"), maxsize=256)
        self._tasks.append(asyncio.create_task(self._param_loop(params_rx), name="emulator-params"))
        feed_rx = self.link.subscribe(NAV_FEED_TYPES, maxsize=256)
        self._tasks.append(asyncio.create_task(self.nav_feed.run(feed_rx, lambda: self.link_down),
                                               name="emulator-nav-feed"))

    async def stop(self) -> None:
        if self._stop_listening is not None:
            self._stop_listening()
            self._stop_listening = None
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        self._tasks = []
        await self.link.close()

    async def __aenter__(self) -> AutopilotEmulator:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    # -- receive -----------------------------------------------------------------------------------
    def _on_command(self, msg: Any) -> None:
        if self.link_down:
            self.stats.dropped_link_down += 1
            return
        if msg.get_type() == "RC_CHANNELS_OVERRIDE":
            self._on_override(msg)
        else:
            self._on_command_long(msg)

    def _on_override(self, msg: Any) -> None:
        if msg.get_srcSystem() != self.gcs_sysid:
            self.stats.overrides_wrong_sysid += 1
            return
        if msg.target_system not in (0, self.sysid):
            self.stats.overrides_other_target += 1
            return
        self.stats.overrides_accepted += 1
        now = self.clock()
        for ch in range(1, N_RC + 1):
            v = int(getattr(msg, f"chan{ch}_raw", 0) or 0)
            if ch <= 8:
                if v == 65535:
                    continue
                release = v == 0
            else:
                if v in (0, 65535):
                    continue
                release = v == 65534
            self._override[ch - 1] = None if release else (v, now)
        self._actuator_message()  # after the override is in force: a waiter then reads its PWM

    def _ack(self, msg: Any, command: int, result: int) -> None:
        self._send(mav2.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(),
                                                       msg.get_srcComponent()))

    def _on_command_long(self, msg: Any) -> None:
        if msg.target_system not in (0, self.sysid):
            return
        cmd = int(msg.command)
        if cmd == mav2.MAV_CMD_COMPONENT_ARM_DISARM:
            self.stats.arm_commands += 1
            arm = msg.param1 > 0.5
            changed = arm != self.armed
            self.armed = arm
            self._ack(msg, cmd, mav2.MAV_RESULT_ACCEPTED)
            if changed:
                log.info("autopilot emulator %s", "armed" if arm else "disarmed")
                self._send_heartbeat()
        elif cmd == mav2.MAV_CMD_DO_SET_SERVO:
            finite = math.isfinite(msg.param1) and math.isfinite(msg.param2)
            out = round(msg.param1) if finite else 0
            pwm = round(msg.param2) if finite else 0
            if not 1 <= out <= N_OUTPUTS or self.functions[out - 1] not in DO_SET_SERVO_FUNCTIONS:
                self.stats.set_servo_refused += 1
                self._actuator_message()
                self._ack(msg, cmd, mav2.MAV_RESULT_FAILED)
                return
            self._set_servo[out - 1] = (pwm, self.clock())
            self.stats.set_servo_accepted += 1
            self._actuator_message()
            self._ack(msg, cmd, mav2.MAV_RESULT_ACCEPTED)
        else:
            self.stats.unsupported_commands += 1
            self._ack(msg, cmd, mav2.MAV_RESULT_UNSUPPORTED)

    # -- send --------------------------------------------------------------------------------------
    def _send_heartbeat(self) -> None:
        base = mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.armed:
            base |= mav2.MAV_MODE_FLAG_SAFETY_ARMED
        state = mav2.MAV_STATE_ACTIVE if self.armed else mav2.MAV_STATE_STANDBY
        self._send(mav2.MAVLink_heartbeat_message(mav2.MAV_TYPE_SUBMARINE, mav2.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                                     mav2.SUB_MODE_MANUAL, state, 3))

    async def _heartbeat_loop(self) -> None:
        period = 1.0 / self.cfg.emulator.heartbeat_rate_hz
        while True:
            self._send_heartbeat()
            await asyncio.sleep(period)

    async def _telemetry_loop(self) -> None:
        period = 1.0 / self.cfg.emulator.telemetry_rate_hz
        while True:
            now = self.clock()
            up_us = int((now - self._t0) * 1e6)
            pwm = self.pwm_outputs(now)
            self._send(mav2.MAVLink_servo_output_raw_message(up_us & 0xFFFFFFFF, 0, *pwm[:8], *pwm[8:16]))
            mv = round(self.battery_v * 1000.0) if math.isfinite(self.battery_v) else 65535
            self._send(mav2.MAVLink_sys_status_message(0, 0, 0, 0, min(mv, 65535), -1, -1, 0, 0, 0, 0, 0, 0))
            if self.pressure_on_telemetry:
                self._send(self._scaled_pressure(float(self._depth_source()), now))
            await asyncio.sleep(period)


# --------------------------------------------------------------------------------------------------
# Standalone process
# --------------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sim.autopilot_emulator",
                                description="A simulated ArduPilot-style autopilot on MAVLink/UDP.")
    p.add_argument("--listen", default="udpin:127.0.0.1:14555",
                   help="transport URI, normally udpin:HOST:PORT (it answers whoever sent last)")
    p.add_argument("--config", default=None, help="vehicle TOML (default config/hrc_auv.toml)")
    p.add_argument("--profile", action="append", default=[], help="config profile(s) layered over it")
    p.add_argument("--override-timeout-s", type=float, default=None, help="RC_OVERRIDE_TIME, s")
    p.add_argument("--gcs-sysid", type=int, default=None, help="the only sysid whose overrides count")
    p.add_argument("--sysid", type=int, default=None, help="this autopilot's sysid")
    p.add_argument("--battery-v", type=float, default=None, help="battery voltage reported, V")
    p.add_argument("--telemetry-rate-hz", type=float, default=None, help="SERVO_OUTPUT_RAW etc. rate, Hz")
    p.add_argument("--heartbeat-rate-hz", type=float, default=None, help="HEARTBEAT rate, Hz")
    p.add_argument("--depth-m", type=float, default=0.0, help="constant depth reported in SCALED_PRESSURE")
    return p


async def _run(args: argparse.Namespace, cfg: AutopilotConfig) -> int:
    emu = AutopilotEmulator(cfg, args.listen)
    emu.set_depth_m(args.depth_m)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    await emu.start()
    print(f"autopilot emulator listening on {emu.link.uri} as system {emu.sysid}, GCS sysid {emu.gcs_sysid}, "
          f"override timeout {emu.override_timeout_s} s", flush=True)
    await stop.wait()
    await emu.stop()
    print(json.dumps({"armed": emu.armed, **asdict(emu.stats), "received": emu.link.stats.received,
                      "bad_frames": emu.link.stats.bad_frames, "nav_feed": emu.nav_feed.summary()}), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s", stream=sys.stderr)
    over: dict[str, Any] = {}
    emu_over: dict[str, Any] = {}
    if args.gcs_sysid is not None:
        over["gcs_sysid"] = args.gcs_sysid
    for key in ("override_timeout_s", "sysid", "battery_v", "telemetry_rate_hz", "heartbeat_rate_hz"):
        if getattr(args, key) is not None:
            emu_over[key] = getattr(args, key)
    if emu_over:
        over["emulator"] = emu_over
    try:
        cfg = load_config(args.config, profiles=args.profile)
        if over:
            cfg = replace(cfg, {"links": {"autopilot": over}})
        parse_uri(args.listen)
    except (ConfigError, UriError) as e:
        print(f"autopilot emulator: {e}", file=sys.stderr)
        return 2
    try:
        return asyncio.run(_run(args, cfg.links.autopilot))
    except LinkError as e:  # the port is taken, the address is not local, ...
        print(f"autopilot emulator: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
