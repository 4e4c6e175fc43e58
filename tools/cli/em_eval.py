"""``hrc-auv em-eval``: EM-calibrated against data-sheet Q and R on held-out seeds (docs/figures.md; goal 0.8 or less).

1. Flies the scenario (default S2, the A-to-E mission, closed loop steering on the truth) with each
   ``--train-seeds`` seed and calibrates Q and R by EM on each run, from the same samples a tlog holds
   (``app/nav/offline/em_problem.py``, ``app/nav/offline/em.py``; as ``hrc-auv calibrate`` does, without the tlog's
   float32 round trip). With several training runs the calibration is their mean, each Q weighted by its
   steps and each R row by its observations (em.py fits one run).
2. Flies each ``--test-seeds`` seed (seeds the calibration never saw) and replays its samples through the
   MA-INS twice, with the config's data-sheet Q and R and with the EM ones
   (``calibration_data.calibrated_filter``), with GPS (the filter as configured) and without (dead
   reckoning on the model, the INS and the AHRS, as the paper's MA-INS navigates).
3. Prints, per seed, the RMS horizontal position error against the truth over the run and the ratio EM /
   data sheet, and the median ratio; writes ``em_eval.png``, ``em_eval.json`` and the calibration
   (``calibration.toml``) into ``--out``.
4. With ``--oracle-tune``, what no calibration can beat: the nine-state filter's noise tuned on the held-out
   runs themselves (``oracle_tune``: each of ``ORACLE_KEYS`` scaled by 0.1-10 in turn, a change kept when the
   median RMS ratio with GPS falls, two passes). EM's goal is a ratio against the data sheet; when even this
   cheat stays above it, the data sheet is already near the best that filter can do, and the goal measures the
   data sheet, not EM.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from app.nav.calibration_data import STATE_NAMES
from app.nav.calibration_io import write_calibration
from app.nav.offline.em_problem import INS_MODES
from sim.scenarios import SCENARIOS, get_scenario
from tools.analysis.em_eval import (
    GOAL_RATIO,
    ORACLE_FACTORS,
    ORACLE_KEYS,
    Replay,
    SeedResult,
    calibrate_run,
    calibrated_noise,
    evaluate,
    fly,
    oracle_tune,
    plot,
    pooled,
    pooled_calibration,
    table,
)
from tools.cli import ToolError
from tools.cli.args import config_from_args, seed_list
from tools.cli.progress import Bar, em_bar


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("em-eval", help="EM-calibrated vs data-sheet Q and R on held-out seeds (RMS position ratio)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="S2", help="scenario: " + ", ".join(sorted(SCENARIOS)) + " (default S2)")
    p.add_argument("--train-seeds", type=seed_list, default="1",
                   help="seeds of the calibration runs: ranges and lists, e.g. 1-3 or 1,5 (default 1)")
    p.add_argument("--test-seeds", type=seed_list, default="101-104",
                   help="held-out seeds of the evaluation runs: ranges and lists (default 101-104)")
    p.add_argument("--duration-s", type=float, default=None, help="simulated time per run (default: the scenario's)")
    p.add_argument("--iterations", type=int, default=20, help="EM iterations (default 20)")
    p.add_argument("--tolerance", type=float, default=1e-3, help="EM gain tolerance, nats (default 1e-3)")
    p.add_argument("--full", action="store_true", help="full Q and R (default diagonal)")
    p.add_argument("--staged", action="store_true", help="R with Q fixed, then Q with R fixed (default joint)")
    p.add_argument("--ins", choices=INS_MODES, default="none",
                   help="INS rows in the EM likelihood (em_problem; default none)")
    p.add_argument("--oracle-tune", action="store_true",
                   help="also tune the nine-state filter's noise on the held-out runs themselves (the best any "
                        "calibration could do; about 90 replays per seed)")
    p.add_argument("--config", default=None, help="vehicle TOML (default config/hrc_auv.toml)")
    p.add_argument("--profile", action="append", default=[], help="config profile to layer (repeatable)")
    p.add_argument("--out", default="out/em_eval", help="output folder (default out/em_eval)")
    p.add_argument("--no-plot", action="store_true", help="skip em_eval.png")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def _progress_runs(items: list[int], desc: str, quiet: bool) -> Any:
    return tqdm(items, desc=desc, unit="run", disable=quiet or None, file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    train: list[int] = args.train_seeds
    test: list[int] = args.test_seeds
    both = sorted(set(train) & set(test))
    if both:
        raise ToolError(f"--test-seeds must be held out: {both} also in --train-seeds")
    if not (1 <= args.iterations <= 10000):
        raise ToolError(f"--iterations {args.iterations}: allowed 1..10000")
    cfg = config_from_args(args)
    try:
        sc = get_scenario(args.scenario, cfg)
    except KeyError as e:
        raise ToolError(str(e.args[0])) from None
    if args.duration_s is not None:
        if not (60.0 < args.duration_s <= 24 * 3600.0):
            raise ToolError(f"--duration-s {args.duration_s}: allowed (60, 86400] s")
        sc = replace(sc, duration_s=args.duration_s)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ToolError(f"--out {out}: exists and is not a folder")
    quiet = args.quiet or args.json
    t0 = time.perf_counter()
    runs = [(s, fly(cfg, sc, s)) for s in _progress_runs(train, f"{sc.name} training runs", quiet)]
    trainings = []
    for seed, res in runs:
        with em_bar(args.iterations, args.staged, quiet) as progress:
            trainings.append(calibrate_run(cfg, seed, res, iterations=args.iterations, tolerance=args.tolerance,
                                           full=args.full, staged=args.staged, ins=args.ins, progress=progress))
    del runs
    Q, R = pooled(trainings)
    noise = calibrated_noise(trainings, Q, R)
    results: list[SeedResult] = []
    first_errs: dict[str, np.ndarray] = {}
    replays: list[Replay] = []
    dt = cfg.sim.dt_s
    for s in _progress_runs(test, f"{sc.name} held-out runs", quiet):
        res = fly(cfg, sc, s)
        r, errs = evaluate(cfg, res, noise)
        results.append(r)
        if args.oracle_tune:
            replays.append(Replay.of(res))
        if not first_errs:
            first_errs = errs
    oracle = None
    if args.oracle_tune:
        with Bar(total=2 * len(ORACLE_KEYS) * len(ORACLE_FACTORS), desc="oracle tuning", unit="trial",
                 quiet=quiet) as bar:
            oracle = oracle_tune(cfg, replays, progress=bar, on_best=lambda r: bar.postfix(ratio=f"{r:.4f}"))
    wall = time.perf_counter() - t0

    out.mkdir(parents=True, exist_ok=True)

    cal = pooled_calibration(trainings, Q, R, full=args.full, staged=args.staged, ins=args.ins,
                             source_log=f"{sc.name} seeds {','.join(map(str, train))} (in-process)")
    n = len(STATE_NAMES)
    write_calibration(out / "calibration.toml", cal)
    med_g = float(np.median([r.ratio("gps") for r in results]))
    med_n = float(np.median([r.ratio("nogps") for r in results]))
    info = {
        "scenario": sc.name, "duration_s": sc.duration_s, "train_seeds": train, "test_seeds": test,
        "mode": cal.mode, "iterations": [t.result.iterations for t in trainings],
        "median_ratio_gps": med_g, "median_ratio_nogps": med_n, "goal_ratio": GOAL_RATIO,
        "seeds": [{"seed": r.seed, "distance_m": r.distance_m, "rms_m": r.rms_m, "ratio_gps": r.ratio("gps"),
                   "ratio_nogps": r.ratio("nogps")} for r in results],
        "q_diag_data_sheet": np.diag(trainings[0].problem.Q0)[:n].tolist(), "q_diag_em": np.diag(Q[:n, :n]).tolist(),
        "r_diag_data_sheet": np.diag(trainings[0].problem.R0).tolist(), "r_diag_em": np.diag(R).tolist(),
        "oracle": None if oracle is None else {
            "median_ratio_gps": oracle.median_ratio_gps, "ratio_gps": oracle.ratio_gps, "factors": oracle.factors,
            "replays": oracle.replays, "refused": oracle.refused},
        "wall_s": round(wall, 1),
    }
    (out / "em_eval.json").write_text(json.dumps(info, indent=2) + "\n")
    if not args.no_plot:
        plot(out / "em_eval.png", results, first_errs, dt,
             f"{sc.name}: EM ({cal.mode}, trained on seeds {','.join(map(str, train))}) vs data-sheet Q, R: "
             f"median ratio {med_g:.3f} with GPS, {med_n:.3f} without (goal {GOAL_RATIO})")
    if args.json:
        print(json.dumps(info))
        return 0
    print(f"{sc.name} ({sc.duration_s:.0f} s per run): EM {cal.mode}, trained on seeds {train}, "
          f"tested on {test}; {wall:.0f} s")
    print(table(results))
    if oracle is not None:
        print(f"oracle: the nine-state filter's noise tuned on these held-out runs themselves ({len(ORACLE_KEYS)} "
              f"parameters, each x{min(ORACLE_FACTORS):g}..x{max(ORACLE_FACTORS):g} in turn, two passes, "
              f"{oracle.replays} replays): median ratio {oracle.median_ratio_gps:.3f} with GPS (per seed "
              + ", ".join(f"{v:.3f}" for v in oracle.ratio_gps) + f"); EM {med_g:.3f}; goal {GOAL_RATIO}")
        print("  factors on the data sheet: " + ", ".join(f"{k} x{v:g}" for k, v in oracle.factors.items() if v != 1))
    print(f"wrote {out}/ (calibration.toml, em_eval.json" + ("" if args.no_plot else ", em_eval.png") + ")")
    return 0
