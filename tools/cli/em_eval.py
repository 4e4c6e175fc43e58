"""``hrc-auv em-eval``: EM-calibrated against data-sheet Q and R, and against the oracle, on held-out seeds
(docs/figures.md).

1. Flies the scenario (default S2, the A-to-E mission, closed loop steering on the truth) with each
   ``--train-seeds`` seed and calibrates by EM on each run, from the same samples a tlog holds
   (``app/nav/offline/em_problem.py``, ``app/nav/offline/em.py``; as ``hrc-auv calibrate`` does, without the tlog's
   float32 round trip), twice: the 13-state model the vehicle flies (white Q and R and the error states'
   Gauss-Markov parameters: the default filter, "13") and the paper's nine-state model ("9"). With several
   training runs the calibration is their mean, each Q weighted by its steps and each R row by its observations.
2. Flies each ``--test-seeds`` seed (seeds the calibration never saw) and replays its samples through the
   MA-INS: both filters with the config's data sheet and with their EM calibration
   (``calibration_data.calibrated_filter``), with GPS (the filter as configured) and without (dead
   reckoning on the model, the INS and the AHRS, as the paper's MA-INS navigates). ``--curve true`` corrects
   the AHRS by the simulator's own deviation curve first (training and held-out runs; the filters told so).
3. Prints, per seed, the RMS horizontal position error against the truth of each, the goals' ratios (medians of
   the per-seed ratios) and the position NEES with GPS against its 95 % band; writes ``em_eval.png``,
   ``em_eval.json`` and the calibrations (``calibration.toml``: the 13-state one with the times held, as
   ``hrc-auv calibrate`` writes it by default; ``calibration_times_learnt.toml``; ``calibration_nine_state.toml``)
   into ``--out``.
4. With ``--oracle-tune``, what no calibration can beat: the default filter's noise and its error states'
   parameters tuned on the held-out runs themselves (``oracle_tune``: each of ``ORACLE_KEYS`` and
   ``ORACLE_GM_KEYS`` scaled by 0.1-10 in turn, a change kept when the median RMS ratio with GPS falls,
   ``--oracle-passes`` passes). The goal (docs/figures.md): the default filter EM-calibrated within 1.02x of it.
"""

from __future__ import annotations

