"""The companion app (``hrc-auv run``, ``python -m app``): the drivers and the services of one vehicle in one
``asyncio.TaskGroup``, from the config, until SIGINT or SIGTERM.

What runs (docs/architecture.md, 'The services'):

    MTi (Xbus, serial)  --ImuSample-->  nav: the vehicle tick  --command-->  autopilot (MAVLink)
    GPS (NMEA, serial)  --GpsFix----->    (mission, guidance,   <--depth---
                                           autopilot, MA-INS...)
                                              |  bus
                            ground stations (MAVLink, QGC/MAVProxy/MAVSDK) <-> gcs     recorder -> run.tlog

Supervision: every task is in the one TaskGroup. A device reader that fails unexpectedly (the drivers
already reconnect on their own: this is for bugs and surprises) is reported (log and a STATUSTEXT) and
restarted after ``RESTART_DELAY_S``, at most ``MAX_RESTARTS`` times in ``RESTART_WINDOW_S``; the tick, the
recorder and a reader that keeps failing bring the app down cleanly (exit status 1) instead. Nothing
runs outside the group.

Shutdown (SIGINT, SIGTERM, or a fatal failure): thruster off and fins neutral sent to the autopilot, the
overrides released (so the autopilot's own RC takes over at once), the tlog flushed and closed, exit 0
within about a second.

Outputs in the run folder (``--out``, default ``<log.runs_dir>/<UTC time>``, ``out/runs/...``; the oldest
default run folders are deleted at start beyond ``log.max_total_mib``, ``app/log_cap.py``): ``run.tlog`` (the
recorder), ``config.json`` (the resolved config of this run), ``params.toml`` (the parameter values at start),
``calibration.toml`` (a copy of ``--calibration``, when given), ``app.log``. ``hrc-auv replay`` reads them.
``--rerun`` (off by default: rerun is then never imported) adds the live view, ``app.services.viz``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import datetime as dt
import json
import logging
import math
import shutil
import signal
import sys
import time
from collections.abc import Awaitable, Callable, Sequence
from pathlib import Path
from typing import Any

from app.config import Config, ConfigError, load_config, replace

log = logging.getLogger("app")

RESTART_DELAY_S = 1.0
MAX_RESTARTS = 5
RESTART_WINDOW_S = 60.0
SHUTDOWN_DRAIN_S = 0.3  # time given to the links to get the last commands out
STRATEGIES_DEFAULT = ("mains", "baseline")
MISSION_STORE_NAME = "last_mission.plan"  # beside the parameter file: the mission a restart comes up with
# beside the parameter file: the vehicle's AHRS deviation curve, learnt in a circle, used by every later run
HEADING_CAL_NAME = "heading_calibration.toml"


class AppError(Exception):
    """A refused start (bad option, bad mission file, a port that cannot be opened): one clear line, exit 2."""


class _ShutdownRequestError(Exception):
    """Raised in the TaskGroup to end it on a signal."""


# --------------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", action="append", default=None,
                   help="config profile(s) layered over the vehicle file: vehicle (default) or sitl, or a TOML path")
    p.add_argument("--config", default=None, help="vehicle TOML (default config/hrc_auv.toml)")
    p.add_argument("--mti", default=None, metavar="URI", help="the MTi's port, e.g. serial:/dev/ttyUSB0:115200")
    p.add_argument("--gps", default=None, metavar="URI", help="the GPS's port, e.g. serial:/dev/ttyUSB1:4800")
    p.add_argument("--autopilot", default=None, metavar="URI", help="the autopilot's MAVLink link, e.g. "
                   "serial:/dev/ttyAMA0:921600 or udpout:127.0.0.1:14555")
    p.add_argument("--gcs", action="append", default=None, metavar="URI",
                   help="a ground-station link (repeatable; default from the profile: udpout:127.0.0.1:14550)")
    p.add_argument("--mission", default=None, metavar="FILE", help="a QGC .plan or WPL file loaded as if uploaded")
    p.add_argument("--arm-and-start", action="store_true",
                   help="arm and start the mission as soon as navigation is initialised (the first GPS fix)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a ground-station parameter for this run (e.g. CID_DURATION_S=120), not persisted")
    p.add_argument("--param-file", default=None, help="where accepted PARAM_SETs persist (default: "
                   "links.gcs.param_file)")
    p.add_argument("--strategies", default=",".join(STRATEGIES_DEFAULT),
                   help="navigation strategies to run, the first steers (default %(default)s; also ins, "
                   "vdnm-open-loop)")
    p.add_argument("--calibration", default=None, help="EM calibration file (hrc-auv calibrate) for the MA-INS")
    p.add_argument("--heading-calibration", default=None, metavar="FILE",
                   help="AHRS heading deviation curve (hrc-auv calibrate-heading); default: the one kept beside "
                   f"the parameter file ({HEADING_CAL_NAME}, learnt at the end of every circle manoeuvre)")
    p.add_argument("--out", default=None, help="run folder (default <log.runs_dir>/<UTC time>, out/runs/...; the "
                   "oldest there are deleted at start beyond log.max_total_mib)")
    p.add_argument("--time-scale", type=float, default=1.0,
                   help="the SITL's speed (N times real time): the silence timeouts of the sample streams "
                   "(AHRS, GPS) are divided by it; the links' heartbeat timeouts are not")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    from app.viz import add_rerun_argument  # no rerun import: that waits for a --rerun other than off

    add_rerun_argument(p)


def parse_params(items: Sequence[str]) -> dict[str, float]:
    from app.params import ParamError, parse_param_args

    try:
        return parse_param_args(items)
    except ParamError as e:
        raise AppError(str(e)) from None


def build_config(args: argparse.Namespace) -> tuple[Config, Any, dict[str, float], Path]:
    """The run's config: vehicle file, profiles, the URIs given, the persisted parameters, then --param."""
    from app.params import ParamTable, config_with_params, read_param_file

    profiles = args.profile if args.profile is not None else ["vehicle"]
    try:
        cfg = load_config(args.config, profiles=profiles)
    except ConfigError as e:
        raise AppError(str(e)) from None
    links: dict[str, Any] = {}
    for key, val in (("mti_uri", args.mti), ("gps_uri", args.gps), ("autopilot_uri", args.autopilot)):
        if val is not None:
            links[key] = val
    if args.gcs is not None:
        links["gcs_uris"] = list(args.gcs)
    try:
        if links:
            cfg = replace(cfg, {"links": links})
        from drivers.uri import UriError, parse_uri

        for uri in (cfg.links.mti_uri, cfg.links.gps_uri, cfg.links.autopilot_uri, *cfg.links.gcs_uris):
            parse_uri(uri)
    except (ConfigError, UriError) as e:
        raise AppError(str(e)) from None
    if not (args.time_scale >= 1.0 and math.isfinite(args.time_scale)):
        raise AppError(f"--time-scale {args.time_scale}: allowed [1, inf) (1: real time)")
    param_file = Path(args.param_file or cfg.links.gcs.param_file)
    try:
        # the parameters a ground station set on an earlier run, then this run's --param
        values = {**read_param_file(param_file), **parse_params(args.param)}
        cfg = config_with_params(cfg, values)
    except ConfigError as e:  # ParamError is one: the id, the value and the range
        raise AppError(str(e)) from None
    return cfg, ParamTable.from_config(cfg), values, param_file


