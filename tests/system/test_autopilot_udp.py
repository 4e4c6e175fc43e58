"""The autopilot driver against the autopilot emulator over real UDP on 127.0.0.1.

The emulator runs as its own process (``python -m sim.autopilot_emulator``), as a real autopilot would, so
no MAVLink global (wire version, dialect) is shared with the driver. Timeouts are shortened (override
0.5 s, link loss 0.5 s at a 5 Hz heartbeat) to keep the file to a few seconds.
"""

from __future__ import annotations

import asyncio
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from app.config import Config, replace
from drivers.autopilot import Autopilot, LinkEvent, actuator_pwms
from drivers.mavlink_link import MavlinkLink
from drivers.vocab.messages import ActuatorCommand, ActuatorFeedback
from sim.autopilot_emulator import AutopilotEmulator
from tools.harness import free_udp_port

ROOT = Path(__file__).resolve().parents[2]
OVERRIDE_TIMEOUT_S = 0.5
WAIT_S = 5.0  # generous upper bound for anything to arrive on a loaded machine


def short_timeouts(cfg: Config, mode: str = "rc_override", stale_s: float = 1.0) -> Config:
    return replace(cfg, {"links": {"autopilot": {
        "command_mode": mode, "link_timeout_s": 0.5, "ack_timeout_s": 0.5, "command_stale_s": stale_s,
        "stern_plane": {"reversed": True},  # exercise a reversed map end to end
        "emulator": {"override_timeout_s": OVERRIDE_TIMEOUT_S, "heartbeat_rate_hz": 5.0,
                     "telemetry_rate_hz": 20.0}}}})


