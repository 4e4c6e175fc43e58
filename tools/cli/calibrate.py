"""``hrc-auv calibrate LOG.tlog``: EM calibration of the MA-INS from a recorded run (docs/mathematics.md): the
13-state filter the vehicle flies, its Q and R and its error states' Gauss-Markov parameters (``--nine-state``:
the paper's nine-state model's white Q and R only).

Reads the AHRS samples (HIGHRES_IMU + ATTITUDE_QUATERNION), the actuator commands
(ACTUATOR_CONTROL_TARGET) and the GPS fixes (GPS_RAW_INT, optional) of the tlog, builds the EM problem of
the VDNM as the filter sees it (``app/nav/offline/em_problem.py``: operating points by the 6 deg rule, the
commands through the actuator lags, GPS rows masked where no fix came; the INS rows only with ``--ins``),
runs EM from the config's data-sheet Q and R (``app/nav/offline/em.py``) and writes:

- the calibration file (``-o``, default ``calibration.toml``; ``app/nav/calibration_io.py`` format, version 2:
  Q over the VDNM's nine states, R over the measurement rows EM observed, named, and ``[error_states]``: the
  heading error's and the GPS error's std and correlation time under the nav parameters' names, each within
  its declared bounds, the bounds that bind listed), which the filter loads with
  ``tools.calibration.noise.load_calibration(path)`` -> ``FilterNoise`` and
  ``app.nav.calibration_data.calibrated_strategy(cfg, origin, init, noise)``;
- ``<output stem>_loglik.png`` beside it: the log-likelihood per iteration.

It ends with a table of the Q and R diagonals before and after. A truncated tlog, one without the
messages needed, or a run too short to fit is refused with exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from app.nav.calibration_data import (
    MEASUREMENT_NAMES,
    STATE_NAMES,
)
from app.nav.calibration_io import read_heading_calibration
from app.nav.heading_cal import HeadingCalError
from app.nav.offline.em_problem import INS_MODES, error_states_from_result
from tools.calibration.noise import (
    MAX_ITERATIONS,
    calibration_text,
    plot_loglik,
    problem_from_tlog,
    read_run,
    run_em,
    summary_table,
    write_text_atomic,
)
from tools.cli import ToolError
from tools.cli.args import config_from_args
from tools.cli.progress import em_bar


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="EM calibration of the MA-INS's Q and R from a tlog",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", metavar="LOG.tlog", help="MAVLink tlog of a run (AHRS samples, commands, GPS)")
    p.add_argument("-o", "--output", default="calibration.toml", help="calibration file (default calibration.toml)")
    p.add_argument("--iterations", type=int, default=20, help="EM iterations (per stage with --staged; default 20)")
    p.add_argument("--tolerance", type=float, default=1e-3,
                   help="stop when an iteration gains less log-likelihood than this, nats (default 1e-3)")
    shape = p.add_mutually_exclusive_group()
    shape.add_argument("--diagonal", dest="structure", action="store_const", const="diagonal", default="diagonal",
                       help="diagonal Q and R (the default: full matrices measured worse in the filter, see "
                            "hrc-auv em-eval --full)")
    shape.add_argument("--full", dest="structure", action="store_const", const="full", help="full Q and R")
    p.add_argument("--staged", action="store_true",
                   help="R with Q fixed, then Q with R fixed (the paper's second step; default: joint)")
    p.add_argument("--beta-c-deg", type=float, default=None,
                   help="current direction the VDNM is built with, deg (default nav.current_direction_deg)")
    p.add_argument("--current-speed-mps", type=float, default=None,
                   help="initial current speed, m/s (default nav.current_speed0_mps)")
    p.add_argument("--ins", choices=INS_MODES, default="none",
                   help="INS rows in the likelihood (default none; increments and levels are for study: "
                        "see app/nav/offline/em_problem.py)")
    p.add_argument("--no-gps", action="store_true", help="leave the GPS fixes out of the likelihood")
    p.add_argument("--nine-state", action="store_true",
                   help="calibrate the paper's nine-state model (white Q and R only) instead of the 13-state one the "
                        "vehicle flies (nav.bias_states), whose error states' Gauss-Markov parameters EM learns too")
    p.add_argument("--learn-times", action="store_true",
                   help="learn the error states' correlation times too (default: held at the config's, their stds "
                        "learnt; on S2 a run's own data does not identify the times, and learning them made the "
                        "filter worse: docs/figures.md, em-eval)")
    p.add_argument("--heading-cal", default=None, metavar="FILE",
                   help="the vehicle's heading calibration (hrc-auv calibrate-heading): the AHRS samples are corrected "
                        "by it first, as the tick does, and the heading error's std is written for that case "
                        "(nav.heading_bias_std_deg; without: nav.heading_bias_uncalibrated_std_deg)")
    p.add_argument("--config", default=None, help="vehicle TOML (default config/hrc_auv.toml)")
    p.add_argument("--profile", action="append", default=[], help="config profile to layer (repeatable)")
    p.add_argument("--no-plot", action="store_true", help="skip the log-likelihood PNG")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (log-likelihood per iteration, diagonals) instead of the table")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not (1 <= args.iterations <= MAX_ITERATIONS):
        raise ToolError(f"--iterations {args.iterations}: allowed 1..{MAX_ITERATIONS}")
    if not (args.tolerance >= 0.0 and math.isfinite(args.tolerance)):
        raise ToolError(f"--tolerance {args.tolerance}: must be a finite value >= 0")
    if args.beta_c_deg is not None and not (-360.0 <= args.beta_c_deg <= 360.0):
        raise ToolError(f"--beta-c-deg {args.beta_c_deg}: allowed [-360, 360] deg")
    if args.current_speed_mps is not None and not (0.0 <= args.current_speed_mps <= 2.0):
        raise ToolError(f"--current-speed-mps {args.current_speed_mps}: allowed [0, 2] m/s")
    out = Path(args.output)
    if out.is_dir():
        raise ToolError(f"-o {out}: is a folder; give the calibration file's name")
    if not out.parent.exists():
        raise ToolError(f"-o {out}: folder {out.parent} does not exist")
    cfg = config_from_args(args)
    contents = read_run(args.log)
    for w in contents.warnings:
        print(f"warning: {w}", file=sys.stderr)
    curve = None
    if args.heading_cal is not None:
        try:
            curve = read_heading_calibration(args.heading_cal)
        except HeadingCalError as e:
            raise ToolError(f"--heading-cal {args.heading_cal}: {e}") from None
    pb = problem_from_tlog(contents, cfg, ins=args.ins, beta_c_deg=args.beta_c_deg,
                           current_speed_mps=args.current_speed_mps, use_gps=False if args.no_gps else None,
                           error_states=False if args.nine_state else None, heading_curve=curve,
                           learn_times=args.learn_times)
    if pb.error_states and args.structure == "full":
        raise ToolError("--full: the error states' Gauss-Markov M-step needs a diagonal Q (or give --nine-state)")
    quiet = args.quiet or args.json
    if not quiet:
        print(f"{args.log}: {pb.n_steps} steps ({pb.duration_s:.1f} s), {pb.n_operating_points} operating points, "
              f"{pb.n_gps} GPS fixes, {pb.n_states} states, rows {', '.join(pb.observed_rows())}")
        for note in pb.notes:
            print(f"  {note}")
    diagonal = args.structure == "diagonal"
    with em_bar(args.iterations, args.staged, quiet) as progress:
        c = run_em(pb, iterations=args.iterations, tolerance=args.tolerance, diagonal=diagonal,
                   staged=args.staged, progress=progress)
    r = c.result
    mode = ("staged" if args.staged else "joint") + (", diagonal" if diagonal else ", full")
    date = datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    cfg_note = f"config {args.config or 'config/hrc_auv.toml'}" + (f" + {', '.join(args.profile)}" if args.profile
                                                                  else "")
    write_text_atomic(out, calibration_text(c, str(args.log), mode, date, cfg_note))
    png = out.with_name(out.stem + "_loglik.png")
    if not args.no_plot:
        plot_loglik(png, c, f"EM on {Path(args.log).name}: {mode}, {pb.n_steps} steps")
    ll = r.loglik_history
    n = len(STATE_NAMES)
    if args.json:
        print(json.dumps({
            "log": str(args.log), "output": str(out), "plot": None if args.no_plot else str(png), "mode": mode,
            "ins": pb.ins, "steps": pb.n_steps, "gps_fixes": pb.n_gps, "operating_points": pb.n_operating_points,
            "iterations": r.iterations, "converged": r.converged, "loglik_history": list(ll), "wall_s": c.wall_s,
            "state_names": list(STATE_NAMES), "q_diag_before": np.diag(pb.Q0)[:n].tolist(),
            "q_diag_after": np.diag(r.Q)[:n].tolist(), "measurement_names": list(MEASUREMENT_NAMES),
            "r_diag_before": np.diag(pb.R0).tolist(), "r_diag_after": np.diag(r.R).tolist(),
            "r_observed": r.n_observed.tolist(), "notes": list(pb.notes), "error_states": (
                None if (es := error_states_from_result(r, pb)) is None else dataclasses.asdict(es)),
        }))
        return 0
    print(f"EM {mode}: {r.iterations} iterations in {c.wall_s:.1f} s ({c.wall_s / max(r.iterations, 1):.2f} s each), "
          f"{'converged' if r.converged else 'stopped at the iteration limit'}; log-likelihood {ll[0]:.6g} -> "
          f"{ll[-1]:.6g} (+{ll[-1] - ll[0]:.6g})")
    print(summary_table(c))
    print(f"wrote {out}" + ("" if args.no_plot else f" and {png}"))
    return 0
