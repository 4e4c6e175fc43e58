"""The composition root of the companion app (``hrc-auv run``; its command line is ``app/main.py``): ``App.run``
builds the drivers and services of one vehicle from the config, starts them in one ``asyncio.TaskGroup`` and
serves until SIGINT or SIGTERM.

What runs (docs/architecture.md, 'The services'):

    MTi (Xbus, serial)  --ImuSample-->  nav: the vehicle tick  --command-->  autopilot (MAVLink)
    GPS (NMEA, serial)  --GpsFix----->    (mission, guidance,   <--depth---
                                           autopilot, MA-INS...)
                                              |  bus
                            ground stations (MAVLink, QGC/MAVProxy/MAVSDK) <-> gcs     recorder -> run.tlog

One path per datum:

- the navigation clock is the tick's (``VehicleTick.nav_clock``, the t_s of the last sample stepped; in the
  SITL's lockstep the simulated time), handed here at construction to the GPS and autopilot drivers and the
  recorder, which stamp with it what arrives; nothing sets it afterwards;
- AHRS samples: the MTi driver -> ``NavService.run_imu`` (a queue) -> ``run_tick`` -> the tick;
- GPS fixes: the GPS driver, stamped -> ``NavService.run_gps`` -> the tick's inbox;
- depth: the autopilot driver decodes SCALED_PRESSURE as its link parses it, stamped, into its
  ``subscribe_depth`` -> drained by the nav service into the sample it arrived before;
- the tick's outputs go on the bus (``app/services/bus.py``): the recorder, the live view, the feed to the
  autopilot's EKF and the ground-station face read them there; the face polls ``NavService.status()`` for
  the vehicle as it is now, and keeps what it must remember (items reached) from what is pushed.

Supervision: every task is in the one TaskGroup (the drivers' and services' own tasks in TaskGroups of their
own under it). A device reader that fails unexpectedly (the drivers already reconnect on their own: this is
for bugs and surprises) is reported (log and a STATUSTEXT) and restarted after ``RESTART_DELAY_S``, at most
``MAX_RESTARTS`` times in ``RESTART_WINDOW_S``; the tick, the recorder and a reader that keeps failing bring
the app down cleanly (exit status 1) instead.

Shutdown (SIGINT, SIGTERM, or a fatal failure): thruster off and fins neutral sent to the autopilot, the
overrides released (so the autopilot's own RC takes over at once), the tlog flushed and closed, exit 0
within about a second; ``summary.json`` in the run folder then holds the run's counters.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import gc
import json
import logging
import math
import signal
import time
from collections.abc import Awaitable, Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from app.config import Config, replace
from app.kernel_watch import KernelWatch
from app.mission import MissionError
from app.mission_files import read_mission
from app.nav.calibration_data import load_filter_noise
from app.nav.calibration_io import read_heading_calibration
from app.nav.heading_cal import HeadingCalError, format_heading_cal
from app.services.bus import Bus
from app.services.gcs import GcsService
from app.services.nav import NavService, period_stats_ms
from app.services.nav_feed import NavFeedService
from app.services.recorder import Recorder
from app.services.step_times import StepTimes, step_times_from_env
from app.services.viz import VizService
from app.startup import HEADING_CAL_NAME, MISSION_STORE_NAME, AppError
from app.vehicle import Severity, UploadMission, VehicleTick
from drivers.autopilot import Autopilot
from drivers.gps import GpsDevice
from drivers.mavlink_link import LinkError, MavlinkLink
from drivers.mavlink_signing import MavlinkSigning, SigningKeyError
from drivers.mti import MtiDevice
from drivers.tlog import warm_up as warm_up_tlog
from drivers.vocab.messages import ActuatorCommand

log = logging.getLogger("app")

RESTART_DELAY_S = 1.0
MAX_RESTARTS = 5
RESTART_WINDOW_S = 60.0
SHUTDOWN_DRAIN_S = 0.3  # time given to the links to get the last commands out


class _ShutdownRequestError(Exception):
    """Raised in the TaskGroup to end it on a signal."""


@dataclass
class _Parts:
    """What ``App.run`` built: the TaskGroup's tasks come from it, the shutdown and the summary read it."""

    bus: Bus
    tick: VehicleTick
    autopilot: Autopilot
    nav: NavService
    mti: MtiDevice
    gps: GpsDevice
    recorder: Recorder
    viz: VizService | None
    gcs_links: list[MavlinkLink]
    gcs: GcsService
    nav_feed: NavFeedService | None


