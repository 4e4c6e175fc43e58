"""``hrc-auv calibrate LOG.tlog``: EM calibration of the MA-INS's Q and R from a recorded run (docs/mathematics.md).

Reads the AHRS samples (HIGHRES_IMU + ATTITUDE_QUATERNION), the actuator commands
(ACTUATOR_CONTROL_TARGET) and the GPS fixes (GPS_RAW_INT, optional) of the tlog, builds the EM problem of
the VDNM as the filter sees it (``app/nav/calibration_data.py``: operating points by the 6 deg rule, the
commands through the actuator lags, GPS rows masked where no fix came; the INS rows only with ``--ins``),
runs EM from the config's data-sheet Q and R (``app/nav/em.py``) and writes:

- the calibration file (``-o``, default ``calibration.toml``; ``app/nav/calibration_io.py`` format: Q over
  the VDNM's nine states, R over the measurement rows EM observed, named), which the filter loads with
  ``tools.calibrate.load_calibration(path)`` -> ``FilterNoise`` and
  ``app.nav.calibration_data.calibrated_strategy(cfg, origin, init, noise)``;
- ``<output stem>_loglik.png`` beside it: the log-likelihood per iteration.

It ends with a table of the Q and R diagonals before and after. A truncated tlog, one without the
messages needed, or a run too short to fit is refused with exit status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from app.config import Config, ConfigError, load_config
from app.nav.calibration_data import (
    INS_MODES,
    MEASUREMENT_NAMES,
    STATE_NAMES,
    CalibrationDataError,
    EmProblem,
    FilterNoise,
    build_em_problem,
    load_filter_noise,
)
from tools.cli import ToolError

MAX_ITERATIONS = 10000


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
                        "see app/nav/calibration_data.py)")
    p.add_argument("--no-gps", action="store_true", help="leave the GPS fixes out of the likelihood")
    p.add_argument("--config", default=None, help="vehicle TOML (default config/hrc_auv.toml)")
    p.add_argument("--profile", action="append", default=[], help="config profile to layer (repeatable)")
    p.add_argument("--no-plot", action="store_true", help="skip the log-likelihood PNG")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (log-likelihood per iteration, diagonals) instead of the table")
    p.set_defaults(func=run)


# --------------------------------------------------------------------------------------------------
# reading


def read_run(path: str) -> Any:
    """The tlog's samples, refusing a truncated file or one without AHRS samples or commands."""
    from drivers.tlog import TlogError, read_tlog

    try:
        contents = read_tlog(path, require=("imu", "commands"), allow_truncated=False)
    except TlogError as e:
        raise ToolError(str(e)) from None
    return contents


def run_origin(contents: Any) -> Any:
    from drivers.vocab.geo import Origin

    if contents.origin is not None:
        return contents.origin
    first = next((f for f in contents.gps if f.valid), None)
    if first is None:
        return Origin(0.0, 0.0)
    return Origin(first.lat_deg, first.lon_deg)


def problem_from_tlog(contents: Any, cfg: Config, *, ins: str = "none", beta_c_deg: float | None = None,
                      current_speed_mps: float | None = None, use_gps: bool | None = None) -> EmProblem:
    beta = math.radians(beta_c_deg) if beta_c_deg is not None else None
    try:
        return build_em_problem(cfg, contents.imu, contents.commands, contents.gps, run_origin(contents),
                                ins=ins, beta_c_rad=beta, current_speed_mps=current_speed_mps,  # type: ignore[arg-type]
                                use_gps=use_gps)
    except CalibrationDataError as e:
        raise ToolError(f"{contents.path}: {e}") from None


# --------------------------------------------------------------------------------------------------
# EM with progress


@dataclass
class Calibrated:
    problem: EmProblem
    result: Any  # app.nav.em.EmResult
    wall_s: float


def run_em(pb: EmProblem, *, iterations: int, tolerance: float, diagonal: bool, staged: bool,
           quiet: bool = False) -> Calibrated:
    from tqdm import tqdm

    from app.nav.em import EmError, em

    structure = "diagonal" if diagonal else "full"
    mode = "staged" if staged else "joint"
    total = iterations * (2 if staged else 1)
    t0 = time.perf_counter()
    with tqdm(total=total, desc="EM", unit="it", disable=quiet or None, file=sys.stderr,
              bar_format="{desc}: {n_fmt}/{total_fmt} it |{bar}| {elapsed}<{remaining}{postfix}") as bar:
        def progress(p: Any) -> None:
            if p.iteration > bar.n:
                bar.update(p.iteration - bar.n)
            bar.set_postfix_str(f"stage {p.stage}, log-likelihood {p.loglik:.6g}"
                                + ("" if math.isinf(p.gain) else f", gain {p.gain:.3g}"))

        try:
            res = em(pb.model, pb.z, pb.Q0, pb.R0, mask=pb.mask, max_iter=iterations, tol=tolerance,
                     q_structure=structure, r_structure=structure, mode=mode, q_fixed=pb.q_fixed,
                     callback=progress)
        except EmError as e:
            raise ToolError(f"EM refused the run: {e}") from None
    return Calibrated(problem=pb, result=res, wall_s=time.perf_counter() - t0)


# --------------------------------------------------------------------------------------------------
# output


