"""``hrc-auv calibrate-heading LOG.tlog``: the AHRS's heading deviation curve from a logged circle.

The circle manoeuvre is found in the logged commands (the longest constant rudder with the thruster on,
as ``hrc-auv identify-current`` finds it; ``--start-s``/``--end-s`` choose a window instead). Its AHRS
samples go through the same computation the vehicle tick runs when CURRENT_ID ends
(``app.nav.heading_cal.fit_turn``: compass heading against the gyro-integrated heading; B, C, D, E with
standard errors; A is not observable from a turn and is kept from ``--merge`` if given).

Writes into ``--out`` (default ``out/calibrate_heading``): ``heading_calibration.toml`` (the file the app
loads with ``--heading-calibration`` and keeps per vehicle), ``heading_cal.png`` (the compass-minus-gyro
residual against heading before and after the curve, and the fitted curve), ``heading_cal.json``. With a
SITL run's ``summary.json`` beside the log (or ``--truth-summary``), the simulator's drawn curve is shown
against the fitted one.

``curve_from_samples`` and ``earlier_run_curve`` are the computation as functions: ``hrc-auv evaluate
--heading-cal earlier-run`` flies a circle of the same vehicle on its own run and calibrates from it.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace as dc_replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from app.nav.calibration_io import read_heading_calibration, write_heading_calibration
from app.nav.heading_cal import (
    TERMS,
    DeviationCurve,
    HeadingCalError,
)
from drivers.tlog import TlogError, read_tlog
from tools.analysis.heading_sweep import SWEEP_CASES, s3_sweep, sweep_table
from tools.calibration.heading import curve_from_samples, write_png
from tools.calibration.identify import FLAGS, IdentifyError, manoeuvre_window
from tools.cli import ToolError
from tools.cli.args import config_from_args
from tools.cli.progress import Bar


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate-heading", help="the AHRS heading deviation curve from a logged circle manoeuvre",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", nargs="?", default=None,
                   help="a tlog with AHRS samples (the app's, the SITL's, hrc-auv simulate's)")
    p.add_argument("--s3-sweep", action="store_true",
                   help="no log: fly S3's circle in-process over V_c 0.1-0.3 m/s and the four quadrants (one vehicle "
                        "per run) and table the fitted B..E against the simulator's, with the residual before and "
                        "after")
    p.add_argument("--circle-s", type=float, default=600.0, help="with --s3-sweep: the circle's length, s")
    p.add_argument("--start-s", type=float, default=None, help="window start, s (default: the circle found)")
    p.add_argument("--end-s", type=float, default=None, help="window end, s")
    p.add_argument("--merge", default=None, metavar="FILE",
                   help="an earlier heading calibration: its terms this log cannot give (A) are kept")
    p.add_argument("--truth-summary", default=None, metavar="FILE",
                   help="a SITL summary.json with the simulator's curve (default: summary.json beside the log)")
    p.add_argument("--config", default=None, help="vehicle TOML (default config/hrc_auv.toml): nav.heading_cal")
    p.add_argument("--profile", action="append", default=[], help="config profile to layer (repeatable)")
    p.add_argument("--out", default="out/calibrate_heading", help="output folder (default %(default)s)")
    p.add_argument("--no-plot", action="store_true", help="skip heading_cal.png")
    p.add_argument("--allow-truncated", action="store_true", help="use a cut log's complete records")
    p.set_defaults(func=run)


def _coeffs_in(path: Path) -> np.ndarray | None:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    coeffs = doc.get("heading_deviation_coeffs_rad") if isinstance(doc, dict) else None
    if not (isinstance(coeffs, list) and len(coeffs) == 5):
        return None
    return np.array(coeffs, dtype=float)


def _truth(args: argparse.Namespace) -> np.ndarray | None:
    """The simulator's curve: ``--truth-summary``, else the first summary.json beside the log or in the SITL's
    layout (OUT/app/run.tlog, OUT/sim/summary.json) that holds it (the app's own summary.json does not)."""
    if args.truth_summary:
        path = Path(args.truth_summary)
        if not path.is_file():
            raise ToolError(f"--truth-summary {path}: no such file")
        found = _coeffs_in(path)
        if found is None:
            raise ToolError(f"--truth-summary {path}: no heading_deviation_coeffs_rad (5 numbers) in it")
        return found
    log = Path(args.log)
    for p in (log.parent / "summary.json", log.parent.parent / "sim" / "summary.json"):
        if p.is_file():
            found = _coeffs_in(p)
            if found is not None:
                return found
    return None


def table(curve: DeviationCurve, truth: np.ndarray | None) -> str:
    rows = curve.table_rows()
    if truth is not None:
        rows[0].append("simulator (deg)")
        rows[0].append("error / std err")
        for i in range(5):
            rows[i + 1].append(f"{math.degrees(truth[i]):+.3f}")
            if curve.identified[i] and curve.se_rad[i] > 0:
                rows[i + 1].append(f"{(curve.coeffs_rad[i] - truth[i]) / curve.se_rad[i]:+.2f}")
            else:
                rows[i + 1].append("-")
    widths = [max(len(r[j]) for r in rows) for j in range(len(rows[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows)


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    if args.s3_sweep:
        if args.log is not None:
            raise ToolError("--s3-sweep flies its own runs: give no log")
        if not 120.0 <= args.circle_s <= 3600.0:
            raise ToolError(f"--circle-s {args.circle_s}: allowed [120, 3600] s")
        with Bar(total=len(SWEEP_CASES), desc="S3 sweep", unit="run", disable=False) as bar:
            rows = s3_sweep(cfg, args.circle_s, progress=bar)
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "s3_sweep.json").write_text(json.dumps(rows, indent=2) + "\n")
        print(f"S3 sweep, {args.circle_s:g} s circles (after the 20 s settle), {len(rows)} runs:")
        print(sweep_table(rows))
        print(f"\noutput: {out}/s3_sweep.json")
        return 0
    if args.log is None:
        raise ToolError("give a log (LOG.tlog), or --s3-sweep")
    base = DeviationCurve()
    if args.merge is not None:
        try:
            base = read_heading_calibration(args.merge)
        except HeadingCalError as e:
            raise ToolError(f"--merge: {e}") from None
    try:
        contents = read_tlog(args.log, require=("imu",), allow_truncated=args.allow_truncated)
    except TlogError as e:
        raise ToolError(str(e)) from None
    try:
        t0, t1, what = manoeuvre_window(contents, settle_s=0.0, start_s=args.start_s, end_s=args.end_s)
    except IdentifyError as e:  # worded in the function's parameters: give the user this command's flags
        raise ToolError(e.worded(FLAGS)) from None
    try:
        fit = curve_from_samples(contents.imu, cfg.nav.heading_cal, t0_s=t0, t1_s=t1,
                                 source=f"circle (gyro), {Path(args.log).name}")
    except HeadingCalError as e:
        raise ToolError(f"{args.log}: {e} ({what})") from None

    curve = base.merged(fit.curve)
    curve = dc_replace(curve, source_log=str(args.log), date=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"))
    truth = _truth(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_heading_calibration(out / "heading_calibration.toml", curve)
    doc = {"log": str(args.log), "window": [t0, t1], "window_what": what, "turns": fit.turns,
           "terms": {n: {"identified": curve.identified[i], "value_deg": math.degrees(curve.coeffs_rad[i])
                         if curve.identified[i] else None,
                         "std_err_deg": math.degrees(curve.se_rad[i]) if curve.identified[i] else None,
                         "source": curve.sources[i]} for i, n in enumerate(TERMS)},
           "residual_rms_before_deg": math.degrees(float(np.std(fit.residual_before_rad))),
           "residual_rms_after_deg": math.degrees(float(np.std(fit.residual_after_rad))),
           "truth_deg": None if truth is None else [math.degrees(v) for v in truth]}
    (out / "heading_cal.json").write_text(json.dumps(doc, indent=2) + "\n")
    if not args.no_plot:
        write_png(out / "heading_cal.png", fit, curve, truth, f"{Path(args.log).name}: {what}, {fit.turns:.1f} turns")
    print(f"{args.log}: {what}; {fit.turns:.1f} turns, {fit.curve.n_samples} s of samples")
    print(table(curve, truth))
    print(f"residual RMS: {doc['residual_rms_before_deg']:.3f} deg before the curve, "
          f"{doc['residual_rms_after_deg']:.3f} deg after")
    print(f"\noutput: {out}/ (heading_calibration.toml, heading_cal.json"
          + ("" if args.no_plot else ", heading_cal.png") + ")")
    return 0