def run_folder(out: str | None, runs_dir: str = "out/runs") -> Path:
    """``--out``, else ``<log.runs_dir>/<UTC time>``."""
    if out:
        return Path(out)
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path(runs_dir) / stamp


# --------------------------------------------------------------------------------------------------
# The app
# --------------------------------------------------------------------------------------------------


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
        self.gcs: Any = None  # the ground-station face, once built (its counters go in summary.json)
        self.nav_feed: Any = None  # the feed to the autopilot's EKF, when enabled (its counters too)
        self.devices: tuple[Any, ...] = ()
        self._stop = asyncio.Event()
        self.started = time.monotonic()

    def _scaled(self) -> Config:
        """Silence timeouts of the sample streams divided by the SITL's speed (``--time-scale``)."""
        s = self.time_scale
        if s == 1.0:
            return self.cfg
        c = self.cfg
        return replace(c, {"links": {"mti": {"stale_timeout_s": c.links.mti.stale_timeout_s / s},
                                     "gps": {"stale_timeout_s": max(0.2, c.links.gps.stale_timeout_s / s)}}})

    def request_stop(self) -> None:
        self._stop.set()

    def _heading_curve(self, store: Path) -> tuple[Any, str]:
        """The deviation curve to start with (``--heading-calibration``, else the kept one) and what to say
        about it; a copy goes into the run folder so a replay starts from the same curve. A bad
        ``--heading-calibration`` stops the start; a damaged kept file is said and the run starts raw."""
        from app.nav.calibration_io import read_heading_calibration
        from app.nav.heading_cal import HeadingCalError, format_heading_cal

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

    async def run(self) -> int:
        from app.nav.calibration_data import load_filter_noise
        from app.services.bus import Bus
        from app.services.gcs import GcsService
        from app.services.nav import NavService
        from app.services.recorder import Recorder
        from app.vehicle import Severity, UploadMission, VehicleTick
        from drivers.autopilot import Autopilot
        from drivers.gps import GpsDevice
        from drivers.mavlink_link import LinkError, MavlinkLink
        from drivers.mti import MtiDevice

        cfg = self._scaled()
        noise = None
        if self.calibration is not None:
            try:
                noise = load_filter_noise(self.calibration)
            except ValueError as e:
                raise AppError(f"--calibration {self.calibration}: {e}") from None
        from drivers.mavlink_signing import MavlinkSigning, SigningKeyError

        try:  # a bad key file stops the start here, before anything opens, naming the file and why
            signing = MavlinkSigning.from_config(cfg.links.gcs, self.param_file)
        except SigningKeyError as e:
            raise AppError(str(e)) from None
        bus = Bus()
        heading_store = self.param_file.with_name(HEADING_CAL_NAME)
        curve, curve_note = self._heading_curve(heading_store)
        tick = VehicleTick(cfg, strategies=self.strategies, steer_on=self.strategies[0], noise=noise,
                           heading_cal=curve)
        tick.warm_up()
        autopilot = Autopilot.from_config(cfg.links.autopilot, uri=cfg.links.autopilot_uri)
        nav = NavService(cfg, tick, bus, autopilot=autopilot, time_scale=self.time_scale,
                         arm_and_start=self.arm_and_start)
        nav.heading_store = heading_store
        if curve_note:
            nav.say(Severity.INFO if curve is not None else Severity.ERROR, curve_note)
        mti = MtiDevice(cfg.links.mti_uri, cfg.links.mti, output_rate_hz=cfg.sensors.ahrs.rate_hz,
                        on_event=nav.on_mti_event, time_scale=self.time_scale)
        gps = GpsDevice(cfg.links.gps_uri, nav.nav_clock, cfg.links.gps, on_event=nav.on_gps_event)
        self.devices = (mti, gps)  # their counters go in summary.json
        autopilot.nav_clock = nav.nav_clock
        recorder = Recorder(bus, self.run_dir / "run.tlog", tick.origin, nav_clock=nav.nav_clock,
                            utc_clock=time.time if cfg.log.tlog_time == "utc" else None)
        viz = None
        if self.rerun is not None and self.rerun.on:
            from app.services.viz import VizService

            pilot = tick.pilot
            viz = VizService(bus, self.rerun, self.strategies, tick.origin, name=self.run_dir.name,
                             mission_items=(lambda: pilot.mission.items) if pilot is not None else None)
        # the last accepted mission, kept beside the parameters (NavService._store_mission): a restart after a
        # crash comes up with it, disarmed, never flying it unasked
        store = nav.mission_store = self.param_file.with_name(MISSION_STORE_NAME)
        if self.mission_file is not None:
            from app.mission import MissionError
            from app.mission_files import read_mission

            try:
                plan = read_mission(self.mission_file)
            except MissionError as e:
                recorder.close()
                raise AppError(f"--mission {self.mission_file}: {e}") from None
            r = nav.apply(UploadMission(plan.items, source="cli"))
            if not r.accepted:
                recorder.close()
                raise AppError(f"--mission {self.mission_file}: {r.text}")
        elif store.is_file():
            from app.mission import MissionError
            from app.mission_files import read_mission

            try:
                restored = read_mission(store)
                r = nav.apply(UploadMission(restored.items, source="restored"))
                nav.say(Severity.WARNING if r.accepted else Severity.ERROR,
                        f"mission of {len(restored.items)} items restored from {store} (disarmed: arm and start "
                        "it to fly it)" if r.accepted else f"the kept mission {store} was refused: {r.text}")
            except (MissionError, OSError) as e:  # a damaged store must not keep the vehicle from starting
                nav.say(Severity.ERROR, f"the kept mission {store} cannot be read ({e}); starting without one")
        g = cfg.links.gcs
        gcs_links = [MavlinkLink(u, source_system=g.sysid, source_component=g.compid, name=f"gcs {u}",
                                 signing=signing, link_id=i + 1)
                     for i, u in enumerate(cfg.links.gcs_uris)]
        try:
            await autopilot.link.open()
            for link in gcs_links:
                await link.open()
        except LinkError as e:
            recorder.close()
            raise AppError(str(e)) from None
        gcs = self.gcs = GcsService(nav, gcs_links, bus, cfg, self.params, self.param_file, signing=signing)
        feed_cfg = cfg.links.autopilot.nav_feed
        if feed_cfg.enable:  # the estimate into the autopilot's EKF (app/services/nav_feed.py), off by default
            from app.services.nav_feed import NavFeedService

            self.nav_feed = NavFeedService(feed_cfg, bus, autopilot, tick.origin, tick.steer_on,
                                           target_sysid=cfg.links.autopilot.target_sysid)
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self.request_stop)
        log.info("app: MTi %s, GPS %s, autopilot %s, ground stations %s; strategies %s; run folder %s",
                 cfg.links.mti_uri, cfg.links.gps_uri, cfg.links.autopilot_uri, ", ".join(cfg.links.gcs_uris),
                 ",".join(self.strategies), self.run_dir)
        status = 0
        try:
            async with asyncio.TaskGroup() as tg:
                # restartable: the device readers and the ground-station face
                tg.create_task(self._restarting("mti", lambda: nav.run_imu(mti), nav), name="mti")
                tg.create_task(self._restarting("gps", lambda: nav.run_gps(gps), nav), name="gps")
                tg.create_task(self._restarting("autopilot", autopilot.run, nav), name="autopilot")
                tg.create_task(self._restarting("autopilot-events", nav.run_autopilot_events, nav),
                               name="autopilot-events")
                tg.create_task(self._restarting("gcs", gcs.run, nav), name="gcs")
                if self.nav_feed is not None:
                    tg.create_task(self._restarting("nav-feed", self.nav_feed.run, nav), name="nav-feed")
                # fatal: the tick, the watchdog and the recorder
                tg.create_task(self._fatal("tick", nav.run_tick()), name="tick")
                tg.create_task(self._fatal("watchdog", nav.run_watchdog()), name="watchdog")
                tg.create_task(self._fatal("recorder", recorder.run()), name="recorder")
                if viz is not None:
                    # neither fatal nor restarted: a rerun failure is said once and the view stays off
                    tg.create_task(viz.run(), name="viz")
                tg.create_task(self._until_stopped(), name="stop")
        except* _ShutdownRequestError:
            log.info("app: stopping on request")
        except* Exception as eg:
            for e in eg.exceptions:
                log.error("app: stopping after a failure: %s: %s", type(e).__name__, e)
            status = 1
        finally:
            await self._shutdown(autopilot, recorder, gcs_links, mti, gps)
            if viz is not None:
                viz.close()
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)
        self._write_summary(nav, bus, status)
        return status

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

    async def _restarting(self, name: str, factory: Callable[[], Awaitable[None]], nav: Any) -> None:
        from app.vehicle import Severity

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

    async def _shutdown(self, autopilot: Any, recorder: Any, gcs_links: list[Any], mti: Any, gps: Any) -> None:
        """Thruster off, fins neutral, overrides released; the tlog flushed and closed; links closed."""
        from drivers.vocab.messages import ActuatorCommand

        with contextlib.suppress(Exception):
            t = 0.0
            autopilot.send_command(ActuatorCommand(t_s=t, thruster_rpm=0.0, rudder_rad=0.0, stern_plane_rad=0.0,
                                                   thruster_on=False))
            autopilot.release()
        await asyncio.sleep(SHUTDOWN_DRAIN_S)
        recorder.close()
        mti.close()
        gps.close()
        for link in (autopilot.link, *gcs_links):
            with contextlib.suppress(Exception):
                await link.close()
        log.info("app: outputs neutral, overrides released, %s closed", recorder.path)

    def _write_summary(self, nav: Any, bus: Any, status: int) -> None:
        from app.services.nav import period_stats_ms

        s = nav.stats
        info = {"status": status, "failed": self.failed, "samples": s.samples, "imu_dropped": s.imu_dropped,
                "commands_sent": s.commands_sent, "tick_max_ms": round(1e3 * s.tick_max_s, 3),
                "ahrs_failsafes": s.ahrs_failsafes, "autopilot_failsafes": s.autopilot_failsafes,
                "bus_drops": bus.drops(), "tick": dict(vars(nav.tick.counters)),
                "state": nav.tick.state.name, "imu_period_ms": period_stats_ms(nav.imu_arrivals),
                # the process's CPU over its life, beside its wall time: the app's load on the companion
                "cpu_s": round(time.process_time(), 3), "wall_s": round(time.monotonic() - self.started, 3)}
        if self.gcs is not None:
            info["gcs"] = self.gcs.summary()
        if self.nav_feed is not None:
            info["nav_feed"] = self.nav_feed.summary()
        if self.devices:
            from dataclasses import asdict

            mti, gps = self.devices
            u = mti.unwrapper
            # bad bytes and frames skipped and counted, the timeline's repairs (clock jumps, reboots)
            info["mti"] = {**asdict(mti.stats), "timeline": {"wraps": u.wraps, "jumps": u.jumps, "resyncs": u.resyncs,
                                                             "backward_jumps": u.backward_jumps}}
            info["gps"] = asdict(gps.stats)
        with contextlib.suppress(OSError):
            (self.run_dir / "summary.json").write_text(json.dumps(info, indent=2) + "\n")


