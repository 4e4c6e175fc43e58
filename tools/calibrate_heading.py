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
from collections.abc import Iterable
from dataclasses import replace as dc_replace
from pathlib import Path
from typing import Any

import numpy as np

from app.config import Config, ConfigError, HeadingCalConfig, load_config
from app.nav.heading_cal import (
    TERMS,
    DeviationCurve,
    HeadingCalError,
    TurnAccumulator,
    TurnFit,
    basis,
    fit_turn,
)
from drivers.vocab.messages import ImuSample
from tools.cli import ToolError

EARLIER_RUN_SEED_OFFSET = 100_000  # the earlier run's noise seed: the vehicle's, plus this (another day at sea)


def curve_from_samples(samples: Iterable[ImuSample], hc: HeadingCalConfig, *, t0_s: float = -math.inf,
                       t1_s: float = math.inf, source: str = "circle (gyro)") -> TurnFit:
    """``fit_turn`` over the samples with ``t0_s <= t_s <= t1_s`` (``HeadingCalError`` says why not)."""
    acc = TurnAccumulator()
    for s in samples:
        if t0_s <= s.t_s <= t1_s:
            acc.add(s)
    t, pm, pg = acc.arrays()
    return fit_turn(t, pm, pg, slow_knot_s=hc.slow_knot_s, hac_lag_bins=hc.hac_lag_bins, min_turns=hc.min_turns,
                    source=source)


def earlier_run_curve(cfg: Config, seed: int, circle_s: float, *,
                      surface_mission: bool = True) -> tuple[DeviationCurve, TurnFit, np.ndarray]:
    """An earlier day at sea of the vehicle of ``cfg`` (its ``sensors.ahrs.deviation_seed``): S3's circle for
    ``circle_s`` (B..E, compass against gyro), then, with ``surface_mission``, S2's mission at the surface
    (900 m legs on four headings: its straight legs are the compass box) flown with the circle's curve applied,
    the vehicle tick learning A from the legs when the mission ends, as onboard. Noise seeds
    ``seed + EARLIER_RUN_SEED_OFFSET`` (and + 1). Returns the curve, the circle's fit and the simulator's true
    coefficients (rad). (A box of 500 m legs is too short for this vehicle: a 90 deg turn rate-limited to
    0.8 deg/s takes 210 m and the line-of-sight guidance overshoots the corner by 50 deg.)"""
    from sim.harness import Harness, MissionController
    from sim.scenarios import s2_a_to_e, s3_circle

    if cfg.sensors.ahrs.deviation_seed < 0:
        raise ValueError("earlier_run_curve: sensors.ahrs.deviation_seed is -1 (a new vehicle every run): "
                         "an earlier run of the same vehicle needs a fixed deviation seed")
    sc = s3_circle(cfg)
    settle = sc.schedule.segments[1][0] if sc.schedule is not None and len(sc.schedule.segments) > 1 else 20.0
    sc = sc.with_overrides(duration_s=settle + circle_s)
    h = Harness(cfg, sc, seed=seed + EARLIER_RUN_SEED_OFFSET)
    res = h.run()
    fit = curve_from_samples(res.imu, cfg.nav.heading_cal, t0_s=settle,
                             source=f"earlier run: S3 circle {circle_s:g} s, seed {seed + EARLIER_RUN_SEED_OFFSET}")
    truth = np.array(h.world.sensors.ahrs.deviation_coeffs_rad, dtype=float)
    curve = fit.curve
    if surface_mission:
        from app.config import replace as cfg_replace

        s2_cfg = cfg_replace(cfg, {"nav": {"heading_cal": {"learn_offset": True}}})
        s2 = s2_a_to_e(s2_cfg)
        mc = MissionController(s2_cfg, s2, steer_on="truth", record=False)
        hb = Harness(s2_cfg, s2, seed=seed + EARLIER_RUN_SEED_OFFSET + 1, controller=mc, nav=("mains",),
                     heading_cal=curve)
        hb.run()
        curve = hb.tick.heading_curve
    return curve, fit, truth


# --------------------------------------------------------------------------------------------------
# The command
# --------------------------------------------------------------------------------------------------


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


