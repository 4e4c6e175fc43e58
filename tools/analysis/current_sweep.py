"""The S3 sweep (``hrc-auv current-sweep``, docs/figures.md): S3 flown in-process for a current speed,
direction and seed (``fly_s3``), the current identified from each position source on the run as
``hrc-auv identify-current`` does (``identify_run``), the errors against the true mean water velocity over
the window, summarised per source (``summarise``), tabled and plotted.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.config import Config
from drivers.tlog import TlogContents
from sim.harness import Harness
from sim.scenarios import get_scenario
from tools.calibration.identify import SETTLE_S, SOURCES, IdentifyError, identify_source, manoeuvre_window

BETA_TOL_DEG = 2.0  # the goal (docs/figures.md): current direction within 2 deg (S3, GPS)
SPEED_TOL = 0.10  # the goal, as the paper's: V_c within 10 % of the true value
MAX_DURATION_S = 7200.0  # mission.current_id_duration_s's bound


@dataclass(frozen=True, slots=True)
class SweepRow:
    """One source's identification on one run; errors are estimate minus truth."""

    speed_mps: float  # the scenario's nominal current
    dir_deg: float
    seed: int
    source: str
    true_V_c_mps: float  # mean water velocity over the window
    true_beta_c_deg: float
    window_start_s: float
    window_end_s: float
    beta_c_deg: float = math.nan
    beta_c_se_deg: float = math.nan
    V_c_mps: float = math.nan
    V_c_se_mps: float = math.nan
    beta_c_line_deg: float = math.nan  # the paper's least-squares line through the centres
    n_centres: int = 0
    err_beta_deg: float = math.nan
    err_V_rel: float = math.nan  # (estimate - truth) / truth
    err_beta_line_deg: float = math.nan
    passed: bool = False
    refused: str = ""  # the source's error, when it could not identify a current


def fly_s3(cfg: Config, speed_mps: float, dir_deg: float, duration_s: float, seed: int) -> Any:
    """S3 with this current and length, one seed, in-process, no estimators: a ``sim.harness.RunResult``."""
    sc = get_scenario("S3", cfg).with_overrides(duration_s=duration_s, current_speed_mps=speed_mps,
                                                current_dir_deg=dir_deg)
    return Harness(cfg, sc, seed=seed).run()


def run_contents(run: Any, label: str) -> Any:
    """The samples of an in-process run with the fields of a tlog's contents (``drivers.tlog.TlogContents``)."""
    return TlogContents(path=Path(label), imu=run.imu, gps=run.gps, depth=run.depth, commands=run.commands,
                        origin=run.origin)


def true_current(run: Any, t0_s: float, t1_s: float) -> tuple[float, float]:
    """Speed (m/s) and direction (deg, [0, 360)) of the mean water velocity over [t0, t1] of the truth."""
    t = run.column("t_s")
    k = (t >= t0_s) & (t <= t1_s)
    if not k.any():
        k = np.ones_like(t, dtype=bool)
    vn = float(np.mean(run.column("current_north_mps")[k]))
    ve = float(np.mean(run.column("current_east_mps")[k]))
    return math.hypot(vn, ve), math.degrees(math.atan2(ve, vn)) % 360.0


def _dbeta(a_deg: float, b_deg: float) -> float:
    return (a_deg - b_deg + 180.0) % 360.0 - 180.0


def identify_run(cfg: Config, run: Any, sources: list[str], *, speed_mps: float, dir_deg: float, seed: int,
                 beta_tol_deg: float = BETA_TOL_DEG, speed_tol: float = SPEED_TOL) -> list[SweepRow]:
    """Each source's identification on one run (``fly_s3``), against the truth over the window."""
    label = f"S3 V_c {speed_mps:g} m/s to {dir_deg:g} deg, seed {seed}"
    contents = run_contents(run, label)
    t0, t1, _ = manoeuvre_window(contents, settle_s=SETTLE_S)
    t0, t1 = max(t0, 0.0), min(t1, run.sim_time_s)
    vt, bt = true_current(run, t0, t1)
    rows = []
    for source in sources:
        base = {"speed_mps": speed_mps, "dir_deg": dir_deg, "seed": seed, "source": source, "true_V_c_mps": vt,
                "true_beta_c_deg": bt, "window_start_s": t0, "window_end_s": t1}
        try:
            res = identify_source(contents, cfg, source, settle_s=SETTLE_S).result
        except IdentifyError as e:  # a source that cannot identify this run is a row of the sweep, not an error
            rows.append(SweepRow(**base, refused=str(e)))
            continue
        eb = _dbeta(res.beta_c_deg, bt)
        ev = (res.V_c_mps - vt) / vt
        rows.append(SweepRow(
            **base, beta_c_deg=res.beta_c_deg, beta_c_se_deg=res.beta_c_se_deg, V_c_mps=res.V_c_mps,
            V_c_se_mps=res.V_c_se_mps, beta_c_line_deg=res.beta_c_line_deg, n_centres=res.n_centres_used,
            err_beta_deg=eb, err_V_rel=ev, err_beta_line_deg=_dbeta(res.beta_c_line_deg, bt),
            passed=abs(eb) <= beta_tol_deg and abs(ev) <= speed_tol))
    return rows


