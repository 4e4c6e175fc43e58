"""The app's 100 Hz path: devices in, the vehicle tick, the autopilot out (and the vehicle as the services see it).

Tasks (each supervised in the app's TaskGroup, ``app/root.py``):

- ``run_imu``: the MTi driver's samples into a queue (bounded; a full queue drops the oldest sample, counts
  it and says so: the tick fell seconds behind);
- ``run_gps``: the GPS driver's fixes into the tick's inbox (the driver places them on the navigation
  timeline with the tick's clock, ``VehicleTick.nav_clock``: the t_s of the last sample the tick processed);
- ``run_tick``: for each AHRS sample, the inbox (GPS fixes, and the depth readings of the autopilot driver's
  ``subscribe_depth``, stamped by it on the same clock) and the sample go through ``VehicleTick.step``; at
  the first sample of each command period (``drivers.autopilot.command_period_index``) the command goes to
  the autopilot at once (``Autopilot.send_command``); then the output is published on the bus
  (``Topic.RECORD``, and ``Topic.MISSION`` / ``Topic.NOTICE`` when it carries transitions, item reports or
  notices). The samples of a read the MTi driver's reader callback takes in loop iteration N are queued
  in N+1 (``run_imu``) and stepped by the tick, a task of its own, in N+2, so that what reached the app
  before a sample is in the inbox when that sample is stepped (the SITL's lockstep relies on it: it writes
  a step's fix and depth before its AHRS sample). A depth reading is stamped and queued in the autopilot
  link's reader callback: in time when read in N or N+1 (iteration N+1 runs its I/O callbacks before the
  tick's step of N+2). A GPS fix is in the inbox one turn after its epoch's read (``run_gps`` gives the
  argument): in time when the epoch was read in an earlier iteration than the sample, as the SITL's lockstep
  makes sure (``sim/sitl.py`` ``_gps_taken``), and with two turns to spare;
- ``run_watchdog``: failsafes on the wall clock (docs/architecture.md, 'Timelines'): AHRS silent for
  ``mission.ahrs_timeout_s`` -> ``Failsafe("ahrs")`` ABORT, and while silent the abort outputs are streamed
  to the autopilot on its wall-clock stream (there are no samples to pace it); the autopilot link lost ->
  ABORT (its override timeout neutralises the outputs on its side); GPS lost or back -> said, navigation
  carries on on the MA-INS. Device events of the MTi and GPS drivers are said as notices too;
- ``run_commands``: the short device commands an event starts (arming the autopilot, awaiting its answer),
  each a task of this one's TaskGroup.

``NavService`` is the ``VehicleView`` of the other services: ``status()``, ``apply(event)``.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from app.config import Config
from app.mission import MissionState
from app.mission_files import MissionPlan, write_mission
from app.nav.calibration_io import write_heading_calibration
from app.services.bus import Bus, Topic
from app.services.status import AppliedEvent, DeviceHealth, VehicleStatus
from app.services.step_times import StepTimes
from app.vehicle import (
    Arm,
    ClearMission,
    EventResult,
    Failsafe,
    FailsafeAction,
    Notice,
    Severity,
    StartMission,
    TickOutput,
    UploadMission,
    VehicleEvent,
    VehicleTick,
)
from drivers.autopilot import AutopilotError, command_period_index
from drivers.subscription import Subscription
from drivers.vocab.messages import ActuatorCommand, DepthSample, GpsFix, ImuSample, MissionItem

log = logging.getLogger(__name__)

IMU_QUEUE_SAMPLES = 2000  # 20 s at 100 Hz: the tick would have to stall that long before a sample is lost
IMU_ARRIVALS_KEPT = 360_000  # an hour at 100 Hz of arrival times, for the period jitter in the run's summary
WATCHDOG_PERIOD_S = 0.1
# a step longer than this is counted (NavStats.ticks_long): the longest a step may take at any moment of a
# mission, two samples at 100 Hz (the soak's table shows the count and the longest step)
TICK_LONG_S = 0.020
# a step's CPU time is read at its end only when its wall time passes this (reading the thread's clock costs
# 1.8 us here, once per step at the start): a step that used more CPU than this took at least as long in wall
# time, so NavStats.tick_cpu_max_s is exact whenever it is above this, and "below it" otherwise
TICK_CPU_READ_S = 0.005


class TickRecord(NamedTuple):
    """One AHRS sample's step as the recorder logs it: what went in, in the order it went in, and what came out
    (immutable; a named tuple, one per sample, in a third of a frozen dataclass's time)."""

    imu: ImuSample
    gps: tuple[GpsFix, ...]
    depth: tuple[DepthSample, ...]
    out: TickOutput


@dataclass
class NavStats:
    samples: int = 0
    imu_dropped: int = 0  # the tick's queue overflowed
    commands_sent: int = 0
    tick_max_s: float = 0.0  # longest step (wall), for people chasing latency
    # the longest step's sample time, the mission's state then, and how much of it the command's send took: on a
    # busy machine the send wakes the receiver (the SITL in lockstep) and the kernel may run it, and others,
    # before this process gets a core back, so a long step whose time is its send is a wait, not work
    tick_max_at_s: float = math.nan
    tick_max_state: str = ""
    tick_max_send_s: float = 0.0
    send_max_s: float = 0.0  # longest send of a command (wall)
    ticks_long: int = 0  # steps longer than TICK_LONG_S (wall)
    # the CPU time (this thread's) of the longest step, and the most any step used (exact above TICK_CPU_READ_S,
    # 0 when none went past it): a long step with little CPU waited for a core, one with much did work
    tick_max_cpu_s: float = 0.0
    tick_cpu_max_s: float = 0.0
    ahrs_failsafes: int = 0
    autopilot_failsafes: int = 0


class NavService:
    """The tick's owner (module docstring). ``autopilot`` None: a bench run without one (commands dropped)."""

    def __init__(self, cfg: Config, tick: VehicleTick, bus: Bus, *, autopilot: Any = None,
                 time_scale: float = 1.0, clock: Callable[[], float] = time.monotonic,
                 arm_and_start: bool = False) -> None:
        self.cfg = cfg
        self.tick = tick
        self.bus = bus
        self.autopilot = autopilot
        self.clock = clock
        self.time_scale = time_scale
        self.arm_and_start = arm_and_start
        # where the last accepted mission persists (app/root.py: beside the parameter file), so that an app
        # restarted after a crash comes up with it, disarmed; None: not kept
        self.mission_store: Path | None = None
        self.heading_store: Path | None = None  # where a deviation curve learnt in a circle is kept (App)
        self.stats = NavStats()
        # the samples between the reader and the tick: a drop-oldest queue (an offer is an append, the tick's
        # wait one future; an asyncio.Queue's put and get cost a dozen method calls a sample)
        self._imu_q: Subscription[ImuSample] = Subscription(None, IMU_QUEUE_SAMPLES, lambda _s: None,
                                                            self._imu_dropped)
        self.imu_arrivals = ArrivalRing(IMU_ARRIVALS_KEPT)  # monotonic, as the driver gave them
        self._gps_in: list[GpsFix] = []
        # the autopilot driver's depth readings, decoded and stamped as its link parses them (before any task
        # wakes), so in the SITL's lockstep a depth sent with a sample lands on that sample in every run
        self._depth_sub: Any = autopilot.subscribe_depth(maxsize=256) if autopilot is not None else None
        self._last_period = -(2**62)
        self.last_imu_wall_s = math.nan
        self.last_gps: GpsFix | None = None
        self.last_gps_wall_s = math.nan
        self.last_depth_wall_s = math.nan
        self.gps_connected = False
        self.mti_connected = False
        self._ahrs_failsafe = False
        self.failsafe = ""
        self._started = False
        self._commands: list[Any] = []  # coroutines waiting for run_commands' TaskGroup
        self._command_group: asyncio.TaskGroup | None = None
        self.command_rate_hz = cfg.links.autopilot.command_rate_hz
        self.sample_dt_s = 1.0 / cfg.sensors.ahrs.rate_hz
        self.times: StepTimes | None = None  # the step's parts timed (``time_steps``), for the bench
        self._timed_estimators: object = None

    def time_steps(self, times: StepTimes) -> None:
        """Time the parts of each step from now on (``app.services.step_times``): the tick, the pilot's and
        each strategy's step inside it, the command out, the bus."""
        self.times = times
        pilot = self.tick.pilot
        if pilot is not None:
            times.wrap(pilot, "step", "pilot")
            times.wrap(pilot.mission, "step", "pilot: mission")
            times.wrap(pilot.autopilot, "step_values", "pilot: autopilot")

    def _time_strategies(self, times: StepTimes) -> None:
        """Each strategy's step timed (the tick builds them at the first fix, and again after a circle)."""
        ests = self.tick.estimators
        if ests is not self._timed_estimators:
            self._timed_estimators = ests
            for name, est in ests.items():
                times.wrap(est, "step", f"strategy: {name}")
                if hasattr(est, "step_row"):  # the tick steps a row strategy by step_row, not step
                    times.wrap(est, "step_row", f"strategy: {name}")
            self.tick.refresh_steps()  # the tick holds the bound methods: it takes the wrapped ones

    # -- VehicleView ------------------------------------------------------------------------------
    @property
    def mission_items(self) -> tuple[MissionItem, ...]:
        return self.tick.mission_items

    def apply(self, event: VehicleEvent) -> EventResult:
        was_armed = self.tick.armed
        res = self.tick.apply(event)
        if isinstance(event, Failsafe) and event.action != FailsafeAction.CONTINUE and self.tick.armed:
            self.failsafe = f"{event.kind}: {event.reason}"  # CRITICAL to the ground stations until it clears
        t = self.tick.t_s if math.isfinite(self.tick.t_s) else 0.0
        self.bus.publish(Topic.EVENT, AppliedEvent(t, event, res))
        self._publish_pending()
        if res.accepted and isinstance(event, UploadMission | ClearMission) and self.mission_store is not None:
            self._store_mission(event)
        if res.accepted and self.autopilot is not None and self.tick.armed != was_armed:
            # the first command now (before the next actuator command), its answer awaited in the background
            self.autopilot.send_arm(self.tick.armed)
            self._background(self._arm_autopilot(self.tick.armed))
        return res

    def _store_mission(self, event: UploadMission | ClearMission) -> None:
        """Keep the mission just accepted (or its clearing) on disk: written whole to a temporary file and
        renamed over the old one, so a kill or a power loss mid-write leaves the previous mission, never half
        of one. A store that cannot be written is said, not fatal: the mission itself is accepted."""
        path = self.mission_store
        assert path is not None
        try:
            if isinstance(event, ClearMission):
                path.unlink(missing_ok=True)
                return
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.tmp")
            write_mission(tmp, MissionPlan(items=tuple(event.items)))
            os.replace(tmp, path)
        except OSError as e:
            self.say(Severity.WARNING, f"the mission could not be kept in {path} ({e}): a restart would come up "
                     "without it")

    async def _store_heading(self, curve: Any) -> None:
        """Keep the deviation curve just learnt for the next runs, whole and renamed into place, in a worker
        thread (file I/O stays out of the loop's thread); a store that cannot be written is said (this run goes
        on with the curve)."""
        path = self.heading_store
        assert path is not None

        def write() -> None:
            path.parent.mkdir(parents=True, exist_ok=True)
            write_heading_calibration(path, curve)

        try:
            await asyncio.to_thread(write)
        except OSError as e:
            self.say(Severity.WARNING, f"the heading calibration could not be kept in {path} ({e})")
            return
        self.say(Severity.INFO, f"heading calibration kept in {path} for the next runs")

    def _background(self, coro: Any) -> None:
        """A short job outside the 100 Hz path (a command to a device, arming the autopilot; a calibration
        kept), as a task of ``run_commands``' TaskGroup (held until that runs)."""
        group = self._command_group
        if group is None:
            self._commands.append(coro)
        else:
            group.create_task(self._logged(coro))

    @staticmethod
    async def _logged(coro: Any) -> None:
        # its failure is handled inside it; anything else is logged (never lost) and the others go on
        try:
            await coro
        except Exception as e:
            log.error("nav: background command failed: %r", e)

    async def run_commands(self) -> None:
        """The device commands ``apply`` starts, each a task of this TaskGroup, until cancelled (which ends
        them too)."""
        try:
            async with asyncio.TaskGroup() as tg:
                self._command_group = tg
                while self._commands:
                    tg.create_task(self._logged(self._commands.pop(0)))
                await asyncio.Event().wait()
        finally:
            self._command_group = None

    async def _arm_autopilot(self, arm: bool) -> None:
        """The autopilot follows the vehicle's arming (its outputs sit at trim while disarmed). If it refuses
        to arm, the vehicle aborts and says why: a mission must not run on outputs that cannot move."""
        ap = self.autopilot
        if ap is None:
            return
        try:
            await (ap.arm(sent=True) if arm else ap.disarm(sent=True))
        except AutopilotError as e:
            if arm and self.tick.armed:
                self.tick.apply(Failsafe("autopilot", f"the autopilot did not arm: {e}", FailsafeAction.ABORT))
                self.say(Severity.CRITICAL, f"autopilot did not arm ({e}): ABORT")
            else:
                self.say(Severity.WARNING, f"autopilot did not {'arm' if arm else 'disarm'}: {e}")
            return
        self.say(Severity.INFO, f"autopilot {'armed' if arm else 'disarmed'}")

    def _publish_pending(self) -> None:
        """Notices and transitions an event produced between samples reach the bus at once."""
        for n in self.tick.take_notices():
            self.bus.publish(Topic.NOTICE, n)

    def say(self, severity: Severity, text: str) -> None:
        t = self.tick.t_s if math.isfinite(self.tick.t_s) else 0.0
        self.bus.publish(Topic.NOTICE, Notice(t, severity, text))
        log.log(logging.WARNING if severity <= Severity.WARNING else logging.INFO, "%s", text)

    def status(self) -> VehicleStatus:
        tick = self.tick
        now = self.clock()
        est = tick.estimate
        m = tick.last_mission
        stale = self.cfg.mission.ahrs_timeout_s / self.time_scale
        imu_age = now - self.last_imu_wall_s
        gps_age = now - self.last_gps_wall_s
        depth_age = now - self.last_depth_wall_s
        ahrs = DeviceHealth(present=self.mti_connected or math.isfinite(self.last_imu_wall_s), enabled=True,
                            healthy=imu_age < min(1.0, stale), detail="" if imu_age < 1.0 else "no AHRS sample")
        gps_timeout = self.cfg.nav.gps_timeout_s / self.time_scale
        gps_h = DeviceHealth(present=self.gps_connected or self.last_gps is not None, enabled=self.cfg.nav.use_gps,
                             healthy=gps_age < gps_timeout and self.last_gps is not None and self.last_gps.valid,
                             detail="" if gps_age < gps_timeout else "no GPS fix (submerged or lost)")
        ap = self.autopilot
        ap_up = bool(ap is not None and ap.link_up)
        depth_h = DeviceHealth(present=ap is not None, enabled=ap is not None,
                               healthy=depth_age < 2.0 and math.isfinite(tick.depth_m))
        ap_h = DeviceHealth(present=ap is not None, enabled=ap is not None, healthy=ap_up,
                            detail="" if ap_up else "no autopilot heartbeat")
        o = tick.origin
        if tick.home is not None:
            hlat, hlon = o.to_geodetic(*tick.home)
        elif tick.init is not None:
            hlat, hlon = o.to_geodetic(tick.init.north_m, tick.init.east_m)
        else:
            hlat, hlon = o.lat_deg, o.lon_deg
        var = math.nan
        if est is not None and est.covariance is not None:
            var = float(est.covariance[-1, -1])
        return VehicleStatus(
            t_s=tick.t_s, state=tick.state, armed=tick.armed, current_seq=m.current_seq if m is not None else -1,
            mission_count=len(tick.mission_items), estimate=est, imu=tick.last_imu, gps=self.last_gps,
            depth_m=tick.depth_m, command=tick.last_command,
            battery_v=float(ap.battery_v) if ap is not None else math.nan, ahrs=ahrs, gps_health=gps_h,
            depth=depth_h, autopilot=ap_h, origin=o, home_lat_deg=hlat, home_lon_deg=hlon,
            failsafe=self.failsafe, current_speed_var_m2ps2=var)

    # -- tasks ------------------------------------------------------------------------------------
    async def run_imu(self, mti: Any) -> None:
        """The MTi driver's samples into the tick's queue, in order (and when each arrived, for the period's
        jitter: a read's samples arrived together). They are taken in the driver's reader callback
        (``MtiDevice.run``): no task switch per read. They go into the queue one loop turn after the read
        (a ``call_soon``, a microsecond), so the tick steps a read of iteration N in N+2: a depth datagram
        the autopilot link's callback reads in N+1 is still stamped and queued before the tick drains the
        depth (the module docstring). Without that turn (the samples queued in the callback, the tick in N+1)
        a datagram the kernel delivered just after the AHRS bytes went with the next period: the lockstep SITL
        sends a step's depth before its AHRS sample, but loopback UDP and a pty deliver through different
        kernel threads, and on a loaded machine the depth was seen last (test_sitl_determinism: 4 of 4 runs
        wrote different nav.csv, a depth stamped 26.94 instead of 26.89)."""
        offer = self._imu_q.offer
        append = self.imu_arrivals.append
        mono = time.monotonic
        call_soon = asyncio.get_running_loop().call_soon

        def queue(samples: list[ImuSample]) -> None:
            for s in samples:
                offer(s)  # a full queue drops its oldest sample (_imu_dropped)

        def on_batch(samples: list[ImuSample]) -> None:
            t = mono()
            for _ in samples:
                append(t)
            call_soon(queue, samples)

        await mti.run(on_batch)

    def _imu_dropped(self) -> None:
        self.stats.imu_dropped += 1
        if self.stats.imu_dropped == 1 or self.stats.imu_dropped % 1000 == 0:
            self.say(Severity.ERROR, f"navigation fell behind: {self.stats.imu_dropped} AHRS samples dropped")

    def put_imu(self, s: ImuSample) -> None:
        """A sample from elsewhere (a bench, a test) into the tick's queue."""
        self._imu_q.offer(s)

    async def run_gps(self, gps: Any) -> None:
        """The GPS driver's fixes into the tick's inbox, in this task: nothing suspends between the driver's
        read of an epoch and the fix's append here.

        The order against the AHRS samples, from asyncio's loop order: an iteration of the loop runs the
        callbacks already in its ready queue, then the I/O callbacks of the select it made at its start; what
        they schedule (a future's done callbacks, so a woken task's step) runs in the next iteration, ahead of
        that iteration's I/O callbacks. Say the GPS transport's reader callback (serial_asyncio_fast) reads
        an epoch's last byte in iteration N; it feeds the StreamReader, whose waiter wakes this task:

        - this task steps in iteration N+1, before any I/O callback of N+1, and in that one step the driver's
          ``reader.read`` returns, its ``asyncio.timeout`` exits, the epoch is decoded and placed (on the
          tick's clock), the generator yields and the fix is appended below: none of these suspends;
        - AHRS bytes written after that read (the SITL writes them only then: ``sim/sitl.py``
          ``_gps_taken``) are seen by the select of N+1 at the earliest, so the MTi reader callback takes
          them in N+1 or later, after this task's step; ``run_imu`` queues them a turn later and the tick
          steps them in N+3 or later, with the fix in its inbox.

        Two hops to spare: a fix two loop turns later still comes first (in N+3, ahead of the tick's step
        that N+2 scheduled), three turns later it does not; ``tests/system/test_nav_input_order.py`` writes the
        sample from inside the GPS read callback and holds both. An epoch and a sample read in the same
        select are in time too (the fix in N+1, the tick in N+2); an epoch read after the sample is not, and
        the SITL never writes them so."""
        async for fix in gps.fixes():
            self._gps_in.append(fix)
            self.last_gps = fix
            self.last_gps_wall_s = self.clock()

    def put_gps(self, fix: GpsFix) -> None:
        self._gps_in.append(fix)
        self.last_gps = fix
        self.last_gps_wall_s = self.clock()

    async def run_tick(self) -> None:
        get = self._imu_q.get
        while True:
            self.step(await get())

    def step(self, imu: ImuSample) -> TickOutput:
        """One sample through the tick and out (module docstring); the step ``run_tick`` runs."""
        t0 = time.perf_counter()
        c0 = time.thread_time()
        times = self.times
        if times is not None:
            ns = time.perf_counter_ns
            self._time_strategies(times)
        gps = tuple(self._gps_in) if self._gps_in else ()
        self._gps_in.clear()
        depth = self._drain_depth()
        tick = self.tick
        if times is not None:
            t1 = ns()
            out = tick.step(imu, gps, depth)
            t2 = ns()
            times.add("tick", t2 - t1)
        else:
            out = tick.step(imu, gps, depth)
        if out.heading_cal is not None and self.heading_store is not None:
            self._background(self._store_heading(out.heading_cal))  # a file written: not in the 100 Hz step
        period = command_period_index(imu.t_s, self.command_rate_hz, self.sample_dt_s)
        send_s = 0.0
        if period != self._last_period:
            self._last_period = period
            if self.autopilot is not None:
                s0 = time.perf_counter()
                if times is not None:
                    t1 = ns()
                    self.autopilot.send_command(out.command)
                    times.add("command out", ns() - t1)
                else:
                    self.autopilot.send_command(out.command)
                send_s = time.perf_counter() - s0
                if send_s > self.stats.send_max_s:
                    self.stats.send_max_s = send_s
                self.stats.commands_sent += 1
        self.stats.samples += 1
        self.last_imu_wall_s = self.clock()
        if self._ahrs_failsafe:
            self._ahrs_failsafe = False
            self.say(Severity.WARNING, "AHRS samples again: the vehicle stays in "
                     f"{tick.state.name} until commanded")
        if times is not None:
            t1 = ns()
        bus = self.bus
        bus.publish(Topic.RECORD, TickRecord(imu, gps, depth, out))
        m = out.mission
        if out.notices or out.current_id is not None or (m is not None and (m.transitions or m.reports)):
            bus.publish(Topic.MISSION, out)
            for n in out.notices:
                bus.publish(Topic.NOTICE, n)
            if m is not None:
                for tr in m.transitions:
                    log.info("mission: %s", tr)
                    if tr.to_state != MissionState.ABORT:
                        self.failsafe = ""
        if times is not None:
            times.add("bus", ns() - t1)
            times.sample()
        if self.arm_and_start and not self._started and tick.initialised:
            # after this sample's record: the events act from the next sample, and the log says so
            self._started = True
            for ev in (Arm(source="--arm-and-start"), StartMission(source="--arm-and-start")):
                r = self.apply(ev)
                if not r.accepted:
                    self.say(Severity.ERROR, f"--arm-and-start: {r.text}")
        dt = time.perf_counter() - t0
        if dt > TICK_CPU_READ_S:
            st = self.stats
            cpu = time.thread_time() - c0
            st.tick_cpu_max_s = max(st.tick_cpu_max_s, cpu)
            if dt > TICK_LONG_S:
                st.ticks_long += 1
        else:
            cpu = math.nan  # not read: at most dt
        if dt > self.stats.tick_max_s:
            st = self.stats
            st.tick_max_s, st.tick_max_at_s, st.tick_max_send_s = dt, imu.t_s, send_s
            st.tick_max_state = tick.state.name
            st.tick_max_cpu_s = cpu
        return out

    def _drain_depth(self) -> tuple[DepthSample, ...]:
        sub = self._depth_sub
        if sub is None:
            return ()
        out = []
        while (d := sub.get_nowait()) is not None:
            if math.isfinite(d.t_s):  # a reading before the first AHRS sample has no place on the timeline
                out.append(d)
        if out:
            self.last_depth_wall_s = self.clock()
        return tuple(out)

    async def run_watchdog(self) -> None:
        """Wall-clock failsafes (module docstring)."""
        ahrs_timeout = self.cfg.mission.ahrs_timeout_s / self.time_scale
        started = self.clock()
        deferred = False
        while True:
            due = self.clock() + WATCHDOG_PERIOD_S
            await asyncio.sleep(WATCHDOG_PERIOD_S)
            now = self.clock()
            # woken more than a period late: this process stalled, not (or not only) the MTi; its samples may
            # wait unread in the port, so the verdict waits one period for the reader, once
            if now - due > WATCHDOG_PERIOD_S and not deferred:
                deferred = True
                continue
            deferred = False
            last = self.last_imu_wall_s if math.isfinite(self.last_imu_wall_s) else started
            silent = now - last
            if silent > ahrs_timeout and not self._ahrs_failsafe and math.isfinite(self.last_imu_wall_s):
                self._ahrs_failsafe = True
                self.stats.ahrs_failsafes += 1
                why = f"no AHRS sample for {silent:.1f} s (mission.ahrs_timeout_s = {ahrs_timeout:g} s)"
                self.apply(Failsafe("ahrs", why, FailsafeAction.ABORT))
                self.say(Severity.CRITICAL, f"AHRS failsafe: {why}: ABORT, thruster off, planes to rise")
                if self.autopilot is not None:
                    self.autopilot.set_command(self.abort_command())

    def abort_command(self) -> ActuatorCommand:
        """What ABORT puts out with no samples to run the autopilot on: thruster off, rudder centred, the
        stern plane at the abort angle (rise)."""
        t = self.tick.t_s if math.isfinite(self.tick.t_s) else 0.0
        return ActuatorCommand(t_s=t, thruster_rpm=0.0, rudder_rad=0.0,
                               stern_plane_rad=self.tick.cfg.mission.abort_stern_plane_rad, thruster_on=False)

    async def run_autopilot_events(self) -> None:
        """The autopilot link's events: lost -> ABORT (said); regained -> said, the vehicle stays safe."""
        ap = self.autopilot
        if ap is None:
            return
        with ap.subscribe_events() as sub:
            async for ev in sub:
                self.bus.publish(Topic.LINK, ev)
                if ev.kind == "lost":
                    self.stats.autopilot_failsafes += 1
                    why = f"no autopilot heartbeat for {ev.silence_s:.1f} s"
                    self.apply(Failsafe("autopilot", why, FailsafeAction.ABORT))
                    self.say(Severity.CRITICAL, f"autopilot link lost: {why}: ABORT (the autopilot's override "
                             "timeout neutralises the outputs)")
                elif ev.kind == "regained":
                    self.say(Severity.WARNING, f"autopilot link regained after {ev.silence_s:.1f} s; the vehicle "
                             f"stays in {self.tick.state.name} until commanded")
                else:
                    self.say(Severity.INFO, "autopilot link up")
                if ev.kind in ("up", "regained") and ap.armed and not self.tick.armed:
                    # an autopilot armed by someone else: this app restarted after a crash (the autopilot kept the
                    # last life's arming), or a ground station armed it directly. Disarmed, its outputs go to trim:
                    # the vehicle never drives its thruster unasked
                    self.say(Severity.WARNING, "the autopilot is armed but the vehicle is not (a restart?): "
                             "disarming it")
                    ap.send_arm(False)
                    self._background(self._arm_autopilot(False))

    def on_mti_event(self, ev: Any) -> None:
        """The MTi driver's events (``drivers.mti``): one "lost" and one "regained" per outage, each said once.
        The AHRS failsafe is the watchdog's (``run_watchdog``), on its own timeout; this only reports."""
        self.mti_connected = self._on_device_event(ev, self.mti_connected, {
            "up": (Severity.INFO, "AHRS up: {}"), "lost": (Severity.WARNING, "AHRS lost ({})"),
            "regained": (Severity.WARNING, "AHRS regained: {}")}, "AHRS")

    def on_gps_event(self, ev: Any) -> None:
        """The GPS driver's events (``drivers.gps``): one "lost" and one "regained" per outage, each said once;
        navigation carries on on the MA-INS meanwhile (it takes what fixes come, this only reports)."""
        self.gps_connected = self._on_device_event(ev, self.gps_connected, {
            "up": (Severity.INFO, "GPS up: {}"),
            "lost": (Severity.WARNING, "GPS lost ({}): navigation goes on on the MA-INS"),
            "regained": (Severity.INFO, "GPS regained: {}")}, None)

    def _on_device_event(self, ev: Any, connected: bool, texts: dict[str, tuple[Severity, str]],
                         other: str | None) -> bool:
        """One device event on the bus and said (``texts``: kind -> severity and wording of its detail; another
        kind is said as ``other`` + kind at WARNING, or not at all without ``other``); returns whether the
        device's data flows now."""
        kind = str(ev.kind)
        self.bus.publish(Topic.LINK, ev)
        if kind in texts:
            severity, text = texts[kind]
            self.say(severity, text.format(ev.detail))
        elif other is not None:
            self.say(Severity.WARNING, f"{other} {kind}" + (f": {ev.detail}" if ev.detail else ""))
        if kind in ("up", "regained"):
            return True
        return False if kind == "lost" else connected


class ArrivalRing:
    """The last ``size`` arrival times, oldest first from ``ordered()``. Its memory is taken, and written, once at
    the start: a deque of Python floats grew by 32 bytes a sample until full (11 MiB over the first hour at
    100 Hz), which a soak's RSS slope reads as a leak; here it is 8 bytes a sample, resident from the start."""

    def __init__(self, size: int) -> None:
        if size < 1:
            raise ValueError(f"ArrivalRing size {size}: must be >= 1")
        self._a = np.full(size, np.nan)  # full, not zeros: the pages are written now, not as the ring fills
        self._next = 0
        self._n = 0

    def append(self, t: float) -> None:
        self._a[self._next] = t
        self._next = (self._next + 1) % self._a.size
        self._n = min(self._n + 1, self._a.size)

    def __len__(self) -> int:
        return self._n

    def ordered(self) -> Any:
        """The times kept, oldest first (a numpy array)."""
        if self._n < self._a.size:
            return self._a[:self._n].copy()
        return np.concatenate((self._a[self._next:], self._a[:self._next]))


def period_stats_ms(arrivals: ArrivalRing | deque[float] | list[float]) -> dict[str, float | int] | None:
    """The AHRS period as the app received it (differences of successive arrivals): p50, p1, p99, max, ms."""
    if len(arrivals) < 3:
        return None
    times = arrivals.ordered() if isinstance(arrivals, ArrivalRing) else np.asarray(arrivals, dtype=float)
    d = np.diff(times) * 1e3
    return {"n": int(d.size), "p1": round(float(np.percentile(d, 1)), 3), "p50": round(float(np.percentile(d, 50)), 3),
            "p99": round(float(np.percentile(d, 99)), 3), "max": round(float(d.max()), 3)}