class EmulatorProcess:
    """``python -m sim.autopilot_emulator`` on a port; ready once it prints its listening line."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.proc: asyncio.subprocess.Process | None = None

    async def start(self) -> None:
        self.proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "sim.autopilot_emulator", "--listen", f"udpin:127.0.0.1:{self.port}",
            "--override-timeout-s", str(OVERRIDE_TIMEOUT_S), "--heartbeat-rate-hz", "5",
            "--telemetry-rate-hz", "20", "--battery-v", "23.5", "--depth-m", "2.5",
            cwd=ROOT, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
        assert self.proc.stdout is not None
        line = await asyncio.wait_for(self.proc.stdout.readline(), 30.0)
        assert b"listening on udpin:127.0.0.1" in line, line

    async def stop(self) -> dict[str, Any]:
        """SIGTERM, then the JSON summary it prints on the way out."""
        assert self.proc is not None and self.proc.stdout is not None
        if self.proc.returncode is None:
            self.proc.terminate()
        out = await asyncio.wait_for(self.proc.stdout.read(), 10.0)
        await self.proc.wait()
        lines = [ln for ln in out.decode().splitlines() if ln.startswith("{")]
        return json.loads(lines[-1]) if lines else {}

    def kill(self) -> None:
        if self.proc is not None and self.proc.returncode is None:
            self.proc.kill()


async def wait_feedback(ap: Autopilot, pred: Callable[[ActuatorFeedback], bool],
                        timeout_s: float = WAIT_S) -> ActuatorFeedback:
    """The first feedback (arriving from now on) that satisfies ``pred``."""
    with ap.subscribe_feedback() as sub:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        last = None
        while (remaining := deadline - loop.time()) > 0:
            try:
                last = await sub.get(remaining)
            except TimeoutError:
                break
            if pred(last):
                return last
    raise AssertionError(f"no feedback matching within {timeout_s} s; last {last}")


async def wait_event(sub: Any, kind: str, timeout_s: float = WAIT_S) -> LinkEvent:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while (remaining := deadline - loop.time()) > 0:
        ev = await sub.get(remaining)
        if ev.kind == kind:
            return ev
    raise AssertionError(f"no {kind!r} link event within {timeout_s} s")


def pwms_of(fb: ActuatorFeedback) -> tuple[int, int, int]:
    return fb.thruster_pwm, fb.rudder_pwm, fb.stern_plane_pwm


class Controller:
    """Stands in for the control service: refreshes the command at 10 Hz until stopped."""

    def __init__(self, ap: Autopilot) -> None:
        self.ap = ap
        self.task: asyncio.Task[None] | None = None

    def run(self, cmd: ActuatorCommand) -> None:
        self.halt()

        async def loop() -> None:
            while True:
                self.ap.set_command(cmd)
                await asyncio.sleep(0.1)

        self.task = asyncio.create_task(loop())

    def halt(self) -> None:
        if self.task is not None:
            self.task.cancel()
            self.task = None


def test_arm_command_timeout_wrong_sysid_disarm_and_link_loss(cfg: Config) -> None:
    """GIVEN the emulator in its own process and the driver on udpout
    WHEN the driver arms, streams a command, stops, while an intruder with sysid 42 sends overrides
    THEN the PWM read back is the driver's, the outputs fall to trim only after the override timeout,
    the intruder changes nothing, disarm holds, and the emulator's death and return are both reported."""
    c = short_timeouts(cfg)
    ap_cfg = c.links.autopilot
    port = free_udp_port()

    async def scenario() -> dict[str, Any]:
        emu = EmulatorProcess(port)
        await emu.start()
        ap = Autopilot.from_config(c.links.autopilot, uri=f"udpout:127.0.0.1:{port}")
        intruder = MavlinkLink(f"udpout:127.0.0.1:{port}", source_system=42, source_component=190, name="intruder")
        try:
            events = ap.subscribe_events()
            await ap.start()
            await intruder.open()
            await wait_event(events, "up")
            await ap.arm()
            assert ap.armed is True

            cmd = ActuatorCommand(t_s=0.0, thruster_rpm=450.0, rudder_rad=0.2, stern_plane_rad=-0.1)
            want = actuator_pwms(cmd, ap_cfg)
            want3 = (want[ap_cfg.thruster.channel], want[ap_cfg.rudder.channel], want[ap_cfg.stern_plane.channel])
            assert want3 == (1700, 1653, 1576)  # 450/900 rpm; 0.2/0.5236 rad; reversed stern plane
            control = Controller(ap)
            control.run(cmd)
            fb = await wait_feedback(ap, lambda f: pwms_of(f) == want3)
            assert fb.armed and abs(fb.battery_v - 23.5) < 1e-9
            assert ap.depth is not None and abs(ap.depth.depth_m - 2.5) < 1e-4  # SCALED_PRESSURE read back

            # The intruder (not the GCS sysid) overrides every channel of ours with 1234 at 20 Hz.
            bad = [65535] * 8 + [0] * 10
            for ch in want:
                bad[ch - 1] = 1234

            async def intrude() -> None:
                while True:
                    intruder.send(intruder.mav.rc_channels_override_encode(1, 1, *bad))
                    await asyncio.sleep(0.05)

            intrude_task = asyncio.create_task(intrude())
            seen: list[tuple[int, int, int]] = []
            with ap.subscribe_feedback() as sub:
                for _ in range(10):  # half a second of read-back while both stream
                    seen.append(pwms_of(await sub.get(WAIT_S)))
            assert all(s == want3 for s in seen), seen

            # The driver stops; the emulator holds until its timeout, then trims; the intruder cannot hold it.
            control.halt()
            ap.clear_command()
            trim3 = (ap_cfg.thruster.pwm_trim, ap_cfg.rudder.pwm_trim, ap_cfg.stern_plane.pwm_trim)
            await wait_feedback(ap, lambda f: pwms_of(f) == trim3)
            intrude_task.cancel()

            # Commands flow again, then disarm: trim while disarmed, whatever is streamed.
            control.run(cmd)
            await wait_feedback(ap, lambda f: pwms_of(f) == want3)
            await ap.disarm()
            assert ap.armed is False
            fb = await wait_feedback(ap, lambda f: not f.armed)
            assert pwms_of(await wait_feedback(ap, lambda f: True)) == trim3
            control.halt()

            # Link loss: the emulator dies; then it comes back on the same port.
            summary = await emu.stop()
            lost = await wait_event(events, "lost")
            assert lost.silence_s > ap_cfg.link_timeout_s
            assert not ap.link_up
            emu2 = EmulatorProcess(port)
            await emu2.start()
            try:
                back = await wait_event(events, "regained")
                assert back.silence_s > ap_cfg.link_timeout_s and ap.link_up
            finally:
                await emu2.stop()
            assert ap.link.stats.bad_frames == 0
            return summary
        finally:
            await ap.stop()
            await intruder.close()
            emu.kill()

    summary = asyncio.run(asyncio.wait_for(scenario(), 60.0))
    assert summary["overrides_wrong_sysid"] >= 5  # the intruder's messages arrived and were refused
    assert summary["overrides_accepted"] >= 10 and summary["arm_commands"] >= 2


