"""``hrc-auv em-eval``: EM-calibrated against data-sheet Q and R on held-out seeds (docs/figures.md; goal 0.8 or less).

1. Flies the scenario (default S2, the A-to-E mission, closed loop steering on the truth) with each
   ``--train-seeds`` seed and calibrates Q and R by EM on each run, from the same samples a tlog holds
   (``app/nav/calibration_data.py``, ``app/nav/em.py``; as ``hrc-auv calibrate`` does, without the tlog's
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
import math
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from app.config import Config, ConfigError, load_config
from app.config import replace as config_replace
from app.nav.calibration_data import (
    INS_MODES,
    MEASUREMENT_NAMES,
    STATE_NAMES,
    CalibrationDataError,
    EmProblem,
    FilterNoise,
    build_em_problem,
    calibrated_filter,
    filter_noise,
)
from sim.scenarios import SCENARIOS, Scenario, get_scenario
from tools.cli import ToolError
from tools.cli.args import seed_list

GOAL_RATIO = 0.8
# oracle_tune: the noise parameters it scales (nav.noise's; "gps_variance_m2" is nav's) and by how much
ORACLE_KEYS: tuple[str, ...] = ("q_u_mps2_rthz", "q_v_mps2_rthz", "q_r_radps2_rthz", "q_pos_mps_rthz",
                                "q_psi_radps_rthz", "q_vc_mps_rthz", "r_gyro_radps", "r_du_ins_mps", "r_dpos_ins_m",
                                "r_psi_ahrs_rad", "gps_variance_m2")
ORACLE_FACTORS: tuple[float, ...] = (0.1, 0.3, 3.0, 10.0)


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
                   help="INS rows in the EM likelihood (calibration_data; default none)")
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


# --------------------------------------------------------------------------------------------------
# runs


def fly(cfg: Config, sc: Scenario, seed: int) -> Any:
    """One run of the scenario (no estimators inside: they are replayed on its samples afterwards)."""
    from sim.harness import Harness, MissionController

    controller = MissionController(cfg, sc) if sc.schedule is None else None
    return Harness(cfg, sc, seed=seed, controller=controller).run()


def em_problem(cfg: Config, res: Any, ins: str = "none") -> EmProblem:
    sc = res.scenario
    # the filter is told the current identified before the mission: the scenario's (as sim.harness does)
    from sim.harness import strategy_init

    init = strategy_init(sc)
    return build_em_problem(cfg, res.imu, res.commands, res.gps, res.origin, beta_c_rad=init.current_dir(cfg),
                            current_speed_mps=init.current_speed(cfg), ins=ins)  # type: ignore[arg-type]


@dataclass
class Training:
    seed: int
    problem: EmProblem
    result: Any  # EmResult


def calibrate_runs(cfg: Config, runs: list[tuple[int, Any]], *, iterations: int, tolerance: float, full: bool,
                   staged: bool, quiet: bool, ins: str = "none") -> list[Training]:
    from tools.calibrate import run_em

    out = []
    for seed, res in runs:
        try:
            pb = em_problem(cfg, res, ins)
        except CalibrationDataError as e:
            raise ToolError(f"training seed {seed}: {e}") from None
        c = run_em(pb, iterations=iterations, tolerance=tolerance, diagonal=not full, staged=staged, quiet=quiet)
        out.append(Training(seed=seed, problem=pb, result=c.result))
    return out


def pooled(trainings: list[Training]) -> tuple[np.ndarray, np.ndarray]:
    """Mean Q over the runs weighted by their steps, mean R weighted per row by its observations (a row no
    run observed keeps the first run's value, which is its data-sheet value)."""
    w = np.array([t.problem.n_steps for t in trainings], dtype=float)
    Q = np.einsum("k,kij->ij", w / w.sum(), np.stack([t.result.Q for t in trainings]))
    Rs = np.stack([t.result.R for t in trainings])
    obs = np.stack([t.result.n_observed for t in trainings]).astype(float)  # (runs, m)
    wr = np.sqrt(obs[:, :, None] * obs[:, None, :])
    tot = wr.sum(axis=0)
    R = np.where(tot > 0, np.einsum("kij,kij->ij", wr, Rs) / np.where(tot > 0, tot, 1.0), Rs[0])
    return 0.5 * (Q + Q.T), 0.5 * (R + R.T)


def calibrated_noise(trainings: list[Training], Q: np.ndarray, R: np.ndarray) -> FilterNoise:
    """What the filter takes: ``Q`` and the rows of ``R`` EM observed (the others keep the config's values,
    as when the calibration file is loaded)."""
    seen = [i for i, name in enumerate(MEASUREMENT_NAMES) if name in trainings[0].problem.observed_rows()]
    return filter_noise(Q, R[np.ix_(seen, seen)], [MEASUREMENT_NAMES[i] for i in seen])


@dataclass
class SeedResult:
    seed: int
    distance_m: float
    rms_m: dict[str, float] = field(default_factory=dict)  # "<variant>/<gps|nogps>" -> RMS, m

    def ratio(self, gps: str) -> float:
        return self.rms_m[f"em/{gps}"] / self.rms_m[f"data-sheet/{gps}"]


def rms_error(res: Any, x: np.ndarray) -> tuple[float, np.ndarray]:
    return rms_error_ne(x, res.column("north_m"), res.column("east_m"))


def rms_error_ne(x: np.ndarray, north_m: np.ndarray, east_m: np.ndarray) -> tuple[float, np.ndarray]:
    """The RMS horizontal error of the filter states ``x`` (rows of ``NavState``) against the truth, and the error."""
    err = np.hypot(x[:, 3] - north_m, x[:, 4] - east_m)
    return float(np.sqrt(np.mean(err**2))), err


def evaluate(cfg: Config, res: Any, noise: FilterNoise) -> tuple[SeedResult, dict[str, np.ndarray]]:
    from app.nav.mains import MainsFilter, inputs_from_samples
    from sim.harness import strategy_init

    init = strategy_init(res.scenario)
    inp = inputs_from_samples(res.imu, res.commands, res.gps, res.origin)
    out = SeedResult(seed=res.seed, distance_m=res.distance_m)
    errs: dict[str, np.ndarray] = {}
    # EM against the data sheet on the paper's nine-state filter (what EM calibrates); the default filter with
    # the error states (nav.bias_states), data-sheet noise, beside them
    paper = config_replace(cfg, {"nav": {"bias_states": False}})
    errstates = config_replace(cfg, {"nav": {"bias_states": True}})
    for gps, use in (("gps", True), ("nogps", False)):
        for name, f in (("data-sheet", MainsFilter(paper, init, use_gps=use)),
                        ("em", calibrated_filter(paper, init, noise, use_gps=use)),
                        ("error-states", MainsFilter(errstates, init, use_gps=use))):
            b = f.run_batch(inp)
            if not np.all(np.isfinite(b.x[:, 3:5])):
                raise ToolError(f"seed {res.seed}: the {name} filter ({gps}) produced non-finite positions")
            out.rms_m[f"{name}/{gps}"], errs[f"{name}/{gps}"] = rms_error(res, b.x)
    return out, errs


@dataclass(frozen=True)
class Replay:
    """A held-out run as the oracle replays it: the filter's inputs, its start, the truth's positions."""

    seed: int
    inputs: np.ndarray
    init: Any  # StrategyInit
    north_m: np.ndarray
    east_m: np.ndarray

    @classmethod
    def of(cls, res: Any) -> Replay:
        from app.nav.mains import inputs_from_samples
        from sim.harness import strategy_init

        return cls(seed=res.seed, inputs=inputs_from_samples(res.imu, res.commands, res.gps, res.origin),
                   init=strategy_init(res.scenario), north_m=res.column("north_m"), east_m=res.column("east_m"))


@dataclass
class OracleResult:
    factors: dict[str, float]  # per ORACLE_KEYS: the data sheet's value times this
    median_ratio_gps: float  # the tuned filter's RMS over the data sheet's, median over the seeds
    ratio_gps: list[float]  # per seed
    replays: int
    refused: int  # trials whose value a parameter's bounds refuse (skipped)


def _scaled(cfg: Config, factors: dict[str, float]) -> Config:
    """The nine-state filter with its noise scaled (``r_du_ins_mps`` scales the sway increment's too: EM and the
    filter take one std for both)."""
    base = cfg.nav.noise.model_dump()
    nz = {k: base[k] * f for k, f in factors.items() if k != "gps_variance_m2"}
    if "r_du_ins_mps" in factors:
        nz["r_dv_ins_mps"] = base["r_dv_ins_mps"] * factors["r_du_ins_mps"]
    gps = cfg.nav.gps_variance_m2 * factors.get("gps_variance_m2", 1.0)
    return config_replace(cfg, {"nav": {"bias_states": False, "noise": nz, "gps_variance_m2": gps}})


def oracle_tune(cfg: Config, replays: list[Replay], *, keys: tuple[str, ...] = ORACLE_KEYS,
                factors: tuple[float, ...] = ORACLE_FACTORS, passes: int = 2, quiet: bool = True) -> OracleResult:
    """Coordinate descent of the nine-state filter's noise (with GPS) on ``replays``, from the data sheet: each key
    times each factor in turn, kept when the median RMS ratio to the data sheet falls. Tuned on the runs it is
    judged on, so it is a bound no calibration from other runs can beat (the noise is diagonal, as EM's)."""
    from tqdm import tqdm

    from app.nav.mains import MainsFilter

    def rms(fac: dict[str, float]) -> list[float] | None:
        try:
            c = _scaled(cfg, fac)
        except ConfigError:
            return None
        out = []
        for r in replays:
            v, e = rms_error_ne(MainsFilter(c, r.init).run_batch(r.inputs).x, r.north_m, r.east_m)
            out.append(v if np.all(np.isfinite(e)) else math.inf)
        return out

    best = dict.fromkeys(keys, 1.0)
    ref = rms(best)
    if ref is None:  # cannot happen: the data sheet is the config loaded
        raise ToolError("oracle tuning: the data sheet's own noise is refused by the config")
    ref_a = np.array(ref)
    best_ratio, best_per = 1.0, [1.0] * len(replays)
    n, refused = 1, 0
    bar = tqdm(total=passes * len(keys) * len(factors), desc="oracle tuning", unit="trial", disable=quiet or None,
               file=sys.stderr)
    for _ in range(passes):
        for k in keys:
            for m in factors:
                trial = best | {k: best[k] * m}
                got = rms(trial)
                bar.update(1)
                if got is None:
                    refused += 1
                    continue
                n += 1
                per = (np.array(got) / ref_a).tolist()
                ratio = float(np.median(per))
                if ratio < best_ratio - 1e-4:
                    best, best_ratio, best_per = trial, ratio, per
                    bar.set_postfix(ratio=f"{best_ratio:.4f}")
    bar.close()
    return OracleResult(factors=best, median_ratio_gps=best_ratio, ratio_gps=best_per, replays=n * len(replays),
                        refused=refused)


# --------------------------------------------------------------------------------------------------
# output


def table(results: list[SeedResult]) -> str:
    head = (f"{'seed':>6} {'dist km':>8} | {'with GPS: data-sheet':>20} {'EM':>7} {'ratio':>6} | "
            f"{'no GPS: data-sheet':>18} {'EM':>7} {'ratio':>6}")
    lines = [head, "-" * len(head)]
    for r in results:
        lines.append(f"{r.seed:>6} {r.distance_m / 1000:8.2f} | {r.rms_m['data-sheet/gps']:18.2f} m "
                     f"{r.rms_m['em/gps']:5.2f} m {r.ratio('gps'):6.3f} | {r.rms_m['data-sheet/nogps']:16.2f} m "
                     f"{r.rms_m['em/nogps']:5.2f} m {r.ratio('nogps'):6.3f}")
    med_g = float(np.median([r.ratio("gps") for r in results]))
    med_n = float(np.median([r.ratio("nogps") for r in results]))
    lines.append("-" * len(head))
    lines.append(f"{'median':>6} {'':>8} | {'':>28} {med_g:6.3f} | {'':>26} {med_n:6.3f}"
                 f"   (goal {GOAL_RATIO} or less)")
    eg = float(np.median([r.rms_m["error-states/gps"] / r.rms_m["data-sheet/gps"] for r in results]))
    en = float(np.median([r.rms_m["error-states/nogps"] / r.rms_m["data-sheet/nogps"] for r in results]))
    lines.append(f"the default filter with the error states (nav.bias_states), data-sheet noise, over the data-sheet "
                 f"nine-state one: median {eg:.3f} with GPS, {en:.3f} without")
    return "\n".join(lines)


def plot(path: Path, results: list[SeedResult], errs: dict[str, np.ndarray], dt_s: float, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx, cx) = plt.subplots(1, 3, figsize=(16, 4.6))
    seeds = [str(r.seed) for r in results]
    xk = np.arange(len(results))
    for off, (gps, label) in zip((-0.2, 0.2), (("gps", "with GPS"), ("nogps", "no GPS")), strict=True):
        ax.bar(xk + off, [r.ratio(gps) for r in results], width=0.38, label=label)
    ax.axhline(1.0, color="0.3", lw=0.8)
    ax.axhline(GOAL_RATIO, color="tab:red", lw=0.8, ls="--", label=f"goal {GOAL_RATIO}")
    ax.set_xticks(xk, seeds)
    ax.set_xlabel("held-out seed")
    ax.set_ylabel("RMS position error, EM / data sheet")
    ax.legend(fontsize=8)
    ax.grid(True, axis="y", alpha=0.3)
    for axis, gps, label in ((bx, "gps", "with GPS"), (cx, "nogps", "no GPS")):
        for name, color in (("data-sheet", "tab:blue"), ("em", "tab:orange")):
            e = errs[f"{name}/{gps}"]
            axis.plot(np.arange(e.size) * dt_s, e, lw=0.8, color=color,
                      label=f"{name} Q, R (RMS {math.sqrt(float(np.mean(e**2))):.2f} m)")
        axis.set_xlabel("time [s]")
        axis.set_ylabel("horizontal position error [m]")
        axis.set_title(f"seed {results[0].seed}, {label}", fontsize=9)
        axis.legend(fontsize=8)
        axis.grid(True, alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _progress_runs(items: list[int], desc: str, quiet: bool) -> Any:
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit="run", disable=quiet or None, file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    train: list[int] = args.train_seeds
    test: list[int] = args.test_seeds
    both = sorted(set(train) & set(test))
    if both:
        raise ToolError(f"--test-seeds must be held out: {both} also in --train-seeds")
    if not (1 <= args.iterations <= 10000):
        raise ToolError(f"--iterations {args.iterations}: allowed 1..10000")
    try:
        cfg = load_config(args.config, profiles=args.profile)
    except ConfigError as e:
        raise ToolError(str(e)) from None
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
    trainings = calibrate_runs(cfg, runs, iterations=args.iterations, tolerance=args.tolerance, full=args.full,
                               staged=args.staged, quiet=quiet, ins=args.ins)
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
    oracle = oracle_tune(cfg, replays, quiet=quiet) if args.oracle_tune else None
    wall = time.perf_counter() - t0

    out.mkdir(parents=True, exist_ok=True)
    from app.nav.calibration_io import Calibration, write_calibration

    n = len(STATE_NAMES)
    Qv = Q[:n, :n]
    diag = not args.full
    rows = [i for i, name in enumerate(MEASUREMENT_NAMES) if name in trainings[0].problem.observed_rows()]
    Rv = R[np.ix_(rows, rows)]
    cal = Calibration(Q=np.diag(np.diag(Qv)) if diag else Qv, R=np.diag(np.diag(Rv)) if diag else Rv, q_diagonal=diag,
                      r_diagonal=diag, source_log=f"{sc.name} seeds {','.join(map(str, train))} (in-process)",
                      date=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                      iterations=max(t.result.iterations for t in trainings),
                      converged=all(t.result.converged for t in trainings),
                      final_loglik=float(sum(t.result.final_loglik for t in trainings)),
                      mode=("staged" if args.staged else "joint") + (", full" if args.full else ", diagonal")
                      + f", ins {args.ins}",
                      state_names=STATE_NAMES, measurement_names=tuple(MEASUREMENT_NAMES[i] for i in rows))
    write_calibration(out / "calibration.toml", cal)
    med_g = float(np.median([r.ratio("gps") for r in results]))
    med_n = float(np.median([r.ratio("nogps") for r in results]))
    info = {
        "scenario": sc.name, "duration_s": sc.duration_s, "train_seeds": train, "test_seeds": test,
        "mode": cal.mode, "iterations": [t.result.iterations for t in trainings],
        "median_ratio_gps": med_g, "median_ratio_nogps": med_n, "goal_ratio": GOAL_RATIO,
        "seeds": [{"seed": r.seed, "distance_m": r.distance_m, "rms_m": r.rms_m, "ratio_gps": r.ratio("gps"),
                   "ratio_nogps": r.ratio("nogps")} for r in results],
        "q_diag_data_sheet": np.diag(trainings[0].problem.Q0)[:n].tolist(), "q_diag_em": np.diag(Qv).tolist(),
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
