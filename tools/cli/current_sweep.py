"""``hrc-auv current-sweep``: the S3 sweep (docs/figures.md), the current identified from each source.

For each current speed ``--speeds``, direction ``--directions`` (one per quadrant by default) and seed,
flies S3 in-process (``sim/harness.py``: 500 rpm, rudder 0.45 rad from 20 s, sea state 2, the sensor model's
sensors; no estimator runs in the loop) for ``--duration-s`` (default ``mission.current_id_duration_s``),
and identifies the current from each ``--sources`` exactly as ``hrc-auv identify-current`` does on a tlog
(``tools.calibration.identify.identify_source`` on the run's samples: same window, first 20 s of the turn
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
import sys
from dataclasses import asdict
from pathlib import Path

from tqdm import tqdm

from sim.scenarios import get_scenario
from tools.analysis.current_sweep import (
    BETA_TOL_DEG,
    MAX_DURATION_S,
    SPEED_TOL,
    SweepRow,
    fly_s3,
    format_table,
    identify_run,
    no_nan,
    summarise,
    write_png,
)
from tools.calibration.identify import SETTLE_S, SOURCES
from tools.cli import ToolError
from tools.cli.args import config_from_args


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


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    speeds = _floats(args.speeds, "--speeds")
    vmax = cfg.environment.current.max_speed_mps
    for v in speeds:
        if not 0.0 < v <= vmax:
            raise ToolError(f"--speeds: {v:g} m/s is outside (0, {vmax:g}] m/s (environment.current.max_speed_mps)")
    directions = [d % 360.0 for d in _floats(args.directions, "--directions")]
    sources = _sources(args.sources)
    duration = cfg.mission.current_id_duration_s if args.duration_s is None else args.duration_s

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
    (out / "current_sweep.json").write_text(json.dumps(no_nan(info), indent=2) + "\n")
    if not args.no_plot:
        write_png(out / "current_sweep.png", rows, speeds,
                  f"S3 sweep, {duration:g} s, seeds {seeds[0]}-{seeds[-1]}: error vs true direction\n"
                  f"(bars: standard errors; grey: {args.beta_tol_deg:g} deg / {100 * args.speed_tol:g} %; "
                  "triangles: off scale)",
                  args.beta_tol_deg, args.speed_tol)
    if args.json:
        print(json.dumps(no_nan(info)))
    else:
        print(format_table(rows, summary, head, args.beta_tol_deg, args.speed_tol))
        print(f"\noutput: {out}/ (current_sweep.json" + ("" if args.no_plot else ", current_sweep.png") + ")")
    return 0