def single_threaded_blas() -> None:
    """OpenBLAS (numpy's and scipy's copies) on one thread in this process. The tick's matrices are too small for
    it to thread; the fits' least squares are not, and its threads spin-wait on the cores the tick needs: with them,
    a 100 Hz loop beside the circle's fits on this 2-core machine saw 28 ms ticks (p99 7.9 ms), and the fits took
    1-3 s of wall time; on one thread the loop's ticks stayed at 0.3 ms and the fits took 0.1 s, the same numbers to
    the bit. The libraries are found among this process's mappings (Linux), as threadpoolctl does; none found, or
    another BLAS: nothing done."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return
    paths = {line.split(None, 5)[-1] for line in maps.splitlines() if "openblas" in line and "/" in line}
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
                     "openblas_set_num_threads64_", "openblas_set_num_threads"):
            fn = getattr(lib, name, None)
            if fn is not None:
                fn(1)
                break


class App:
    """One vehicle's drivers and services (module docstring). ``run()`` until a signal or a fatal failure."""

    def __init__(self, cfg: Config, *, run_dir: Path, strategies: Sequence[str], params: Any,
                 param_file: Path, mission_file: str | None = None, arm_and_start: bool = False,
                 calibration: str | None = None, time_scale: float = 1.0, rerun: Any = None,
                 heading_calibration: str | None = None) -> None:
        self.cfg = cfg
        self.run_dir = run_dir
        self.strategies = tuple(strategies)
        self.params = params
        self.param_file = param_file
        self.mission_file = mission_file
        self.arm_and_start = arm_and_start
        self.calibration = calibration
        self.heading_calibration = heading_calibration
        self.time_scale = time_scale
        self.rerun = rerun  # app.viz.RerunTarget, None or off: no live view (and rerun never imported)
        self.failed: list[str] = []
        self.restarts: dict[str, list[float]] = {}
        self.gcs: GcsService | None = None  # the ground-station face, once built (its counters go in summary.json)
        self.nav_feed: NavFeedService | None = None  # the feed to the autopilot's EKF, when enabled (its counters)
        self.devices: tuple[Any, ...] = ()
        # where the CPU goes per sample (``app.services.step_times``), when the environment asks (the bench)
        self.step_times: StepTimes | None = step_times_from_env()
        # the numba kernels' first calls that still land on the loop once everything is warm (app.kernel_watch)
        self.kernel_watch = KernelWatch()
        self._stop = asyncio.Event()
        self.started = time.monotonic()

    def request_stop(self) -> None:
        self._stop.set()

    # -- the composition root ---------------------------------------------------------------------
    async def run(self) -> int:
        """Build, in order, and start: what a refusal stops comes before anything opens (module docstring)."""
        cfg = self._scaled()
        noise = self._filter_noise()
        signing = self._signing(cfg)
        bus = Bus()
        tick, curve_note = self._tick(cfg, noise)
        nav_clock = tick.nav_clock  # the one navigation clock, handed to its readers here and nowhere else
        autopilot = Autopilot.from_config(cfg.links.autopilot, uri=cfg.links.autopilot_uri, nav_clock=nav_clock)
        nav = NavService(cfg, tick, bus, autopilot=autopilot, time_scale=self.time_scale,
                         arm_and_start=self.arm_and_start)
        nav.heading_store = self.param_file.with_name(HEADING_CAL_NAME)
        if curve_note is not None:
            nav.say(*curve_note)
        mti = MtiDevice(cfg.links.mti_uri, cfg.links.mti, output_rate_hz=cfg.sensors.ahrs.rate_hz,
                        on_event=nav.on_mti_event, time_scale=self.time_scale)
        gps = GpsDevice(cfg.links.gps_uri, nav_clock, cfg.links.gps, on_event=nav.on_gps_event)
        self.devices = (mti, gps)  # their counters go in summary.json
        recorder = Recorder(bus, self.run_dir / "run.tlog", tick.origin, nav_clock=nav_clock,
                            utc_clock=time.time if cfg.log.tlog_time == "utc" else None)
        warm_up_tlog()  # the recorder's packing kernel, like the tick's (tick.warm_up): not at its first batch
        viz = self._viz(bus, tick)
        try:
            self._load_mission(nav)
            gcs_links = await self._open_links(cfg, autopilot, signing)
        except AppError:
            recorder.close()
            raise
        self.gcs = GcsService(nav, gcs_links, bus, cfg, self.params, self.param_file, signing=signing)
        self.nav_feed = self._nav_feed(cfg, bus, autopilot, tick)
        parts = _Parts(bus, tick, autopilot, nav, mti, gps, recorder, viz, gcs_links, self.gcs, self.nav_feed)
        # everything built so far (the modules, numba, pymavlink, the config) lives as long as the app: out of the
        # collector's sight, so a full collection in flight is short (the first one took 135 ms of CPU, 450 ms
        # of wall time on a loaded machine, inside a tick 10 s into the soak's mission)
        gc.freeze()
        log.info("app: MTi %s, GPS %s, autopilot %s, ground stations %s; strategies %s; run folder %s",
                 cfg.links.mti_uri, cfg.links.gps_uri, cfg.links.autopilot_uri, ", ".join(cfg.links.gcs_uris),
                 ",".join(self.strategies), self.run_dir)
        self.kernel_watch.arm()  # on the loop's thread: every kernel the app calls is warm from here
        try:
            status = await self._serve(parts)
        finally:
            self.kernel_watch.close()
        self._write_summary(parts, status)
        return status

    # -- the builders -----------------------------------------------------------------------------
    def _scaled(self) -> Config:
        """Silence timeouts of the sample streams divided by the SITL's speed (``--time-scale``)."""
        s = self.time_scale
        if s == 1.0:
            return self.cfg
        c = self.cfg
        return replace(c, {"links": {"mti": {"stale_timeout_s": c.links.mti.stale_timeout_s / s},
                                     "gps": {"stale_timeout_s": max(0.2, c.links.gps.stale_timeout_s / s)}}})

    def _filter_noise(self) -> Any:
        """The MA-INS's Q and R from ``--calibration`` (None: the config's)."""
        if self.calibration is None:
            return None
        try:
            return load_filter_noise(self.calibration)
        except ValueError as e:
            raise AppError(f"--calibration {self.calibration}: {e}") from None

    def _signing(self, cfg: Config) -> MavlinkSigning | None:
        """The ground-station links' signing; a bad key file stops the start here, before anything opens,
        naming the file and why."""
        try:
            return MavlinkSigning.from_config(cfg.links.gcs, self.param_file)
        except SigningKeyError as e:
            raise AppError(str(e)) from None

    def _tick(self, cfg: Config, noise: Any) -> tuple[VehicleTick, tuple[Severity, str] | None]:
        """The vehicle tick, warmed up (the filters' first step is not paid on the loop), and what to say
        about the heading curve it starts with (None: nothing)."""
        curve, note = self._heading_curve(self.param_file.with_name(HEADING_CAL_NAME))
        # the manoeuvres' fits (the circle's current and deviation curve, the legs' offset) on a thread beside the
        # loop: their results act at a sample the data fix (nav.fit_apply_delay_s), not when the thread is done
        fits = ThreadPoolExecutor(max_workers=1, thread_name_prefix="hrc-auv-fits", initializer=single_threaded_blas)
        tick = VehicleTick(cfg, strategies=self.strategies, steer_on=self.strategies[0], noise=noise,
                           heading_cal=curve, fits=fits)
        tick.warm_up()
        return tick, ((Severity.INFO if curve is not None else Severity.ERROR, note) if note else None)

    def _heading_curve(self, store: Path) -> tuple[Any, str]:
        """The deviation curve to start with (``--heading-calibration``, else the kept one) and what to say
        about it; a copy goes into the run folder so a replay starts from the same curve. A bad
        ``--heading-calibration`` stops the start; a damaged kept file is said and the run starts raw."""
        path = Path(self.heading_calibration) if self.heading_calibration is not None else store
        if self.heading_calibration is None and not store.is_file():
            return None, ""
        try:
            curve = read_heading_calibration(path)
        except HeadingCalError as e:
            if self.heading_calibration is not None:
                raise AppError(f"--heading-calibration: {e}") from None
            return None, f"the kept heading calibration cannot be used ({e}); the AHRS heading is not corrected"
        (self.run_dir / HEADING_CAL_NAME).write_text(format_heading_cal(curve), encoding="utf-8")
        terms = ", ".join(f"{n} {math.degrees(curve.coeffs_rad[i]):+.2f}" for i, n in enumerate("ABCDE")
                          if curve.identified[i])
        return curve, f"AHRS heading corrected by the deviation curve of {path}: {terms or 'no term'} deg"

    def _viz(self, bus: Bus, tick: VehicleTick) -> VizService | None:
        """The live view (``--rerun``), or None; rerun itself is imported only when it opens."""
        if self.rerun is None or not self.rerun.on:
            return None
        pilot = tick.pilot
        return VizService(bus, self.rerun, self.strategies, tick.origin, name=self.run_dir.name,
                          mission_items=(lambda: pilot.mission.items) if pilot is not None else None)

    def _nav_feed(self, cfg: Config, bus: Bus, autopilot: Autopilot, tick: VehicleTick) -> NavFeedService | None:
        """The estimate into the autopilot's EKF (``app/services/nav_feed.py``), when enabled (off by default)."""
        feed_cfg = cfg.links.autopilot.nav_feed
        if not feed_cfg.enable:
            return None
        return NavFeedService(feed_cfg, bus, autopilot, tick.origin, tick.steer_on,
                              target_sysid=cfg.links.autopilot.target_sysid)

    def _load_mission(self, nav: NavService) -> None:
        """``--mission`` as if uploaded (refused: the start stops), else the last accepted mission, kept beside
        the parameters (``NavService._store_mission``): a restart after a crash comes up with it, disarmed,
        never flying it unasked; a damaged store is said and the vehicle starts without one."""
        store = nav.mission_store = self.param_file.with_name(MISSION_STORE_NAME)
        if self.mission_file is not None:
            try:
                plan = read_mission(self.mission_file)
            except MissionError as e:
                raise AppError(f"--mission {self.mission_file}: {e}") from None
            r = nav.apply(UploadMission(plan.items, source="cli"))
            if not r.accepted:
                raise AppError(f"--mission {self.mission_file}: {r.text}")
        elif store.is_file():
            try:
                restored = read_mission(store)
                r = nav.apply(UploadMission(restored.items, source="restored"))
                nav.say(Severity.WARNING if r.accepted else Severity.ERROR,
                        f"mission of {len(restored.items)} items restored from {store} (disarmed: arm and start "
                        "it to fly it)" if r.accepted else f"the kept mission {store} was refused: {r.text}")
            except (MissionError, OSError) as e:
                nav.say(Severity.ERROR, f"the kept mission {store} cannot be read ({e}); starting without one")

    async def _open_links(self, cfg: Config, autopilot: Autopilot,
                          signing: MavlinkSigning | None) -> list[MavlinkLink]:
        """The autopilot's link and the ground stations', open (one that cannot open stops the start)."""
        g = cfg.links.gcs
        gcs_links = [MavlinkLink(u, source_system=g.sysid, source_component=g.compid, name=f"gcs {u}",
                                 signing=signing, link_id=i + 1)
                     for i, u in enumerate(cfg.links.gcs_uris)]
        try:
            await autopilot.link.open()
            for link in gcs_links:
                await link.open()
        except LinkError as e:
            raise AppError(str(e)) from None
        return gcs_links

    # -- serving ----------------------------------------------------------------------------------
    async def _serve(self, parts: _Parts) -> int:
        """The TaskGroup until a signal or a fatal failure (exit status 1), then the shutdown."""
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self.request_stop)
        if self.step_times is not None:
            self.step_times.install(loop)
            parts.nav.time_steps(self.step_times)
        status = 0
        try:
            async with asyncio.TaskGroup() as tg:
                self._start(tg, parts)
        except* _ShutdownRequestError:
            log.info("app: stopping on request")
        except* Exception as eg:
            for e in eg.exceptions:
                log.error("app: stopping after a failure: %s: %s", type(e).__name__, e)
            status = 1
        finally:
            await self._shutdown(parts)
            if parts.viz is not None:
                parts.viz.close()
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)
        return status

    def _start(self, tg: asyncio.TaskGroup, p: _Parts) -> None:
        """Every task of the app, each supervised: restartable, fatal, or (the live view) neither."""
        nav = p.nav
        restartable: list[tuple[str, Callable[[], Awaitable[None]]]] = [
            ("mti", lambda: nav.run_imu(p.mti)), ("gps", lambda: nav.run_gps(p.gps)),
            ("autopilot", p.autopilot.run), ("autopilot-events", nav.run_autopilot_events), ("gcs", p.gcs.run),
            *([("nav-feed", p.nav_feed.run)] if p.nav_feed is not None else []),
            ("commands", nav.run_commands),
            *((f"link {link.uri}", link.run) for link in p.gcs_links)]  # reopens a TCP or serial link
        timed = self.step_times.timed if self.step_times is not None else (lambda _name, c: c)
        for name, factory in restartable:
            tg.create_task(timed(name, self._restarting(name, factory, nav)), name=name)
        for name, coro in (("tick", nav.run_tick()), ("watchdog", nav.run_watchdog()),
                           ("recorder", p.recorder.run())):
            tg.create_task(timed(name, self._fatal(name, coro)), name=name)
        if p.viz is not None:  # a rerun failure is said once and the view stays off
            tg.create_task(timed("viz", p.viz.run()), name="viz")
        tg.create_task(self._until_stopped(), name="stop")

    async def _until_stopped(self) -> None:
        await self._stop.wait()
        raise _ShutdownRequestError

    async def _fatal(self, name: str, coro: Awaitable[None]) -> None:
        try:
            await coro
        except asyncio.CancelledError:
            raise
        except Exception:
            log.exception("app: %s failed: the app stops", name)
            self.failed.append(name)
            raise

    async def _restarting(self, name: str, factory: Callable[[], Awaitable[None]], nav: NavService) -> None:
        while True:
            try:
                await factory()
                return
            except asyncio.CancelledError:
                raise
            except Exception as e:
                now = time.monotonic()
                times = [t for t in self.restarts.get(name, []) if now - t < RESTART_WINDOW_S] + [now]
                self.restarts[name] = times
                log.exception("app: %s failed", name)
                if len(times) > MAX_RESTARTS:
                    nav.say(Severity.CRITICAL, f"{name} failed {len(times)} times in {RESTART_WINDOW_S:g} s: "
                            f"the app stops ({type(e).__name__}: {e})")
                    self.failed.append(name)
                    raise
                nav.say(Severity.ERROR, f"{name} failed ({type(e).__name__}: {e}); restarting it")
                await asyncio.sleep(RESTART_DELAY_S)

    async def _shutdown(self, p: _Parts) -> None:
        """Thruster off, fins neutral, overrides released; the tlog flushed and closed; links closed."""
        autopilot = p.autopilot
        with contextlib.suppress(Exception):
            autopilot.send_command(ActuatorCommand(t_s=0.0, thruster_rpm=0.0, rudder_rad=0.0, stern_plane_rad=0.0,
                                                   thruster_on=False))
            autopilot.release()
        await asyncio.sleep(SHUTDOWN_DRAIN_S)
        p.recorder.close()
        p.mti.close()
        p.gps.close()
        for link in (autopilot.link, *p.gcs_links):
            with contextlib.suppress(Exception):
                await link.close()
        log.info("app: outputs neutral, overrides released, %s closed", p.recorder.path)

    def _write_summary(self, p: _Parts, status: int) -> None:
        nav, s = p.nav, p.nav.stats
        info = {"status": status, "failed": self.failed, "samples": s.samples, "imu_dropped": s.imu_dropped,
                "commands_sent": s.commands_sent, "tick_max_ms": round(1e3 * s.tick_max_s, 3),
                "tick_max_at_s": round(s.tick_max_at_s, 3) if math.isfinite(s.tick_max_at_s) else None,
                "tick_max_state": s.tick_max_state, "tick_max_send_ms": round(1e3 * s.tick_max_send_s, 3),
                "send_max_ms": round(1e3 * s.send_max_s, 3), "ticks_long": s.ticks_long,
                # the longest step's CPU (None: it was under the read threshold) and the most CPU any step used
                "tick_max_cpu_ms": round(1e3 * s.tick_max_cpu_s, 3) if math.isfinite(s.tick_max_cpu_s) else None,
                "tick_cpu_max_ms": round(1e3 * s.tick_cpu_max_s, 3),
                "ahrs_failsafes": s.ahrs_failsafes, "autopilot_failsafes": s.autopilot_failsafes,
                "bus_drops": p.bus.drops(), "tick": dict(vars(nav.tick.counters)),
                "state": nav.tick.state.name, "imu_period_ms": period_stats_ms(nav.imu_arrivals),
                # the process's CPU over its life, beside its wall time: the app's load on the companion
                "cpu_s": round(time.process_time(), 3), "wall_s": round(time.monotonic() - self.started, 3)}
        info["kernels_on_loop"] = self.kernel_watch.summary()
        if self.gcs is not None:
            info["gcs"] = self.gcs.summary()
        if self.nav_feed is not None:
            info["nav_feed"] = self.nav_feed.summary()
        if self.step_times is not None:
            info["step_times"] = self.step_times.summary()
        u = p.mti.unwrapper
        # bad bytes and frames skipped and counted, the timeline's repairs (clock jumps, reboots)
        info["mti"] = {**asdict(p.mti.stats), "timeline": {"wraps": u.wraps, "jumps": u.jumps, "resyncs": u.resyncs,
                                                           "backward_jumps": u.backward_jumps}}
        info["gps"] = asdict(p.gps.stats)
        with contextlib.suppress(OSError):
            (self.run_dir / "summary.json").write_text(json.dumps(info, indent=2) + "\n")
