"""The S3 sweep of the heading calibration (``hrc-auv calibrate-heading --s3-sweep``): S3's circle flown
in-process over V_c 0.1-0.3 m/s and the four quadrants, one vehicle per run, and B..E fitted from each circle
(``tools.calibration.heading.curve_from_samples``) against the simulator's curve."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from app.config import Config
from tools.analysis.current_sweep import fly_s3
from tools.calibration.heading import curve_from_samples

SWEEP_CASES = tuple((v, b) for v in (0.1, 0.2, 0.3) for b in (30.0, 120.0, 210.0, 300.0))


def s3_sweep(cfg: Config, circle_s: float, *, progress: Callable[[int], None] | None = None) -> list[dict[str, Any]]:
    """Each case of the S3 sweep flown in-process (seed = case number; its own vehicle), B..E fitted from the
    circle's samples against the simulator's curve; ``progress(1)`` after each run."""
    rows = []
    for k, (v, beta) in enumerate(SWEEP_CASES, start=1):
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
        if progress is not None:
            progress(1)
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
