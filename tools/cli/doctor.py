"""``hrc-auv doctor [--profile vehicle]``: before a dive, open every configured device and link the way the app
does and say in one table whether the vehicle is ready, each row OK / WARN / FAIL with what was measured and,
for what is wrong, the fix in words (the checks: ``tools.preflight``).

Exit status 0 when no row is FAIL (WARN rows are said, not fatal), 1 otherwise, 2 for a refused option.
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import asdict
from pathlib import Path

from app.main import AppError, build_config
from tools.cli import ToolError
from tools.preflight import FAIL, run_doctor, table


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("doctor", help="before a dive: every device and link checked, one table, the fixes named",
                       description=(__doc__ or "").split("\n\n")[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--profile", action="append", default=None,
                   help="config profile(s), as hrc-auv run: vehicle (default) or sitl, or a TOML path")
    p.add_argument("--config", default=None, help="vehicle TOML (default config/hrc_auv.toml)")
    p.add_argument("--mti", default=None, metavar="URI", help="the MTi's port, as hrc-auv run")
    p.add_argument("--gps", default=None, metavar="URI", help="the GPS's port")
    p.add_argument("--autopilot", default=None, metavar="URI", help="the autopilot's MAVLink link")
    p.add_argument("--gcs", action="append", default=None, metavar="URI", help="a ground-station link (repeatable)")
    p.add_argument("--param-file", default=None, help="the app's persisted parameters (default links.gcs.param_file)")
    p.add_argument("--workdir", default=None, help="the app's working folder (the systemd unit's, /var/lib/hrc-auv): "
                   "relative log.runs_dir and parameter file are found from there")
    p.add_argument("--json", action="store_true", help="the rows as JSON on stdout instead of the table")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    for key in ("config", "param_file"):  # given relative to where the doctor was started, not --workdir
        if getattr(args, key):
            setattr(args, key, str(Path(getattr(args, key)).absolute()))
    if args.profile:
        args.profile = [str(Path(p).absolute()) if p.endswith(".toml") else p for p in args.profile]
    if args.workdir:
        try:
            os.chdir(args.workdir)
        except OSError as e:
            raise ToolError(f"--workdir {args.workdir}: {e.strerror or e}") from None
    args.param = []
    args.time_scale = 1.0
    try:
        cfg, _table, _values, param_file = build_config(args)
    except AppError as e:
        raise ToolError(str(e)) from None
    rows, elapsed = run_doctor(cfg, param_file)
    status = 1 if any(r.status == FAIL for r in rows) else 0
    if args.json:
        print(json.dumps({"rows": [asdict(r) for r in rows], "status": status, "elapsed_s": round(elapsed, 2)}))
    else:
        print(table(rows))
        print(f"({elapsed:.1f} s)")
    return status
