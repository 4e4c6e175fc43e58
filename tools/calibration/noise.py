"""EM calibration of the MA-INS's Q and R from a recorded run (``hrc-auv calibrate``; docs/mathematics.md).

From a tlog's AHRS samples, actuator commands and GPS fixes, the EM problem of the VDNM as the filter sees it
(``problem_from_tlog``: ``app.nav.offline.em_problem.build_em_problem``), EM from the config's data-sheet Q and
R (``run_em``), the calibration file (``calibration_text``, ``app.nav.calibration_io``'s format), its
log-likelihood plot and the before/after table. ``load_calibration(path)`` reads a calibration file into the
``FilterNoise`` the MA-INS takes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.config import Config
from app.nav.calibration_data import (
    MEASUREMENT_NAMES,
    STATE_NAMES,
    FilterNoise,
    load_filter_noise,
)
from app.nav.calibration_io import Calibration, format_calibration
from app.nav.offline.em import EmError, em
from app.nav.offline.em_problem import (
    CalibrationDataError,
    EmProblem,
    build_em_problem,
    error_states_from_result,
)
from drivers.tlog import TlogError, read_tlog
from drivers.vocab.geo import Origin
from tools.errors import InputError

MAX_ITERATIONS = 10000


class CalibrateError(InputError):
    """A run EM cannot calibrate from (truncated, messages missing, too short) or a calibration file refused."""


def read_run(path: str) -> Any:
    """The tlog's samples, refusing a truncated file or one without AHRS samples or commands."""
    try:
        contents = read_tlog(path, require=("imu", "commands"), allow_truncated=False)
    except TlogError as e:
        raise CalibrateError(str(e)) from None
    return contents


def run_origin(contents: Any) -> Any:
    if contents.origin is not None:
        return contents.origin
    first = next((f for f in contents.gps if f.valid), None)
    if first is None:
        return Origin(0.0, 0.0)
    return Origin(first.lat_deg, first.lon_deg)


def problem_from_tlog(contents: Any, cfg: Config, *, ins: str = "none", beta_c_deg: float | None = None,
                      current_speed_mps: float | None = None, use_gps: bool | None = None,
                      error_states: bool | None = None, heading_curve: Any = None,
                      learn_times: bool = True) -> EmProblem:
    """The EM problem of a tlog; ``heading_curve`` (a ``DeviationCurve``): correct the AHRS samples by it first, as
    the vehicle's tick does (the heading error state is then the learnt curve's case)."""
    beta = math.radians(beta_c_deg) if beta_c_deg is not None else None
    imu = contents.imu
    calibrated = False
    if heading_curve is not None:
        from app.nav.heading_cal import correct_imu  # only when a curve is given

        imu = [correct_imu(s, heading_curve) for s in imu]
        calibrated = bool(heading_curve.corrects_turns)
    try:
        return build_em_problem(cfg, imu, contents.commands, contents.gps, run_origin(contents),
                                ins=ins, beta_c_rad=beta, current_speed_mps=current_speed_mps,  # type: ignore[arg-type]
                                use_gps=use_gps, error_states=error_states, heading_calibrated=calibrated,
                                learn_times=learn_times)
    except CalibrationDataError as e:
        raise CalibrateError(f"{contents.path}: {e}") from None


# --------------------------------------------------------------------------------------------------
# EM


@dataclass
class Calibrated:
    problem: EmProblem
    result: Any  # app.nav.offline.em.EmResult
    wall_s: float


def run_em(pb: EmProblem, *, iterations: int, tolerance: float, diagonal: bool, staged: bool,
           progress: Callable[[Any], None] | None = None) -> Calibrated:
    """EM on ``pb`` from its data-sheet Q and R; ``progress`` is given ``app.nav.offline.em``'s progress record
    (iteration, stage, loglik, gain) after each iteration."""
    structure = "diagonal" if diagonal else "full"
    mode = "staged" if staged else "joint"
    t0 = time.perf_counter()
    try:
        res = em(pb.model, pb.z, pb.Q0, pb.R0, mask=pb.mask, max_iter=iterations, tol=tolerance,
                 q_structure=structure, r_structure=structure, mode=mode, q_fixed=pb.q_fixed,
                 gauss_markov=pb.gauss_markov, q_tied=pb.q_tied, callback=progress)
    except EmError as e:
        raise CalibrateError(f"EM refused the run: {e}") from None
    return Calibrated(problem=pb, result=res, wall_s=time.perf_counter() - t0)


