"""The companion app (``hrc-auv run``, ``python -m app``): the drivers and the services of one vehicle in one
``asyncio.TaskGroup``, from the config, until SIGINT or SIGTERM.

This module is its command line: the options, the run's config (vehicle file, profiles, the URIs given, the
persisted parameters, ``--param``) and its run folder. What is built and started, the supervision and the
shutdown are the composition root's, ``app/root.py``, imported only to run (``run --help`` stays fast).

Outputs in the run folder (``--out``, default ``<log.runs_dir>/<UTC time>``, ``out/runs/...``; the oldest
default run folders are deleted at start beyond ``log.max_total_mib``, ``app/log_cap.py``): ``run.tlog`` (the
recorder), ``config.json`` (the resolved config of this run), ``params.toml`` (the parameter values at start),
``calibration.toml`` (a copy of ``--calibration``, when given), ``app.log``. ``hrc-auv replay`` reads them.
``--rerun`` (off by default: rerun is then never imported) adds the live view, ``app.services.viz``.
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import logging
import math
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from app.config import Config, ConfigError, load_config, replace
from app.startup import HEADING_CAL_NAME, AppError
from app.viz import add_rerun_argument
from drivers.uri import UriError, parse_uri

__all__ = ["AppError", "add_arguments", "build_config", "main", "run_folder", "run_from_args"]

STRATEGIES_DEFAULT = ("mains", "baseline")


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
    add_rerun_argument(p)  # no rerun import: that waits for a --rerun other than off


def parse_params(items: Sequence[str]) -> dict[str, float]:
    from app.params import ParamError, parse_param_args  # the parameter table: built to run, not for --help

    try:
        return parse_param_args(items)
    except ParamError as e:
        raise AppError(str(e)) from None


def build_config(args: argparse.Namespace) -> tuple[Config, Any, dict[str, float], Path]:
    """The run's config: vehicle file, profiles, the URIs given, the persisted parameters, then --param."""
    from app.params import ParamTable, config_with_params, read_param_file  # (as in parse_params)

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
        # the strategies' names, the run-folder cap and the parameter file: to run, not for --help
        from app.log_cap import prune_runs
        from app.nav.strategy import STRATEGIES
        from app.params import write_param_file

        bad = [s for s in strategies if s not in STRATEGIES]
        if not strategies or bad or len(set(strategies)) != len(strategies):
            raise AppError(f"--strategies {args.strategies}: give distinct names among {', '.join(STRATEGIES)}")
        run_dir = run_folder(args.out, cfg.log.runs_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        _setup_logging(run_dir, args.log_level)
        if args.out is None:  # the cap (log.max_total_mib) is on the default run folders only, never on an --out
            prune_runs(run_dir.parent, cfg.log.max_total_mib, exclude=run_dir)
        (run_dir / "config.json").write_text(cfg.model_dump_json(indent=2) + "\n")
        write_param_file(run_dir / "params.toml", table.values())
        if args.calibration is not None and Path(args.calibration).is_file():
            # beside the log, so a replay of this run uses the same Q and R (app.replay.CALIBRATION_FILE)
            shutil.copyfile(args.calibration, run_dir / "calibration.toml")
        from app.root import App  # the drivers and services: seconds of imports, taken to run, not for --help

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
