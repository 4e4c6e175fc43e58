"""``hrc-auv current-sweep``: the S3 sweep (docs/figures.md), the current identified from each source.

For each current speed ``--speeds``, direction ``--directions`` (one per quadrant by default) and seed,
flies S3 in-process (``sim/harness.py``: 500 rpm, rudder 0.45 rad from 20 s, sea state 2, the sensor model's
sensors; no estimator runs in the loop) for ``--duration-s`` (default ``mission.current_id_duration_s``),
and identifies the current from each ``--sources`` exactly as ``hrc-auv identify-current`` does on a tlog
(``tools.identify_current.identify_source`` on the run's samples: same window, first 20 s of the turn
skipped, same replays of the INS and of the VDNM without current), minus the tlog's float32 round trip.

The reference is the truth: the mean of the water's NED velocity over the identification window (the
simulated speed is a Gauss-Markov process about the nominal, clipped at ``max_speed_mps``), so the
errors are the identification's alone. A run passes when ``beta_c`` is within ``--beta-tol-deg``
(2 deg) and ``V_c`` within ``--speed-tol`` (10 %) of it; a source that refuses (an error naming why)
fails the run. Every run has its own seed: a seed fixes the GPS error history whatever the current,
so with shared seeds (``--shared-seeds``) the cases of one seed are one draw, rotated and scaled.
Prints the table and a summary per source (RMS and worst errors, errors over their standard errors,
passes); writes ``current_sweep.json`` and ``current_sweep.png`` (error against the true direction,
one column per speed, standard errors as bars) into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.config import Config, ConfigError, load_config
from tools.cli import ToolError
from tools.identify_current import SETTLE_S, SOURCES, IdentifyError, identify_source, manoeuvre_window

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


def _floats(text: str, option: str) -> list[float]:
    try:
        vals = [float(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise ToolError(f"{option} {text!r}: expected comma-separated numbers") from None
    if not vals:
        raise ToolError(f"{option}: nothing given")
    if not all(math.isfinite(v) for v in vals):
        raise ToolError(f"{option} {text!r}: values must be finite")
    if len(set(vals)) != len(vals):
        raise ToolError(f"{option} {text!r}: a value is repeated")
    return vals


def _run_count(text: str) -> int:
    """``--seeds``: a count. Unlike the seed lists of evaluate and em-eval, so a list given here is told
    apart from a bad number."""
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: a count of runs per case (an integer, 1 or more), not a seed "
                                         "list; the seeds are numbered from --first-seed") from None


def _sources(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in names if s not in SOURCES]
    if bad or not names:
        raise ToolError(f"--sources {text!r}: {'unknown ' + ', '.join(bad) if bad else 'none given'}; "
                        f"known: {', '.join(SOURCES)}")
    if len(set(names)) != len(names):
        raise ToolError(f"--sources {text!r}: a source is repeated")
    return names


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("current-sweep", help="S3 sweep: the current identified from GPS, model residual, INS",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--speeds", default="0.1,0.2,0.3", help="current speeds, m/s (default 0.1,0.2,0.3)")
    p.add_argument("--directions", default="30,120,210,300",
                   help="current directions (flowing to, clockwise from north), deg (default 30,120,210,300)")
    p.add_argument("--duration-s", type=float, default=None,
                   help="S3 length, s: straight for 20 s, then the circle (default mission.current_id_duration_s)")
    p.add_argument("--seeds", type=_run_count, default=1, metavar="N",
                   help="how many runs (seeds) per speed and direction: a count, not a seed list; the seeds are "
                        "numbered from --first-seed (default 1)")
    p.add_argument("--first-seed", type=int, default=0,
                   help="the first seed; every run gets the next one, so no two cases share noise (default 0)")
    p.add_argument("--shared-seeds", action="store_true",
                   help="the same --seeds seeds for every speed and direction (paired comparison)")
    p.add_argument("--sources", default=",".join(("gps", "model-residual", "ins")),
                   help="position sources, comma-separated (default gps,model-residual,ins)")
    p.add_argument("--beta-tol-deg", type=float, default=BETA_TOL_DEG,
                   help=f"direction tolerance, deg (default {BETA_TOL_DEG:g}, the goal)")
    p.add_argument("--speed-tol", type=float, default=SPEED_TOL,
                   help=f"speed tolerance, fraction of the truth (default {SPEED_TOL:g}, the goal)")
    p.add_argument("--config", default=None, help="vehicle TOML (default config/hrc_auv.toml)")
    p.add_argument("--profile", action="append", default=[], help="config profile to layer (repeatable)")
    p.add_argument("--out", default="out/current_sweep", help="output folder (default out/current_sweep)")
    p.add_argument("--no-plot", action="store_true", help="skip current_sweep.png")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


# --------------------------------------------------------------------------------------------------
# One run
# --------------------------------------------------------------------------------------------------


def fly_s3(cfg: Config, speed_mps: float, dir_deg: float, duration_s: float, seed: int) -> Any:
    """S3 with this current and length, one seed, in-process, no estimators: a ``sim.harness.RunResult``."""
    from sim.harness import Harness
    from sim.scenarios import get_scenario

    sc = get_scenario("S3", cfg).with_overrides(duration_s=duration_s, current_speed_mps=speed_mps,
                                                current_dir_deg=dir_deg)
    return Harness(cfg, sc, seed=seed).run()


def run_contents(run: Any, label: str) -> Any:
    """The samples of an in-process run with the fields of a tlog's contents (``drivers.tlog.TlogContents``)."""
    from drivers.tlog import TlogContents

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