def test_do_set_servo_mode_holds_without_timeout(cfg: Config) -> None:
    """GIVEN command_mode do_set_servo against the in-process emulator over UDP
    WHEN the driver commands and then stops
    THEN the outputs (read by the simulator through pwm_outputs and by the driver through SERVO_OUTPUT_RAW)
    follow the command, and stay there past the override timeout: DO_SET_SERVO has none."""
    c = short_timeouts(cfg, mode="do_set_servo")
    ap_cfg = c.links.autopilot
    port = free_udp_port()

    async def scenario() -> None:
        emu = AutopilotEmulator(ap_cfg, f"udpin:127.0.0.1:{port}")
        await emu.start()
        ap = Autopilot.from_config(c.links.autopilot, uri=f"udpout:127.0.0.1:{port}")
        try:
            await ap.start()
            await ap.arm()
            cmd = ActuatorCommand(t_s=0.0, thruster_rpm=-300.0, rudder_rad=-0.3, stern_plane_rad=0.25)
            want = actuator_pwms(cmd, ap_cfg)
            want3 = (want[ap_cfg.thruster.channel], want[ap_cfg.rudder.channel], want[ap_cfg.stern_plane.channel])
            ap.set_command(cmd)
            await wait_feedback(ap, lambda f: pwms_of(f) == want3)
            out = emu.pwm_outputs()
            assert tuple(out[ch - 1] for ch in (ap_cfg.thruster.channel, ap_cfg.rudder.channel,
                                                  ap_cfg.stern_plane.channel)) == want3
            ap.clear_command()
            await asyncio.sleep(2 * OVERRIDE_TIMEOUT_S)
            assert pwms_of(await wait_feedback(ap, lambda f: True)) == want3
            assert emu.stats.set_servo_accepted >= 3 and emu.stats.set_servo_refused == 0
        finally:
            await ap.stop()
            await emu.stop()

    asyncio.run(asyncio.wait_for(scenario(), 30.0))


def test_stale_command_stops_the_stream(cfg: Config) -> None:
    """GIVEN the in-process emulator and a control loop that sends one command and then hangs
    WHEN command_stale_s passes without a new command
    THEN the driver stops streaming and the emulator's override timeout puts the outputs at trim."""
    c = short_timeouts(cfg, stale_s=0.3)
    ap_cfg = c.links.autopilot
    port = free_udp_port()

    async def scenario() -> None:
        emu = AutopilotEmulator(ap_cfg, f"udpin:127.0.0.1:{port}")
        await emu.start()
        ap = Autopilot.from_config(c.links.autopilot, uri=f"udpout:127.0.0.1:{port}")
        try:
            await ap.start()
            await ap.arm()
            cmd = ActuatorCommand(t_s=0.0, thruster_rpm=600.0, rudder_rad=0.1, stern_plane_rad=0.0)
            ap.set_command(cmd)  # once, never refreshed
            want = actuator_pwms(cmd, ap_cfg)
            await wait_feedback(ap, lambda f: f.thruster_pwm == want[ap_cfg.thruster.channel])
            await wait_feedback(ap, lambda f: f.thruster_pwm == ap_cfg.thruster.pwm_trim)
            sent = ap.commands_sent
            await asyncio.sleep(0.2)
            assert ap.commands_sent == sent  # the stream is off, not just overridden
            assert emu.pwm_outputs()[ap_cfg.thruster.channel - 1] == ap_cfg.thruster.pwm_trim
        finally:
            await ap.stop()
            await emu.stop()

    asyncio.run(asyncio.wait_for(scenario(), 30.0))