def calibration_text(c: Calibrated, source_log: str, mode: str, date: str, cfg_note: str) -> str:
    """The calibration file: Q over the VDNM states, R over all measurement rows, with a header."""
    from app.nav.calibration_io import Calibration, format_calibration

    pb, r = c.problem, c.result
    n = len(STATE_NAMES)
    Q = np.array(r.Q[:n, :n])
    rows = [i for i, name in enumerate(MEASUREMENT_NAMES) if name in pb.observed_rows()]
    R = np.array(r.R)[np.ix_(rows, rows)]  # only what EM calibrated: the filter keeps the config's for the rest
    is_diag = not (np.any(Q - np.diag(np.diag(Q))) or np.any(R - np.diag(np.diag(R))))
    cal = Calibration(Q=0.5 * (Q + Q.T), R=0.5 * (R + R.T), q_diagonal=is_diag, r_diagonal=is_diag,
                      source_log=source_log, date=date, iterations=r.iterations, converged=r.converged,
                      final_loglik=r.final_loglik, mode=mode, state_names=STATE_NAMES,
                      measurement_names=tuple(MEASUREMENT_NAMES[i] for i in rows))
    observed = ", ".join(pb.observed_rows())
    head = [
        f"# EM over {pb.n_steps} steps of {pb.dt_s:g} s ({pb.duration_s:.1f} s), {pb.n_operating_points} operating "
        f"points, {pb.n_gps} GPS fixes",
        f"# INS rows: {pb.ins}; rows in the likelihood (and in R): {observed}; the filter keeps the config's "
        "values for the others",
        f"# VDNM built with beta_c = {math.degrees(pb.beta_c_rad):.2f} deg; {cfg_note}",
        "# Q is the discrete process noise per step of the period above; the filter uses the diagonal of R",
    ]
    return "\n".join(head) + "\n" + format_calibration(cal)


def write_text_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def plot_loglik(path: Path, c: Calibrated, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = c.result
    ll = np.array(r.loglik_history)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    it = np.arange(ll.size)
    ax.plot(it, ll, "o-", ms=3)
    ax.set_xlabel("iteration (M-steps applied)")
    ax.set_ylabel("log-likelihood [nats]")
    ax.grid(True, alpha=0.3)
    if len(r.stages) > 1:
        edge = r.stage_iterations[0]
        ax.axvline(edge + 0.5, color="tab:red", lw=0.8, ls="--")
        ax.text(edge + 0.6, ll.min(), f"{r.stages[0]} | {r.stages[1]}", color="tab:red", fontsize=8)
    gain = np.diff(ll)
    if gain.size:
        bx.semilogy(it[1:], np.maximum(gain, 1e-12), "o-", ms=3, color="tab:green")
    bx.set_xlabel("iteration")
    bx.set_ylabel("gain per iteration [nats]")
    bx.grid(True, which="both", alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def summary_table(c: Calibrated) -> str:
    pb, r = c.problem, c.result
    n = len(STATE_NAMES)
    rows = [f"{'':<10} {'before':>12} {'after':>12} {'after/before':>13}   (variances per step)"]
    rows.append("Q")
    q0, q1 = np.diag(pb.Q0)[:n], np.diag(r.Q)[:n]
    for name, a, b in zip(STATE_NAMES, q0, q1, strict=True):
        rows.append(f"  {name:<8} {a:12.4g} {b:12.4g} {b / a if a > 0 else math.nan:13.3g}")
    rows.append("R")
    r0, r1 = np.diag(pb.R0), np.diag(r.R)
    for i, (name, a, b) in enumerate(zip(MEASUREMENT_NAMES, r0, r1, strict=True)):
        seen = int(r.n_observed[i])
        tail = f"   {seen} obs" if seen else "   not observed: kept"
        rows.append(f"  {name:<8} {a:12.4g} {b:12.4g} {b / a:13.3g}{tail}")
    return "\n".join(rows)


def load_calibration(path: str | Path, *, use_increments: bool = True) -> FilterNoise:
    """Read a calibration file into what the MA-INS takes (``calibration_data.load_filter_noise``); a refused
    file is a ToolError."""
    try:
        return load_filter_noise(path, use_increments=use_increments)
    except (OSError, ValueError) as e:
        raise ToolError(f"calibration {path}: {e}") from None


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
    try:
        cfg = load_config(args.config, profiles=args.profile)
    except ConfigError as e:
        raise ToolError(str(e)) from None
    contents = read_run(args.log)
    for w in contents.warnings:
        print(f"warning: {w}", file=sys.stderr)
    pb = problem_from_tlog(contents, cfg, ins=args.ins, beta_c_deg=args.beta_c_deg,
                           current_speed_mps=args.current_speed_mps, use_gps=False if args.no_gps else None)
    quiet = args.quiet or args.json
    if not quiet:
        print(f"{args.log}: {pb.n_steps} steps ({pb.duration_s:.1f} s), {pb.n_operating_points} operating points, "
              f"{pb.n_gps} GPS fixes, {pb.n_states} states, rows {', '.join(pb.observed_rows())}")
        for note in pb.notes:
            print(f"  {note}")
    diagonal = args.structure == "diagonal"
    c = run_em(pb, iterations=args.iterations, tolerance=args.tolerance, diagonal=diagonal,
               staged=args.staged, quiet=quiet)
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
            "r_observed": r.n_observed.tolist(), "notes": list(pb.notes),
        }))
        return 0
    print(f"EM {mode}: {r.iterations} iterations in {c.wall_s:.1f} s ({c.wall_s / max(r.iterations, 1):.2f} s each), "
          f"{'converged' if r.converged else 'stopped at the iteration limit'}; log-likelihood {ll[0]:.6g} -> "
          f"{ll[-1]:.6g} (+{ll[-1] - ll[0]:.6g})")
    print(summary_table(c))
    print(f"wrote {out}" + ("" if args.no_plot else f" and {png}"))
    return 0