def _no_nan(x: Any) -> Any:
    """NaN (a refused source's estimates) as null, so the JSON is strict."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _no_nan(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_no_nan(v) for v in x]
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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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


# --------------------------------------------------------------------------------------------------
# The command
# --------------------------------------------------------------------------------------------------


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    try:
        cfg = load_config(args.config, profiles=args.profile)
    except ConfigError as e:
        raise ToolError(str(e)) from None
    speeds = _floats(args.speeds, "--speeds")
    vmax = cfg.environment.current.max_speed_mps
    for v in speeds:
        if not 0.0 < v <= vmax:
            raise ToolError(f"--speeds: {v:g} m/s is outside (0, {vmax:g}] m/s (environment.current.max_speed_mps)")
    directions = [d % 360.0 for d in _floats(args.directions, "--directions")]
    sources = _sources(args.sources)
    duration = cfg.mission.current_id_duration_s if args.duration_s is None else args.duration_s
    from sim.scenarios import get_scenario

    rudder_from_s = next((t for t, d, _ in get_scenario("S3", cfg).schedule.segments if d != 0.0), 0.0)
    if not rudder_from_s + SETTLE_S < duration <= MAX_DURATION_S:
        raise ToolError(f"--duration-s {duration:g}: allowed ({rudder_from_s + SETTLE_S:g}, {MAX_DURATION_S:g}] s "
                        f"(S3 turns from {rudder_from_s:g} s and the first {SETTLE_S:g} s of the turn are skipped)")
    if args.seeds < 1:
        raise ToolError(f"--seeds {args.seeds}: at least 1")
    if args.first_seed < 0:
        raise ToolError(f"--first-seed {args.first_seed}: must be 0 or more")
    if not 0.0 < args.beta_tol_deg <= 180.0:
        raise ToolError(f"--beta-tol-deg {args.beta_tol_deg:g}: allowed (0, 180]")
    if not 0.0 < args.speed_tol <= 10.0:
        raise ToolError(f"--speed-tol {args.speed_tol:g}: allowed (0, 10] (a fraction of the truth)")
    # One seed draws one GPS error history whatever the current is: with shared seeds the cases of a seed
    # see the same noise, and their errors are one draw rotated and scaled, not independent ones.
    pairs = [(v, d) for v in speeds for d in directions]
    if args.shared_seeds:
        cases = [(v, d, args.first_seed + k) for v, d in pairs for k in range(args.seeds)]
    else:
        cases = [(v, d, args.first_seed + i * args.seeds + k) for i, (v, d) in enumerate(pairs)
                 for k in range(args.seeds)]
    seeds = sorted({s for _, _, s in cases})
    rows: list[SweepRow] = []
    bar = tqdm(cases, desc=f"S3 sweep {duration:g} s", unit="run", disable=args.quiet, file=sys.stderr)
    for v, d, s in bar:
        bar.set_postfix_str(f"V_c {v:g} beta_c {d:g} seed {s}")
        run_ = fly_s3(cfg, v, d, duration, s)
        rows.extend(identify_run(cfg, run_, sources, speed_mps=v, dir_deg=d, seed=s,
                                 beta_tol_deg=args.beta_tol_deg, speed_tol=args.speed_tol))
        del run_
    bar.close()
    summary = summarise(rows)
    w0, w1 = rows[0].window_start_s, rows[0].window_end_s
    head = (f"S3 current sweep: {duration:g} s (rudder {cfg.mission.current_id_rudder_rad:g} rad at "
            f"{cfg.mission.current_id_rpm:g} rpm from {rudder_from_s:g} s; identified over {w0:.0f}-{w1:.0f} s), "
            f"sea state {get_scenario('S3', cfg).sea_state}, seeds {seeds[0]}-{seeds[-1]}, "
            f"GPS {cfg.sensors.gps.horizontal_variance_m2:g} m^2/axis, {100 * cfg.sensors.gps.correlated_fraction:g} % "
            f"over {cfg.sensors.gps.correlation_time_s:g} s; truth = mean water velocity over the window")

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    info = {"duration_s": duration, "window_start_s": w0, "window_end_s": w1, "speeds_mps": speeds,
            "directions_deg": directions, "seeds": seeds, "sources": sources, "beta_tol_deg": args.beta_tol_deg,
            "speed_tol": args.speed_tol, "summary": summary, "rows": [asdict(r) for r in rows]}
    (out / "current_sweep.json").write_text(json.dumps(_no_nan(info), indent=2) + "\n")
    if not args.no_plot:
        write_png(out / "current_sweep.png", rows, speeds,
                  f"S3 sweep, {duration:g} s, seeds {seeds[0]}-{seeds[-1]}: error vs true direction\n"
                  f"(bars: standard errors; grey: {args.beta_tol_deg:g} deg / {100 * args.speed_tol:g} %; "
                  "triangles: off scale)",
                  args.beta_tol_deg, args.speed_tol)
    if args.json:
        print(json.dumps(_no_nan(info)))
    else:
        print(format_table(rows, summary, head, args.beta_tol_deg, args.speed_tol))
        print(f"\noutput: {out}/ (current_sweep.json" + ("" if args.no_plot else ", current_sweep.png") + ")")
    return 0