def _setup_logging(run_dir: Path, level: str) -> None:
    fmt = logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s")
    root = logging.getLogger()
    root.setLevel(level)
    for h in list(root.handlers):
        root.removeHandler(h)
    err = logging.StreamHandler(sys.stderr)
    err.setFormatter(fmt)
    root.addHandler(err)
    fh = logging.FileHandler(run_dir / "app.log")
    fh.setFormatter(fmt)
    root.addHandler(fh)


def run_from_args(args: argparse.Namespace) -> int:
    try:
        cfg, table, _values, param_file = build_config(args)
        strategies = [s.strip() for s in args.strategies.split(",") if s.strip()]
        from app.nav.strategy import STRATEGIES

        bad = [s for s in strategies if s not in STRATEGIES]
        if not strategies or bad or len(set(strategies)) != len(strategies):
            raise AppError(f"--strategies {args.strategies}: give distinct names among {', '.join(STRATEGIES)}")
        run_dir = run_folder(args.out, cfg.log.runs_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        _setup_logging(run_dir, args.log_level)
        if args.out is None:  # the cap (log.max_total_mib) is on the default run folders only, never on an --out
            from app.log_cap import prune_runs

            prune_runs(run_dir.parent, cfg.log.max_total_mib, exclude=run_dir)
        (run_dir / "config.json").write_text(cfg.model_dump_json(indent=2) + "\n")
        from app.params import write_param_file

        write_param_file(run_dir / "params.toml", table.values())
        if args.calibration is not None and Path(args.calibration).is_file():
            # beside the log, so a replay of this run uses the same Q and R (app.replay.CALIBRATION_FILE)
            shutil.copyfile(args.calibration, run_dir / "calibration.toml")
        app = App(cfg, run_dir=run_dir, strategies=strategies, params=table, param_file=param_file,
                  mission_file=args.mission, arm_and_start=args.arm_and_start, calibration=args.calibration,
                  time_scale=args.time_scale, rerun=args.rerun, heading_calibration=args.heading_calibration)
        return asyncio.run(app.run())
    except AppError as e:
        print(f"hrc-auv run: error: {e}", file=sys.stderr)
        return 2


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m app", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run_from_args(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