def write_png(path: Path, fit: TurnFit, curve: DeviationCurve, truth: np.ndarray | None, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    psi = (fit.heading_rad + math.pi) % (2 * math.pi) - math.pi
    order = np.argsort(psi)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    ax = axes[0]
    ax.plot(np.degrees(psi), np.degrees(fit.residual_before_rad), ".", ms=2, alpha=0.4,
            label="compass - gyro, slow terms removed "
            f"(RMS {math.degrees(float(np.std(fit.residual_before_rad))):.2f} deg)")
    grid = np.linspace(-math.pi, math.pi, 361)
    fitted = basis(grid)[:, 1:] @ np.asarray(curve.coeffs_rad[1:])
    ax.plot(np.degrees(grid), np.degrees(fitted), "r-", lw=2, label="fitted B..E")
    if truth is not None:
        ax.plot(np.degrees(grid), np.degrees(basis(grid)[:, 1:] @ truth[1:]), "k--", lw=1.5, label="simulator's B..E")
    ax.set_xlabel("heading (deg)")
    ax.set_ylabel("deg")
    ax.set_title("deviation against heading")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[1]
    ax.plot(np.degrees(psi[order]), np.degrees(fit.residual_after_rad[order]), ".", ms=2, alpha=0.4,
            label=f"after the curve (RMS {math.degrees(float(np.std(fit.residual_after_rad))):.3f} deg)")
    ax.set_xlabel("heading (deg)")
    ax.set_ylabel("deg")
    ax.set_title("residual after correction")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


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


SWEEP_CASES = tuple((v, b) for v in (0.1, 0.2, 0.3) for b in (30.0, 120.0, 210.0, 300.0))


def s3_sweep(cfg: Config, circle_s: float, *, progress: bool = True) -> list[dict[str, Any]]:
    """Each case of the S3 sweep flown in-process (seed = case number; its own vehicle), B..E fitted from the
    circle's samples against the simulator's curve."""
    from tqdm import tqdm

    from tools.current_sweep import fly_s3

    rows = []
    for k, (v, beta) in enumerate(tqdm(SWEEP_CASES, desc="S3 sweep", unit="run", disable=not progress), start=1):
        run = fly_s3(cfg, v, beta, 20.0 + circle_s, k)
        fit = curve_from_samples(run.imu, cfg.nav.heading_cal, t0_s=20.0)
        got, se = np.array(fit.curve.coeffs_rad), np.array(fit.curve.se_rad)
        true = np.asarray(run.deviation_coeffs_rad)
        rows.append({"V_c_mps": v, "beta_c_deg": beta, "seed": k, "turns": fit.turns,
                     "true_deg": np.degrees(true).tolist(), "fit_deg": np.degrees(got).tolist(),
                     "std_err_deg": np.degrees(se).tolist(), "err_deg": np.degrees(got[1:] - true[1:]).tolist(),
                     "z": ((got[1:] - true[1:]) / se[1:]).tolist(),
                     "residual_before_deg": math.degrees(float(np.std(fit.residual_before_rad))),
                     "residual_after_deg": math.degrees(float(np.std(fit.residual_after_rad)))})
    return rows


def sweep_table(rows: list[dict[str, Any]]) -> str:
    head = ["V_c m/s", "beta deg", "turns", "B err", "C err", "D err", "E err", "worst |z|", "resid before",
            "resid after"]
    body = [[f"{r['V_c_mps']:.1f}", f"{r['beta_c_deg']:.0f}", f"{r['turns']:.1f}",
             *(f"{e:+.3f}" for e in r["err_deg"]), f"{max(abs(z) for z in r['z']):.1f}",
             f"{r['residual_before_deg']:.3f}", f"{r['residual_after_deg']:.3f}"] for r in rows]
    errs = np.array([r["err_deg"] for r in rows])
    zs = np.array([r["z"] for r in rows])
    body.append(["all", "", "", *(f"{v:.3f}" for v in np.sqrt(np.mean(errs ** 2, axis=0))), f"{np.max(np.abs(zs)):.1f}",
                 f"{np.mean([r['residual_before_deg'] for r in rows]):.3f}",
                 f"{np.mean([r['residual_after_deg'] for r in rows]):.3f}"])
    rows_all = [head, *body]
    widths = [max(len(r[j]) for r in rows_all) for j in range(len(head))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows_all]
    return ("errors in deg (fit - simulator); 'all': RMS of the errors, the largest |error / std err|, mean "
            "residuals\n" + "\n".join(lines))


def run(args: argparse.Namespace) -> int:
    from app.nav.calibration_io import read_heading_calibration, write_heading_calibration
    from drivers.tlog import TlogError, read_tlog
    from tools.identify_current import FLAGS, IdentifyError, manoeuvre_window

    try:
        cfg = load_config(args.config, profiles=args.profile)
    except ConfigError as e:
        raise ToolError(str(e)) from None
    if args.s3_sweep:
        if args.log is not None:
            raise ToolError("--s3-sweep flies its own runs: give no log")
        if not 120.0 <= args.circle_s <= 3600.0:
            raise ToolError(f"--circle-s {args.circle_s}: allowed [120, 3600] s")
        rows = s3_sweep(cfg, args.circle_s)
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
    from datetime import UTC, datetime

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


__all__ = ["EARLIER_RUN_SEED_OFFSET", "curve_from_samples", "earlier_run_curve", "register"]
