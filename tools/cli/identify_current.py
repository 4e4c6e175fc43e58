"""``hrc-auv identify-current LOG.tlog``: the sea current from a logged circle manoeuvre
(docs/mathematics.md, "Current identification").

The manoeuvre is found in the logged actuator commands: the longest stretch of a constant rudder
(at least ``MIN_RUDDER_RAD``) with the thruster on, less ``--settle-s`` at its start while the turn
settles; ``--start-s`` / ``--end-s`` choose the window instead. Positions come from ``--source``:

- ``gps``: the logged GPS_RAW_INT fixes (valid ones), on the tlog's mission origin;
- ``ins``: the strapdown INS alone (``app/nav/strategy.py`` ``ins``), the tlog's own ``ins`` estimates
  if it holds them, else replayed from the logged AHRS samples, started at the window's start on the
  GPS fix's position and velocity over ground;
- ``model-residual``: GPS minus the displacement of the VDNM (``vdnm-open-loop``) driven by the logged
  commands with no current, started at the log's start from the steady surge speed of its shaft
  speed; the residual is the drift of the circle's centre and is regressed directly.

Writes ``current_id.png`` (positions, centres, the fitted centre track), ``current_id.json`` and
``current_id.toml`` (``[nav] current_speed0_mps, current_direction_deg``: a profile, ``--profile
DIR/current_id.toml``, so the filter starts from the identified current) into ``--out``.

``identify_source(contents, cfg, source)`` is the whole identification as a function, for anything with
a tlog's fields (``hrc-auv current-sweep`` calls it on in-process runs). The functions raise
``IdentifyError`` worded in their own parameter names (``settle_s``, ``start_s``, ...); ``run`` rewords it
to this command's flags (``--settle-s``, ...) before it reaches the user.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from app.nav.current_id import CurrentIdResult
from drivers.tlog import TlogError, read_tlog
from tools.calibration.identify import (
    FLAGS,
    SETTLE_S,
    SOURCES,
    IdentifyError,
    Positions,
    identify_source,
    profile_toml,
    write_png,
)
from tools.cli import ToolError
from tools.cli.args import config_from_args
from tools.cli.progress import Bar


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("identify-current", help="sea current from a logged circle manoeuvre",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", metavar="LOG.tlog", help="MAVLink tlog of the manoeuvre")
    p.add_argument("--source", choices=SOURCES, default="gps", help="positions to use (default gps)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--out", default="out/identify_current", help="output folder (default out/identify_current)")
    p.add_argument("--start-s", type=float, default=None, help="window start, s on the log's timeline")
    p.add_argument("--end-s", type=float, default=None, help="window end, s on the log's timeline")
    p.add_argument("--settle-s", type=float, default=SETTLE_S,
                   help=f"skipped after the rudder is set, while the turn settles (default {SETTLE_S:g} s)")
    p.add_argument("--spacing-s", type=float, default=None, help="triplet spacing (default nav.current_id)")
    p.add_argument("--config", default=None, help="vehicle TOML (default config/hrc_auv.toml)")
    p.add_argument("--profile", action="append", default=[], help="config profile to layer (repeatable)")
    p.add_argument("--allow-truncated", action="store_true",
                   help="use the complete records of a tlog that is cut short instead of refusing it")
    p.add_argument("--no-plot", action="store_true", help="skip current_id.png")
    p.set_defaults(func=run)


def _read(path: str, source: str, allow_truncated: bool) -> Any:
    need = {"gps": ("gps",), "ins": ("gps",), "model-residual": ("gps", "imu", "commands")}[source]
    try:
        contents = read_tlog(path, require=need, allow_truncated=allow_truncated)
    except TlogError as e:
        msg = str(e)
        if "truncated" in msg and not allow_truncated:
            msg += " (--allow-truncated uses the complete records before the cut)"
        raise ToolError(f"--source {source}: {msg}") from None
    return contents


def format_result(res: CurrentIdResult, source: str, pos: Positions, window: str, out: Path | None) -> str:
    lines = [
        f"{'source':>16}: {source} ({pos.what})",
        f"{'window':>16}: {window}",
        f"{'beta_c':>16}: {res.beta_c_deg:.2f} deg +- {res.beta_c_se_deg:.2f} (regression of the centres on time)",
        f"{'beta_c (paper)':>16}: {res.beta_c_line_deg:.2f} deg +- {res.beta_c_line_se_deg:.2f} "
        "(least-squares line through the centres)",
        f"{'V_c':>16}: {res.V_c_mps:.4f} m/s +- {res.V_c_se_mps:.4f}",
    ]
    if res.method == "circumcentres":
        lines.append(f"{'centres':>16}: {res.n_centres_used} used, {res.n_centres_rejected} rejected "
                     f"(near-collinear), {res.n_centres_downweighted} down-weighted, {res.n_triplets_skipped} "
                     "skipped at gaps")
        lines.append(f"{'circle':>16}: radius {res.radius_m:.1f} m, {abs(res.turns):.1f} turns to "
                     f"{'starboard' if res.turns > 0 else 'port'}")
    else:
        lines.append(f"{'centres':>16}: {res.n_centres_used} residual samples, {res.n_centres_downweighted} "
                     "down-weighted")
    nm = res.noise
    lines.append(f"{'position error':>16}: white {nm.white_var_m2:.3g} m^2 + Gauss-Markov {nm.gm_var_m2:.3g} m^2 "
                 f"over {nm.gm_time_s:.0f} s (fitted; behind the +- figures)")
    if out is not None:
        lines.append(f"{'output':>16}: {out}/ (current_id.png, current_id.json, current_id.toml)")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    cid = cfg.nav.current_id
    if args.spacing_s is not None:
        if not 0.1 < args.spacing_s <= 600.0:
            raise ToolError(f"--spacing-s {args.spacing_s}: allowed (0.1, 600] s")
        cid = cid.model_copy(update={"spacing_s": args.spacing_s})
    contents = _read(args.log, args.source, args.allow_truncated)
    try:
        with Bar(desc=f"replay {args.source}", unit="sample", leave=False) as bar:
            ident = identify_source(contents, cfg, args.source, cid=cid, settle_s=args.settle_s,
                                    start_s=args.start_s, end_s=args.end_s, progress=bar)
    except IdentifyError as e:
        raise ToolError(e.worded(FLAGS)) from None
    res, pos, measured, window = ident.result, ident.positions, ident.measured, ident.window

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    info = {"log": str(args.log), "source": args.source, "positions": pos.what, "window": window,
            "window_start_s": float(pos.t_s[0]), "window_end_s": float(pos.t_s[-1]), **res.to_dict()}
    (out / "current_id.json").write_text(json.dumps(info, indent=2) + "\n")
    (out / "current_id.toml").write_text(profile_toml(res, args.source, str(args.log)))
    if not args.no_plot:
        title = (f"{Path(args.log).name}, {args.source}: beta_c {res.beta_c_deg:.1f} +- {res.beta_c_se_deg:.1f} deg, "
                 f"V_c {res.V_c_mps:.3f} +- {res.V_c_se_mps:.3f} m/s")
        write_png(out / "current_id.png", res, pos, measured, title)
    if args.json:
        print(json.dumps(info))
    else:
        print(format_result(res, args.source, pos, window, out))
    return 0