import argparse
import dataclasses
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
    CURVES,
    GOAL_ORACLE,
    ORACLE_FACTORS,
    ORACLE_GM_KEYS,
    ORACLE_KEYS,
    Replay,
    SeedResult,
    calibrate_run,
    calibrated_noise,
    evaluate,
    fly,
    heading_std_key,
    oracle_tune,
    plot,
    pooled,
    pooled_calibration,
    summary,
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
    p.add_argument("--full", action="store_true", help="refused: the error states' M-step needs a diagonal Q")
    p.add_argument("--staged", action="store_true", help="R with Q fixed, then Q with R fixed (default joint)")
    p.add_argument("--ins", choices=INS_MODES, default="none",
                   help="INS rows in the EM likelihood (em_problem; default none)")
    p.add_argument("--oracle-tune", action="store_true",
                   help="also tune the nine-state filter's noise on the held-out runs themselves (the best any "
                        "calibration could do; about 90 replays per seed)")
    p.add_argument("--oracle-passes", type=int, default=2, help="the oracle's passes over its parameters (default 2)")
    p.add_argument("--curve", choices=CURVES, default="none",
                   help="none: the AHRS as it reads (no deviation curve learnt, the default); true: corrected by the "
                        "simulator's own curve in training and held-out runs (a curve learnt without error)")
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
    if not (1 <= args.oracle_passes <= 10):
        raise ToolError(f"--oracle-passes {args.oracle_passes}: allowed 1..10")
    if args.full:
        raise ToolError("--full: the error states' Gauss-Markov M-step needs a diagonal Q")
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
    # the 13-state model, all four Gauss-Markov parameters learnt or the times held; the paper's nine
    models: dict[str, list[Any]] = {"em-default": [], "em-default-held": [], "em": []}
    em_wall: dict[str, float] = {}
    for key, es, learn in (("em-default", True, True), ("em-default-held", True, False), ("em", False, True)):
        t1 = time.perf_counter()
        for seed, res in runs:
            with em_bar(args.iterations, args.staged, quiet) as progress:
                models[key].append(calibrate_run(cfg, seed, res, iterations=args.iterations,
                                                 tolerance=args.tolerance, full=False, staged=args.staged,
                                                 ins=args.ins, progress=progress, error_states=es, curve=args.curve,
                                                 learn_times=learn))
        em_wall[key] = time.perf_counter() - t1
    del runs
    pooled_qr = {k: pooled(t) for k, t in models.items()}
    noises = {k: calibrated_noise(models[k], *pooled_qr[k]) for k in models}
    results: list[SeedResult] = []
    first_errs: dict[str, np.ndarray] = {}
    replays: list[Replay] = []
    dt = cfg.sim.dt_s
    for s in _progress_runs(test, f"{sc.name} held-out runs", quiet):
        res = fly(cfg, sc, s)
        r, errs = evaluate(cfg, res, noises, args.curve)
        results.append(r)
        if args.oracle_tune:
            replays.append(Replay.of(res, args.curve))
        if not first_errs:
            first_errs = errs
    oracle = None
    if args.oracle_tune:
        keys = ORACLE_KEYS + ORACLE_GM_KEYS
        with Bar(total=args.oracle_passes * len(keys) * len(ORACLE_FACTORS), desc="oracle tuning", unit="trial",
                 quiet=quiet) as bar:
            oracle = oracle_tune(cfg, replays, keys=keys, passes=args.oracle_passes, bias_states=True, progress=bar,
                                 on_best=lambda r: bar.postfix(ratio=f"{r:.4f}"))
    wall = time.perf_counter() - t0

    out.mkdir(parents=True, exist_ok=True)
    src = f"{sc.name} seeds {','.join(map(str, train))} (in-process, curve {args.curve})"
    cals = {k: pooled_calibration(models[k], *pooled_qr[k], full=False, staged=args.staged, ins=args.ins,
                                  source_log=src) for k in models}
    # calibration.toml as hrc-auv calibrate writes it by default (the times held); the one with them learnt beside
    write_calibration(out / "calibration.toml", cals["em-default-held"])
    write_calibration(out / "calibration_times_learnt.toml", cals["em-default"])
    write_calibration(out / "calibration_nine_state.toml", cals["em"])
    n = len(STATE_NAMES)
    m = summary(results, oracle)
    info = {
        "scenario": sc.name, "duration_s": sc.duration_s, "train_seeds": train, "test_seeds": test, "curve": args.curve,
        "mode": cals["em-default"].mode,
        "iterations": {k: [t.result.iterations for t in v] for k, v in models.items()},
        "em_seconds_per_iteration": {k: em_wall[k] / max(1, sum(t.result.iterations for t in v))
                                     for k, v in models.items()},
        "loglik_history": {k: [list(t.result.loglik_history) for t in v] for k, v in models.items()},
        "summary": m, "goal_oracle": GOAL_ORACLE,
        "seeds": [{"seed": r.seed, "distance_m": r.distance_m, "rms_m": r.rms_m} for r in results],
        "error_states_em": dataclasses.asdict(noises["em-default"].error_states),  # type: ignore[arg-type]
        "q_diag_data_sheet": np.diag(models["em-default"][0].problem.Q0).tolist(),
        "q_diag_em_default": np.diag(pooled_qr["em-default"][0]).tolist(),
        "error_states_em_times_held": dataclasses.asdict(noises["em-default-held"].error_states),  # type: ignore[arg-type]
        "q_diag_em_nine": np.diag(pooled_qr["em"][0][:n, :n]).tolist(),
        "r_diag_data_sheet": np.diag(models["em-default"][0].problem.R0).tolist(),
        "r_diag_em_default": np.diag(pooled_qr["em-default"][1]).tolist(),
        "r_diag_em_nine": np.diag(pooled_qr["em"][1]).tolist(),
        "oracle": None if oracle is None else {
            "median_ratio_gps": oracle.median_ratio_gps, "ratio_gps": oracle.ratio_gps, "rms_gps_m": oracle.rms_gps_m,
            "factors": oracle.factors, "replays": oracle.replays, "refused": oracle.refused},
        "wall_s": round(wall, 1),
    }
    (out / "em_eval.json").write_text(json.dumps(info, indent=2) + "\n")
    if not args.no_plot:
        plot(out / "em_eval.png", results, first_errs, dt,
             f"{sc.name}: EM (trained on seeds {','.join(map(str, train))}, curve {args.curve}) vs data-sheet Q, R "
             f"(nine-state filter)")
    if args.json:
        print(json.dumps(info))
        return 0
    print(f"{sc.name} ({sc.duration_s:.0f} s per run, curve {args.curve}): EM {cals['em-default'].mode}, trained on "
          f"seeds {train}, tested on {test}; {wall:.0f} s; EM "
          + ", ".join(f"{k} {v:.2f} s per iteration" for k, v in info["em_seconds_per_iteration"].items()))
    for key in ("em-default", "em-default-held"):
        es = noises[key].error_states
        assert es is not None
        how = "times held" if key.endswith("held") else "all learnt"
        print(f"EM's error states ({how}): heading {es.heading_bias_std_deg:.3g} deg over "
              f"{es.heading_bias_time_s:.4g} s "
              f"({heading_std_key(es.heading_curve)}), GPS {es.gps_correlated_fraction:.3f} of "
              f"{es.gps_variance_m2:.4g} m^2 over {es.gps_correlation_time_s:.4g} s"
              + (f"; bounds: {'; '.join(es.bounds)}" if es.bounds else "; no bound binds"))
    print(table(results, oracle))
    if oracle is not None:
        print(f"oracle: the default filter's noise and error states tuned on these held-out runs themselves "
              f"({len(ORACLE_KEYS) + len(ORACLE_GM_KEYS)} parameters, each x{min(ORACLE_FACTORS):g}.."
              f"x{max(ORACLE_FACTORS):g} in turn, {args.oracle_passes} passes, {oracle.replays} replays, "
              f"{oracle.refused} refused by the bounds)")
        print("  factors on the data sheet: " + ", ".join(f"{k} x{v:g}" for k, v in oracle.factors.items() if v != 1))
    print(f"wrote {out}/ (calibration.toml, calibration_times_learnt.toml, calibration_nine_state.toml, em_eval.json"
          + ("" if args.no_plot else ", em_eval.png") + ")")
    return 0