# --------------------------------------------------------------------------------------------------
# Summary and report
# --------------------------------------------------------------------------------------------------


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan


def summarise(rows: list[SweepRow]) -> dict[str, dict[str, Any]]:
    """Per source: runs, refusals, passes; RMS and worst errors; spread of error / standard error."""
    out: dict[str, dict[str, Any]] = {}
    for source in dict.fromkeys(r.source for r in rows):
        rs = [r for r in rows if r.source == source]
        ok = [r for r in rs if not r.refused]
        eb = np.array([r.err_beta_deg for r in ok])
        ev = np.array([r.err_V_rel for r in ok])
        zb = np.array([r.err_beta_deg / r.beta_c_se_deg for r in ok if r.beta_c_se_deg > 0.0])
        zv = np.array([(r.V_c_mps - r.true_V_c_mps) / r.V_c_se_mps for r in ok if r.V_c_se_mps > 0.0])
        out[source] = {
            "runs": len(rs), "identified": len(ok), "refused": len(rs) - len(ok),
            "passed": sum(r.passed for r in rs),
            "beta_rms_deg": _rms(eb), "beta_worst_deg": float(np.max(np.abs(eb))) if eb.size else math.nan,
            "V_rms_pct": 100.0 * _rms(ev), "V_worst_pct": 100.0 * float(np.max(np.abs(ev))) if ev.size else math.nan,
            "beta_line_rms_deg": _rms(np.array([r.err_beta_line_deg for r in ok])),
            "z_beta_rms": _rms(zb), "z_V_rms": _rms(zv),
            "refusals": sorted({r.refused for r in rs if r.refused})[:3],
        }
    return out