# --------------------------------------------------------------------------------------------------
# output


def calibration_text(c: Calibrated, source_log: str, mode: str, date: str, cfg_note: str) -> str:
    """The calibration file: Q over the VDNM states, R over all measurement rows, with a header."""
    pb, r = c.problem, c.result
    n = len(STATE_NAMES)
    Q = np.array(r.Q[:n, :n])
    rows = [i for i, name in enumerate(MEASUREMENT_NAMES) if name in pb.observed_rows()]
    R = np.array(r.R)[np.ix_(rows, rows)]  # only what EM calibrated: the filter keeps the config's for the rest
    is_diag = not (np.any(Q - np.diag(np.diag(Q))) or np.any(R - np.diag(np.diag(R))))
    cal = Calibration(Q=0.5 * (Q + Q.T), R=0.5 * (R + R.T), q_diagonal=is_diag, r_diagonal=is_diag,
                      source_log=source_log, date=date, iterations=r.iterations, converged=r.converged,
                      final_loglik=r.final_loglik, mode=mode, state_names=STATE_NAMES,
                      measurement_names=tuple(MEASUREMENT_NAMES[i] for i in rows),
                      error_states=error_states_from_result(r, pb))
    observed = ", ".join(pb.observed_rows())
    head = [
        f"# EM over {pb.n_steps} steps of {pb.dt_s:g} s ({pb.duration_s:.1f} s), {pb.n_operating_points} operating "
        f"points, {pb.n_gps} GPS fixes",
        f"# INS rows: {pb.ins}; rows in the likelihood (and in R): {observed}; the filter keeps the config's "
        "values for the others",
        f"# VDNM built with beta_c = {math.degrees(pb.beta_c_rad):.2f} deg; {cfg_note}",
        "# Q is the discrete process noise per step of the period above; the filter uses the diagonal of R",
        ("# the 13-state model the vehicle flies: [error_states] are EM's Gauss-Markov parameters, the GPS rows of R "
         "the fix's white part" if pb.error_states else "# the paper's nine-state model: no error states"),
    ]
    return "\n".join(head) + "\n" + format_calibration(cal)


def write_text_atomic(path: Path, text: str) -> None:
    """``text`` into ``path`` through a temporary file beside it: the old file or the new one, never half."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def plot_loglik(path: Path, c: Calibrated, title: str) -> None:
    import matplotlib  # the analysis extra, loaded only to plot (and its file backend chosen first)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # (the extra, once its backend is chosen)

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
    es = error_states_from_result(r, pb)
    if es is not None:
        nav = pb_config_values(pb)
        rows.append("error states (Gauss-Markov)")
        for key in ("heading_bias_std_deg", "heading_bias_time_s", "gps_correlated_fraction", "gps_correlation_time_s",
                    "gps_variance_m2"):
            a, b = nav[key], getattr(es, key)
            rows.append(f"  {key:<24} {a:12.4g} {b:12.4g} {b / a if a > 0 else math.nan:13.3g}")
        rows += [f"  bound: {b}" for b in es.bounds] or ["  no bound binds"]
    return "\n".join(rows)


def pb_config_values(pb: EmProblem) -> dict[str, float]:
    """The error states' data-sheet parameters EM started from (its problem's ``A``, ``Q``, ``R``)."""
    out = {}
    A, Q0, R0 = np.asarray(pb.model.A), pb.Q0, pb.R0
    for g in pb.gauss_markov:
        i = g.states[0]
        phi, q = float(A[0, i, i]), float(Q0[i, i])
        out[g.name] = (-g.dt_s / math.log(phi), math.sqrt(q / (1.0 - phi * phi)))
    (ht, hs), (gt, gs) = out["heading"], out["gps"]
    white = float(R0[6, 6])
    return {"heading_bias_std_deg": math.degrees(hs), "heading_bias_time_s": ht,
            "gps_correlated_fraction": gs**2 / (gs**2 + white), "gps_correlation_time_s": gt,
            "gps_variance_m2": gs**2 + white}


def load_calibration(path: str | Path, *, use_increments: bool = True) -> FilterNoise:
    """Read a calibration file into what the MA-INS takes (``calibration_data.load_filter_noise``); a refused
    file is a ``CalibrateError``."""
    try:
        return load_filter_noise(path, use_increments=use_increments)
    except (OSError, ValueError) as e:
        raise CalibrateError(f"calibration {path}: {e}") from None
