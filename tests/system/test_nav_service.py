"""The app's navigation service against a real autopilot over UDP (the in-process emulator): the AHRS falling
silent and the autopilot's heartbeat stopping each abort the mission once, say so at CRITICAL, and put out
the abort command; their return is said and leaves the vehicle where it is. Plus the bus the service
publishes on: a stalled subscriber loses its own oldest items, counted, and never holds the publisher up."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable
from typing import Any

from app.config import Config, replace
from app.mission import MissionState
from app.mission_files import waypoint
from app.services.bus import Bus, Topic
from app.services.nav import NavService
from app.services.step_times import StepTimes
from app.vehicle import Arm, Notice, Severity, StartMission, UploadMission, VehicleTick
from drivers.autopilot import Autopilot, actuator_pwms
from drivers.vocab.messages import GpsFix, ImuSample
from sim.autopilot_emulator import AutopilotEmulator
from tools.harness import free_udp_port

DT_S = 0.01
WAIT_S = 5.0  # upper bound for anything to happen on a loaded machine; the checks are on what happened


def short(cfg: Config) -> Config:
    return replace(cfg, {
        "mission": {"current_id_enable": False, "ahrs_timeout_s": 0.3},
        "links": {"autopilot": {"link_timeout_s": 0.5, "ack_timeout_s": 1.0,
                                "emulator": {"heartbeat_rate_hz": 10.0, "telemetry_rate_hz": 20.0}}}})


def imu(t: float) -> ImuSample:
    return ImuSample(t_s=t, quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0, heading_rad=0.0,
                     gyro_frd_radps=(0.0, 0.0, 0.0), accel_frd_mps2=(0.0, 0.0, -9.81))


class Vehicle:
    """The service's tasks as the app runs them, fed samples at the AHRS's 100 Hz by ``feed``."""

    def __init__(self, cfg: Config, port: int) -> None:
        self.cfg = cfg
        self.bus = Bus()
        self.notices = self.bus.subscribe(Topic.NOTICE, "test", maxsize=4096)
        self.tick = VehicleTick(cfg, strategies=("mains",))
        self.tick.warm_up()  # as the app does: the filters' first step is not paid on the loop
        self.ap = Autopilot.from_config(cfg.links.autopilot, uri=f"udpout:127.0.0.1:{port}",
                                        nav_clock=self.tick.nav_clock)
        self.nav = NavService(cfg, self.tick, self.bus, autopilot=self.ap)
        self.t_s = 0.0
        self.said: list[Notice] = []
        self._tasks: list[asyncio.Task[Any]] = []
        self._feeding: asyncio.Task[None] | None = None

    async def start(self) -> None:
        events = self.ap.subscribe_events()
        await self.ap.start()
        nav = self.nav
        self._tasks = [asyncio.create_task(c) for c in (nav.run_tick(), nav.run_watchdog(),
                                                          nav.run_autopilot_events(), nav.run_commands())]
        while (ev := await events.get(WAIT_S)) is not None and ev.kind != "up":
            pass
        events.close()
        assert self.ap.link_up, "no heartbeat from the emulator"

    async def stop(self) -> None:
        self.halt()
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await t
        await self.ap.stop()

    def feed(self) -> None:
        async def loop() -> None:
            while True:
                self.nav.put_imu(imu(self.t_s))
                self.t_s = round(self.t_s + DT_S, 6)
                await asyncio.sleep(DT_S)

        self._feeding = asyncio.create_task(loop())

    def halt(self) -> None:
        if self._feeding is not None:
            self._feeding.cancel()
            self._feeding = None

    async def said_that(self, pred: Callable[[Notice], bool]) -> Notice:
        for n in self.said:
            if pred(n):
                return n
        loop = asyncio.get_running_loop()
        end = loop.time() + WAIT_S
        while (left := end - loop.time()) > 0:
            n = await self.notices.get(left)
            if n is None:
                break
            self.said.append(n)
            if pred(n):
                return n
        raise AssertionError(f"not said within {WAIT_S} s; said: {[x.text for x in self.said]}")

    async def fly(self) -> None:
        """A fix, a two-leg mission, armed and started, samples flowing."""
        o = self.tick.origin
        lat, lon = o.to_geodetic(0.0, 0.0)
        self.nav.put_gps(GpsFix(t_s=0.0, lat_deg=lat, lon_deg=lon, fix_quality=1))
        self.feed()
        while not self.tick.initialised:
            await asyncio.sleep(DT_S)
        items = tuple(waypoint(i, *o.to_geodetic(n, e)) for i, (n, e) in enumerate([(0, 0), (300, 0), (300, 300)]))
        for ev in (UploadMission(items), Arm(), StartMission()):
            assert self.nav.apply(ev).accepted, ev
        assert self.tick.state == MissionState.RUNNING


def outputs(emu: AutopilotEmulator, cfg: Config) -> tuple[int, int, int]:
    a = cfg.links.autopilot
    out = emu.pwm_outputs()
    return out[a.thruster.channel - 1], out[a.rudder.channel - 1], out[a.stern_plane.channel - 1]


async def outputs_become(emu: AutopilotEmulator, cfg: Config, want: tuple[int, int, int]) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + WAIT_S
    while outputs(emu, cfg) != want:
        assert loop.time() < end, f"outputs {outputs(emu, cfg)}, want {want}"
        await asyncio.sleep(0.02)


def test_ahrs_silence_aborts_once_puts_out_the_abort_command_and_its_return_is_said(cfg: Config) -> None:
    """GIVEN an armed vehicle on a mission, driving the emulator's outputs
    WHEN the AHRS samples stop for longer than mission.ahrs_timeout_s (0.3 s)
    THEN ABORT, once, said at CRITICAL with the silence and the key; the autopilot's outputs go to thruster
    off and stern plane at the abort angle (no samples to run the tick on);
    WHEN the samples come back THEN it is said, and the vehicle stays in ABORT."""
    c = short(cfg)
    port = free_udp_port()

    async def scenario() -> None:
        emu = AutopilotEmulator(c.links.autopilot, f"udpin:127.0.0.1:{port}")
        await emu.start()
        v = Vehicle(c, port)
        try:
            await v.start()
            await v.fly()
            await asyncio.sleep(0.5)
            assert emu.armed and v.nav.stats.ahrs_failsafes == 0
            assert outputs(emu, c)[0] > c.links.autopilot.thruster.pwm_trim  # the mission drives ahead

            v.halt()
            lost = await v.said_that(lambda n: n.text.startswith("AHRS failsafe"))
            assert lost.severity == Severity.CRITICAL and "mission.ahrs_timeout_s" in lost.text
            assert v.tick.state == MissionState.ABORT and v.nav.failsafe.startswith("ahrs")
            abort = v.nav.abort_command()
            assert abort.thruster_rpm == 0.0 and abort.stern_plane_rad == c.mission.abort_stern_plane_rad
            pw = actuator_pwms(abort, c.links.autopilot)
            a = c.links.autopilot
            await outputs_become(emu, c, (pw[a.thruster.channel], pw[a.rudder.channel], pw[a.stern_plane.channel]))
            await asyncio.sleep(3 * 0.3)  # still silent: no second failsafe
            assert v.nav.stats.ahrs_failsafes == 1

            v.feed()
            back = await v.said_that(lambda n: n.text.startswith("AHRS samples again"))
            assert back.severity == Severity.WARNING and "ABORT" in back.text
            await asyncio.sleep(0.2)
            assert v.tick.state == MissionState.ABORT and v.nav.stats.ahrs_failsafes == 1
        finally:
            await v.stop()
            await emu.stop()

    asyncio.run(asyncio.wait_for(scenario(), 40.0))


def test_autopilot_heartbeat_loss_aborts_and_its_return_leaves_the_vehicle_safe(cfg: Config) -> None:
    """GIVEN an armed vehicle on a mission WHEN the autopilot stops (its heartbeats end) for longer than
    links.autopilot.link_timeout_s THEN ABORT, said at CRITICAL, the failsafe counted once, the samples still
    stepped (navigation goes on); WHEN an autopilot answers on the same port again THEN "regained" is said
    and the vehicle stays in ABORT."""
    c = short(cfg)
    port = free_udp_port()

    async def scenario() -> None:
        emu = AutopilotEmulator(c.links.autopilot, f"udpin:127.0.0.1:{port}")
        await emu.start()
        v = Vehicle(c, port)
        emu2: AutopilotEmulator | None = None
        try:
            await v.start()
            await v.fly()
            await asyncio.sleep(0.3)
            await emu.stop()
            lost = await v.said_that(lambda n: n.text.startswith("autopilot link lost"))
            assert lost.severity == Severity.CRITICAL
            assert v.tick.state == MissionState.ABORT and v.nav.stats.autopilot_failsafes == 1
            st = v.nav.status()
            assert not st.autopilot.healthy and st.ahrs.healthy  # the AHRS and the tick go on
            n0 = v.nav.stats.samples
            await asyncio.sleep(0.3)
            assert v.nav.stats.samples > n0

            emu2 = AutopilotEmulator(c.links.autopilot, f"udpin:127.0.0.1:{port}")
            await emu2.start()
            back = await v.said_that(lambda n: n.text.startswith("autopilot link regained"))
            assert back.severity == Severity.WARNING and "ABORT" in back.text
            assert v.tick.state == MissionState.ABORT and v.nav.stats.autopilot_failsafes == 1
            assert v.nav.status().autopilot.healthy
        finally:
            await v.stop()
            if emu2 is not None:
                await emu2.stop()

    asyncio.run(asyncio.wait_for(scenario(), 40.0))


def test_gps_health_follows_the_fixes_on_the_services_clock(cfg: Config) -> None:
    """GPS healthy while fixes come within nav.gps_timeout_s; unhealthy, with the reason, after; a fix
    without a position (quality 0) is present but not healthy."""
    now = [100.0]
    bus = Bus()
    tick = VehicleTick(replace(cfg, {"mission": {"current_id_enable": False}}), strategies=("mains",))
    nav = NavService(cfg, tick, bus, clock=lambda: now[0])
    assert not nav.status().gps_health.present
    lat, lon = tick.origin.to_geodetic(0.0, 0.0)
    nav.put_gps(GpsFix(t_s=0.0, lat_deg=lat, lon_deg=lon, fix_quality=1))
    h = nav.status().gps_health
    assert h.present and h.enabled and h.healthy
    now[0] += cfg.nav.gps_timeout_s + 0.1
    h = nav.status().gps_health
    assert h.present and not h.healthy and "no GPS fix" in h.detail
    nav.put_gps(GpsFix(t_s=5.0, lat_deg=math.nan, lon_deg=math.nan, fix_quality=0))
    assert not nav.status().gps_health.healthy


def test_the_autopilots_depth_reaches_the_tick_stamped_on_the_sample_it_came_after(cfg: Config) -> None:
    """GIVEN the service on the emulator, which sends SCALED_PRESSURE for 2.5 m at its telemetry rate
    WHEN samples flow THEN the readings reach the tick through the autopilot driver's ``subscribe_depth``,
    each stamped by the driver with the navigation time of the sample stepped before it arrived (the tick's
    clock, handed to the driver at construction), and the status says the depth and its health."""
    c = short(cfg)
    port = free_udp_port()

    async def scenario() -> None:
        emu = AutopilotEmulator(c.links.autopilot, f"udpin:127.0.0.1:{port}")
        emu.set_depth_m(2.5)
        await emu.start()
        v = Vehicle(c, port)
        records = v.bus.subscribe(Topic.RECORD, "test", maxsize=4096)
        try:
            await v.start()
            v.feed()
            await asyncio.sleep(1.0)
            v.halt()
        finally:
            await v.stop()
            await emu.stop()
        prev_t, got = math.nan, []
        while (rec := records.get_nowait()) is not None:
            got += [(d, prev_t) for d in rec.depth]
            prev_t = rec.imu.t_s
        assert len(got) >= 5, got
        assert all(d.t_s == before and abs(d.depth_m - 2.5) < 1e-4 for d, before in got), got
        st = v.nav.status()
        assert abs(st.depth_m - 2.5) < 1e-4 and st.depth.healthy

    asyncio.run(asyncio.wait_for(scenario(), 40.0))


def test_a_stalled_subscriber_loses_its_own_oldest_items_and_never_blocks_the_publisher() -> None:
    """GIVEN a subscriber that never reads (queue of 8) beside one that keeps up
    WHEN 10 000 items are published THEN publish returned every time; the stalled one holds the newest 8 and
    its 9 992 drops are counted against it alone; the other has them all, in order."""
    bus = Bus()
    stalled = bus.subscribe(Topic.RECORD, "viewer", maxsize=8)
    keeping_up = bus.subscribe(Topic.RECORD, "recorder", maxsize=16)
    merged = bus.subscribe_merged((Topic.RECORD, Topic.NOTICE), "log", maxsize=4)
    got: list[int] = []
    for i in range(10_000):
        bus.publish(Topic.RECORD, i)
        while (x := keeping_up.get_nowait()) is not None:
            got.append(x)
    bus.publish(Topic.NOTICE, "last")
    assert got == list(range(10_000))
    held = []
    while (x := stalled.get_nowait()) is not None:
        held.append(x)
    assert held == list(range(9_992, 10_000))
    drops = bus.drops()
    assert drops == {"viewer/record": 9_992, "log/record+notice": 9_997}
    tail = []
    while (x := merged.get_nowait()) is not None:
        tail.append(x)
    assert tail == [(Topic.RECORD, 9_997), (Topic.RECORD, 9_998), (Topic.RECORD, 9_999), (Topic.NOTICE, "last")]
    assert bus.published[Topic.RECORD] == 10_000
    stalled.close()
    assert bus.subscribers(Topic.RECORD) == 1



def test_the_benchs_step_timing_times_each_strategy_the_tick_steps_and_changes_no_estimate(cfg: Config) -> None:
    """GIVEN two services on one sample stream, one with the bench's step timing on (``time_steps``) WHEN
    samples and a fix go through both THEN the timed one counts a call of each strategy per sample (the tick
    steps a row strategy by ``step_row``, held as a bound method: the timing must reach it), and both give the
    same estimates, bit for bit (same build, same machine)."""
    c = replace(cfg, {"mission": {"current_id_enable": False}})
    services = []
    for timed in (False, True):
        tick = VehicleTick(c, strategies=("mains", "baseline"))
        nav = NavService(c, tick, Bus())
        if timed:
            nav.time_steps(StepTimes(warmup_samples=0))
        services.append(nav)
    lat, lon = services[0].tick.origin.to_geodetic(0.0, 0.0)
    n = 50
    for nav in services:
        nav.put_gps(GpsFix(t_s=0.0, lat_deg=lat, lon_deg=lon, fix_quality=1))
        for k in range(n):
            nav.step(imu(DT_S * (k + 1)))
    times = services[1].times
    assert times is not None
    assert times.calls.get("strategy: mains", 0) >= n - 1 and times.calls.get("strategy: baseline", 0) >= n - 1, \
        times.calls
    plain, timed_est = (nav.tick.last_nav for nav in services)
    assert set(plain) == set(timed_est) == {"mains", "baseline"}
    for name in plain:
        assert (plain[name].north_m, plain[name].east_m) == (timed_est[name].north_m, timed_est[name].east_m)