def no_nan(x: Any) -> Any:
    """NaN (a refused source's estimates) as null, so the JSON is strict."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: no_nan(v) for k, v in x.items()}
    if isinstance(x, list):
        return [no_nan(v) for v in x]
    return x


def _brief(reason: str) -> str:
    """A refusal without its parenthesised window and hints (the header gives the window; JSON keeps all)."""
    return re.sub(r" \([^()]*\)", "", reason)


def format_table(rows: list[SweepRow], summary: dict[str, dict[str, Any]], head: str, beta_tol_deg: float,
                 speed_tol: float) -> str:
    lines = [head, "",
             f"{'V_c':>5} {'beta_c':>6} {'seed':>4} {'source':<14} {'true V_c':>8} {'beta_c':>6}  "
             f"{'est beta_c (se)':>16} {'err':>6}  {'est V_c (se)':>16} {'err':>6}  {'line':>6}  result"]
    for r in rows:
        left = (f"{r.speed_mps:5.2f} {r.dir_deg:6.1f} {r.seed:4d} {r.source:<14} {r.true_V_c_mps:8.4f} "
                f"{r.true_beta_c_deg:6.1f}  ")
        if r.refused:
            lines.append(left + f"refused: {_brief(r.refused)}")
            continue
        lines.append(left + f"{r.beta_c_deg:8.2f} ({r.beta_c_se_deg:5.2f}) {r.err_beta_deg:+6.2f}  "
                     f"{r.V_c_mps:7.4f} ({r.V_c_se_mps:6.4f}) {100 * r.err_V_rel:+5.1f}%  "
                     f"{r.err_beta_line_deg:+6.2f}  {'pass' if r.passed else 'FAIL'}")
    lines += ["", f"summary (pass: |beta_c err| <= {beta_tol_deg:g} deg and |V_c err| <= {100 * speed_tol:g} %; "
              "z = error / standard error; line = the paper's line through the centres)"]
    lines.append(f"{'source':<14} {'passed':>9} {'refused':>7} {'beta rms':>8} {'worst':>7} {'V rms':>7} "
                 f"{'worst':>7} {'line rms':>8} {'z_beta':>6} {'z_V':>5}")
    for source, s in summary.items():
        lines.append(f"{source:<14} {s['passed']:>4}/{s['runs']:<4} {s['refused']:>7} {s['beta_rms_deg']:8.2f} "
                     f"{s['beta_worst_deg']:7.2f} {s['V_rms_pct']:6.1f}% {s['V_worst_pct']:6.1f}% "
                     f"{s['beta_line_rms_deg']:8.2f} {s['z_beta_rms']:6.2f} {s['z_V_rms']:5.2f}")
        for why in s["refusals"]:
            lines.append(f"{'':<14} e.g. refused: {_brief(why)}")
    return "\n".join(lines)


def write_png(path: Path, rows: list[SweepRow], speeds: list[float], title: str, beta_tol_deg: float,
              speed_tol: float) -> None:
    import matplotlib  # the analysis extra, loaded only to plot (and its file backend chosen first)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # (the extra, once its backend is chosen)

    sources = list(dict.fromkeys(r.source for r in rows))
    colours = dict(zip(SOURCES, ("tab:blue", "tab:green", "tab:red"), strict=True))
    fig, axes = plt.subplots(2, len(speeds), figsize=(max(4.2 * len(speeds), 7.0), 7.5), squeeze=False,
                             sharex=True)
    panels = (("err_beta_deg", "beta_c_se_deg", 1.0, beta_tol_deg, "beta_c error, deg"),
              ("err_V_rel", "V_c_se_mps", 100.0, 100.0 * speed_tol, "V_c error, % of truth"))
    for col, v in enumerate(speeds):
        for row, (err_name, se_name, scale, tol, ylabel) in enumerate(panels):
            ax = axes[row, col]
            # the tolerance frames the view; a source far off it is drawn at the edge, pointing out
            lim = 4.0 * tol
            for si, source in enumerate(sources):
                rs = [r for r in rows if r.source == source and r.speed_mps == v and not r.refused]
                if col == 0 and row == 0:
                    n_ref = sum(1 for r in rows if r.source == source and r.refused)
                    label = source + (f" ({n_ref} refused, not drawn)" if n_ref else "")
                    ax.plot([], [], "o", ms=4, color=colours[source], label=label)
                if not rs:
                    continue
                x = np.array([r.dir_deg for r in rs]) + 6.0 * (si - (len(sources) - 1) / 2)
                x = x + np.array([1.5 * (r.seed % 5 - 2) for r in rs]) * 0.5
                y = np.array([getattr(r, err_name) for r in rs]) * scale
                se = np.array([getattr(r, se_name) for r in rs])
                if err_name == "err_V_rel":
                    se = se / np.array([r.true_V_c_mps for r in rs]) * scale
                inside = np.abs(y) <= lim
                ax.errorbar(x[inside], y[inside], yerr=se[inside], fmt="o", ms=3, lw=0.8, capsize=2,
                            color=colours[source])
                for side, marker in ((1.0, "^"), (-1.0, "v")):
                    off = ~inside & (np.sign(y) == side)
                    if off.any():
                        ax.scatter(x[off], np.full(int(off.sum()), side * lim * 0.95), marker=marker, s=25,
                                   color=colours[source])
            ax.axhspan(-tol, tol, color="0.9", zorder=0)
            ax.axhline(0.0, color="0.5", lw=0.6)
            ax.set_ylim(-lim, lim)
            ax.set_xlim(-10.0, 370.0)
            ax.set_xticks([0, 90, 180, 270, 360])
            ax.grid(True, lw=0.3)
            if row == 0:
                ax.set_title(f"V_c {v:g} m/s")
            else:
                ax.set_xlabel("true beta_c, deg")
            if col == 0:
                ax.set_ylabel(ylabel)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(sources), fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0.0, 0.04, 1.0, 0.94))
    fig.savefig(path, dpi=110)
    plt.close(fig)