def test_release_hands_back_at_once(cfg: Config) -> None:
    """GIVEN the in-process emulator with a 30 s override timeout
    WHEN the driver commands, then calls release()
    THEN the outputs go to trim well before the timeout could have done it (channels 1-8 released by 0)."""
    c = replace(short_timeouts(cfg), {"links": {"autopilot": {"emulator": {"override_timeout_s": 30.0}}}})
    ap_cfg = c.links.autopilot
    port = free_udp_port()

    async def scenario() -> None:
        emu = AutopilotEmulator(ap_cfg, f"udpin:127.0.0.1:{port}")
        await emu.start()
        ap = Autopilot.from_config(c.links.autopilot, uri=f"udpout:127.0.0.1:{port}")
        try:
            await ap.start()
            await ap.arm()
            cmd = ActuatorCommand(t_s=0.0, thruster_rpm=600.0, rudder_rad=-0.2, stern_plane_rad=0.1)
            want = actuator_pwms(cmd, ap_cfg)
            ap.set_command(cmd)
            await wait_feedback(ap, lambda f: f.rudder_pwm == want[ap_cfg.rudder.channel])
            ap.release()
            trim3 = (ap_cfg.thruster.pwm_trim, ap_cfg.rudder.pwm_trim, ap_cfg.stern_plane.pwm_trim)
            await wait_feedback(ap, lambda f: pwms_of(f) == trim3)  # 5 s at most, the timeout is 30 s
        finally:
            await ap.stop()
            await emu.stop()

    asyncio.run(asyncio.wait_for(scenario(), 30.0))


def test_a_link_cut_for_many_timeouts_is_one_loss_and_one_return_at_the_next_heartbeat(cfg: Config) -> None:
    """GIVEN the driver and the in-process emulator over UDP (link_timeout_s 0.5 s, heartbeats at 5 Hz)
    WHEN the link is cut both ways for 2.5 s (five timeouts) and then restored
    THEN exactly one "lost" (after the timeout, with the silence) and one "regained" at the first heartbeat
    after the cut, with the outage's length (the cut, to a heartbeat period and the loop's slack)."""
    c = short_timeouts(cfg)
    ap_cfg = c.links.autopilot
    port = free_udp_port()
    cut_s = 2.5

    async def scenario() -> list[LinkEvent]:
        emu = AutopilotEmulator(ap_cfg, f"udpin:127.0.0.1:{port}")
        await emu.start()
        ap = Autopilot.from_config(c.links.autopilot, uri=f"udpout:127.0.0.1:{port}")
        try:
            events = ap.subscribe_events()
            await ap.start()
            await wait_event(events, "up")
            emu.link_down = True
            lost = await wait_event(events, "lost")
            assert ap_cfg.link_timeout_s < lost.silence_s < ap_cfg.link_timeout_s + 0.5
            await asyncio.sleep(cut_s - lost.silence_s)
            assert [e.kind for e in ap.events] == ["up", "lost"] and not ap.link_up
            emu.link_down = False
            await wait_event(events, "regained")
            await asyncio.sleep(3 * ap_cfg.link_timeout_s)  # heartbeats flow: nothing more to say
            assert emu.stats.dropped_link_down > 0
            return list(ap.events)
        finally:
            await ap.stop()
            await emu.stop()

    evs = asyncio.run(asyncio.wait_for(scenario(), 30.0))
    assert [e.kind for e in evs] == ["up", "lost", "regained"]
    assert cut_s <= evs[2].silence_s <= cut_s + 0.6, evs[2]
