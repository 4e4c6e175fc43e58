"""EM-calibrated against data-sheet Q and R on held-out seeds (``hrc-auv em-eval``): training runs flown
in-process (``fly``) and calibrated by EM (``calibrate_run``), their Q and R pooled (``pooled``,
``calibrated_noise``), and the MA-INS run on held-out seeds with each (``evaluate``): the RMS position error
ratio, with GPS and without. ``oracle_tune`` tunes the nine-state filter's noise on the held-out runs
themselves, the bound no calibration from other runs can beat.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.config import Config, ConfigError
from app.config import replace as config_replace
from app.nav.calibration_data import (
    MEASUREMENT_NAMES,
    STATE_NAMES,
    FilterNoise,
    calibrated_filter,
    filter_noise,
)
from app.nav.calibration_io import Calibration
from app.nav.mains import MainsFilter, inputs_from_samples
from app.nav.offline.em_problem import CalibrationDataError, EmProblem, build_em_problem
from sim.harness import Harness, MissionController, strategy_init
from sim.scenarios import Scenario
from tools.calibration.noise import run_em
from tools.errors import InputError

GOAL_RATIO = 0.8
# oracle_tune: the noise parameters it scales (nav.noise's; "gps_variance_m2" is nav's) and by how much
ORACLE_KEYS: tuple[str, ...] = ("q_u_mps2_rthz", "q_v_mps2_rthz", "q_r_radps2_rthz", "q_pos_mps_rthz",
                                "q_psi_radps_rthz", "q_vc_mps_rthz", "r_gyro_radps", "r_du_ins_mps", "r_dpos_ins_m",
                                "r_psi_ahrs_rad", "gps_variance_m2")
ORACLE_FACTORS: tuple[float, ...] = (0.1, 0.3, 3.0, 10.0)


class EmEvalError(InputError):
    """A training run EM cannot calibrate from, or a filter the evaluation cannot run."""

def fly(cfg: Config, sc: Scenario, seed: int) -> Any:
    """One run of the scenario (no estimators inside: they are replayed on its samples afterwards)."""
    controller = MissionController(cfg, sc) if sc.schedule is None else None
    return Harness(cfg, sc, seed=seed, controller=controller).run()


def em_problem(cfg: Config, res: Any, ins: str = "none") -> EmProblem:
    sc = res.scenario
    # the filter is told the current identified before the mission: the scenario's (as sim.harness does)

    init = strategy_init(sc)
    return build_em_problem(cfg, res.imu, res.commands, res.gps, res.origin, beta_c_rad=init.current_dir(cfg),
                            current_speed_mps=init.current_speed(cfg), ins=ins)  # type: ignore[arg-type]


@dataclass
class Training:
    seed: int
    problem: EmProblem
    result: Any  # EmResult


def calibrate_run(cfg: Config, seed: int, res: Any, *, iterations: int, tolerance: float, full: bool,
                  staged: bool, ins: str = "none", progress: Callable[[Any], None] | None = None) -> Training:
    """EM on one training run (``tools.calibration.noise.run_em``); ``progress``: EM's record per iteration."""
    try:
        pb = em_problem(cfg, res, ins)
    except CalibrationDataError as e:
        raise EmEvalError(f"training seed {seed}: {e}") from None
    c = run_em(pb, iterations=iterations, tolerance=tolerance, diagonal=not full, staged=staged, progress=progress)
    return Training(seed=seed, problem=pb, result=c.result)


def calibrate_runs(cfg: Config, runs: list[tuple[int, Any]], *, iterations: int, tolerance: float, full: bool,
                   staged: bool, ins: str = "none") -> list[Training]:
    """``calibrate_run`` of every (seed, run)."""
    return [calibrate_run(cfg, seed, res, iterations=iterations, tolerance=tolerance, full=full, staged=staged,
                          ins=ins) for seed, res in runs]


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



def pooled_calibration(trainings: list[Training], Q: np.ndarray, R: np.ndarray, *, full: bool, staged: bool,
                       ins: str, source_log: str) -> Calibration:
    """The calibration file of the pooled Q and R (``pooled``): Q over the VDNM's states, R over the rows EM
    observed, diagonal unless ``full``; the EM runs' iterations, convergence and log-likelihood summed."""
    n = len(STATE_NAMES)
    Qv = Q[:n, :n]
    diag = not full
    rows = [i for i, name in enumerate(MEASUREMENT_NAMES) if name in trainings[0].problem.observed_rows()]
    Rv = R[np.ix_(rows, rows)]
    return Calibration(Q=np.diag(np.diag(Qv)) if diag else Qv, R=np.diag(np.diag(Rv)) if diag else Rv,
                       q_diagonal=diag, r_diagonal=diag, source_log=source_log,
                       date=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                       iterations=max(t.result.iterations for t in trainings),
                       converged=all(t.result.converged for t in trainings),
                       final_loglik=float(sum(t.result.final_loglik for t in trainings)),
                       mode=("staged" if staged else "joint") + (", full" if full else ", diagonal") + f", ins {ins}",
                       state_names=STATE_NAMES, measurement_names=tuple(MEASUREMENT_NAMES[i] for i in rows))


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
                raise EmEvalError(f"seed {res.seed}: the {name} filter ({gps}) produced non-finite positions")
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
                factors: tuple[float, ...] = ORACLE_FACTORS, passes: int = 2,
                progress: Callable[[int], None] | None = None,
                on_best: Callable[[float], None] | None = None) -> OracleResult:
    """Coordinate descent of the nine-state filter's noise (with GPS) on ``replays``, from the data sheet: each key
    times each factor in turn, kept when the median RMS ratio to the data sheet falls. Tuned on the runs it is
    judged on, so it is a bound no calibration from other runs can beat (the noise is diagonal, as EM's).
    ``progress(1)`` after each of the ``passes * len(keys) * len(factors)`` trials; ``on_best(ratio)`` at each
    improvement."""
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
        raise EmEvalError("oracle tuning: the data sheet's own noise is refused by the config")
    ref_a = np.array(ref)
    best_ratio, best_per = 1.0, [1.0] * len(replays)
    n, refused = 1, 0
    for _ in range(passes):
        for k in keys:
            for m in factors:
                trial = best | {k: best[k] * m}
                got = rms(trial)
                if progress is not None:
                    progress(1)
                if got is None:
                    refused += 1
                    continue
                n += 1
                per = (np.array(got) / ref_a).tolist()
                ratio = float(np.median(per))
                if ratio < best_ratio - 1e-4:
                    best, best_ratio, best_per = trial, ratio, per
                    if on_best is not None:
                        on_best(best_ratio)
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
    import matplotlib  # the analysis extra, loaded only to plot (and its file backend chosen first)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # (the extra, once its backend is chosen)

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
