"""EM-calibrated against data-sheet Q and R on held-out seeds (``hrc-auv em-eval``): training runs flown
in-process (``fly``) and calibrated by EM (``calibrate_run``), their Q and R pooled (``pooled``,
``calibrated_noise``), and the MA-INS run on held-out seeds with each (``evaluate``): the RMS position error
ratio, with GPS and without. EM calibrates either the paper's nine-state model or the 13-state one the vehicle
flies (``error_states``: its white Q and R and its error states' Gauss-Markov parameters). ``oracle_tune`` tunes
a filter's noise (and, for the default filter, its error states' parameters) on the held-out runs themselves, the
bound no calibration from other runs can beat. ``curve="true"``: the AHRS samples corrected by the simulator's
own deviation curve (a curve learnt perfectly) in training and held-out runs alike, and the filters told so.
"""

from __future__ import annotations

import dataclasses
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
from app.nav.calibration_io import Calibration, ErrorStates
from app.nav.heading_cal import DeviationCurve, correct_imu
from app.nav.mains import MainsFilter, inputs_from_samples
from app.nav.metrics import nees_band, position_nees
from app.nav.offline.em_problem import CalibrationDataError, EmProblem, build_em_problem, error_states_from_result
from sim.harness import Harness, MissionController, strategy_init
from sim.scenarios import Scenario
from tools.calibration.noise import run_em
from tools.errors import InputError

GOAL_RATIO = 0.8
GOAL_ORACLE = 1.02  # the default filter EM-calibrated against the same filter oracle-tuned (docs/figures.md)
CURVES: tuple[str, ...] = ("none", "true")
NEES_EVERY = 100  # NEES sampled every this many steps (1 s) for the band over the seeds
# oracle_tune: the noise parameters it scales (nav.noise's; "gps_variance_m2" is nav's) and by how much
ORACLE_KEYS: tuple[str, ...] = ("q_u_mps2_rthz", "q_v_mps2_rthz", "q_r_radps2_rthz", "q_pos_mps_rthz",
                                "q_psi_radps_rthz", "q_vc_mps_rthz", "r_gyro_radps", "r_du_ins_mps", "r_dpos_ins_m",
                                "r_psi_ahrs_rad", "gps_variance_m2")
ORACLE_FACTORS: tuple[float, ...] = (0.1, 0.3, 3.0, 10.0)
# the default filter's error states (nav's): tuned as well when the oracle tunes that filter; the heading std's
# key is the case's (``heading_std_key``)
ORACLE_GM_KEYS: tuple[str, ...] = ("heading_bias_std", "heading_bias_time_s", "gps_correlated_fraction",
                                   "gps_correlation_time_s")


class EmEvalError(InputError):
    """A training run EM cannot calibrate from, or a filter the evaluation cannot run."""

def fly(cfg: Config, sc: Scenario, seed: int) -> Any:
    """One run of the scenario (no estimators inside: they are replayed on its samples afterwards)."""
    controller = MissionController(cfg, sc) if sc.schedule is None else None
    return Harness(cfg, sc, seed=seed, controller=controller).run()


def heading_std_key(heading_calibrated: bool) -> str:
    return "heading_bias_std_deg" if heading_calibrated else "heading_bias_uncalibrated_std_deg"


def samples(res: Any, curve: str = "none") -> tuple[list[Any], bool]:
    """The run's AHRS samples as the filter gets them, and whether a learnt curve corrects them: raw
    (``curve="none"``), or corrected by the simulator's own curve (``"true"``: a curve learnt without error)."""
    if curve == "none":
        return list(res.imu), False
    if curve != "true":
        raise EmEvalError(f"curve {curve!r}: expected one of {', '.join(CURVES)}")
    c = DeviationCurve(coeffs_rad=tuple(float(v) for v in res.deviation_coeffs_rad),  # type: ignore[arg-type]
                       se_rad=(0.0,) * 5, identified=(True,) * 5)
    return [correct_imu(s, c) for s in res.imu], True


def em_problem(cfg: Config, res: Any, ins: str = "none", *, error_states: bool | None = None,
               curve: str = "none", learn_times: bool = True) -> EmProblem:
    sc = res.scenario
    # the filter is told the current identified before the mission: the scenario's (as sim.harness does)

    init = strategy_init(sc)
    imu, calibrated = samples(res, curve)
    return build_em_problem(cfg, imu, res.commands, res.gps, res.origin, beta_c_rad=init.current_dir(cfg),
                            current_speed_mps=init.current_speed(cfg), ins=ins,  # type: ignore[arg-type]
                            error_states=error_states, heading_calibrated=calibrated, learn_times=learn_times)


@dataclass
class Training:
    seed: int
    problem: EmProblem
    result: Any  # EmResult


def calibrate_run(cfg: Config, seed: int, res: Any, *, iterations: int, tolerance: float, full: bool,
                  staged: bool, ins: str = "none", progress: Callable[[Any], None] | None = None,
                  error_states: bool | None = None, curve: str = "none", learn_times: bool = True) -> Training:
    """EM on one training run (``tools.calibration.noise.run_em``); ``progress``: EM's record per iteration;
    ``error_states``: the 13-state model (default ``nav.bias_states``) or the nine-state one."""
    try:
        pb = em_problem(cfg, res, ins, error_states=error_states, curve=curve, learn_times=learn_times)
    except CalibrationDataError as e:
        raise EmEvalError(f"training seed {seed}: {e}") from None
    c = run_em(pb, iterations=iterations, tolerance=tolerance, diagonal=not full, staged=staged, progress=progress)
    return Training(seed=seed, problem=pb, result=c.result)


def calibrate_runs(cfg: Config, runs: list[tuple[int, Any]], *, iterations: int, tolerance: float, full: bool,
                   staged: bool, ins: str = "none", error_states: bool | None = None,
                   curve: str = "none") -> list[Training]:
    """``calibrate_run`` of every (seed, run)."""
    return [calibrate_run(cfg, seed, res, iterations=iterations, tolerance=tolerance, full=full, staged=staged,
                          ins=ins, error_states=error_states, curve=curve) for seed, res in runs]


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


def pooled_error_states(trainings: list[Training], R: np.ndarray) -> ErrorStates | None:
    """The error states' parameters of the runs pooled as their Q is (``phi`` and ``q`` weighted by the steps),
    with the pooled GPS white variance; None for the nine-state model."""
    pb = trainings[0].problem
    if not pb.error_states:
        return None
    w = np.array([t.problem.n_steps for t in trainings], dtype=float)
    w /= w.sum()
    gms = []
    for k, g in enumerate(trainings[0].result.gauss_markov):
        phi = float(sum(wi * t.result.gauss_markov[k].phi for wi, t in zip(w, trainings, strict=True)))
        q = float(sum(wi * t.result.gauss_markov[k].q for wi, t in zip(w, trainings, strict=True)))
        bound = "; ".join(sorted({t.result.gauss_markov[k].bound for t in trainings} - {""}))
        gms.append(dataclasses.replace(g, phi=phi, q=q, bound=bound))
    return error_states_from_result(dataclasses.replace(trainings[0].result, R=R, gauss_markov=tuple(gms)), pb)


def calibrated_noise(trainings: list[Training], Q: np.ndarray, R: np.ndarray) -> FilterNoise:
    """What the filter takes: ``Q`` and the rows of ``R`` EM observed (the others keep the config's values,
    as when the calibration file is loaded), and the error states' parameters when EM learnt them."""
    seen = [i for i, name in enumerate(MEASUREMENT_NAMES) if name in trainings[0].problem.observed_rows()]
    return filter_noise(Q, R[np.ix_(seen, seen)], [MEASUREMENT_NAMES[i] for i in seen],
                        error_states=pooled_error_states(trainings, R))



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
                       mode=("staged" if staged else "joint") + (", full" if full else ", diagonal") + f", ins {ins}"
                       + (", error states" if trainings[0].problem.error_states else ", nine states"),
                       state_names=STATE_NAMES, measurement_names=tuple(MEASUREMENT_NAMES[i] for i in rows),
                       error_states=pooled_error_states(trainings, R))


@dataclass
class SeedResult:
    seed: int
    distance_m: float
    rms_m: dict[str, float] = field(default_factory=dict)  # "<variant>/<gps|nogps>" -> RMS, m
    nees: dict[str, np.ndarray] = field(default_factory=dict, repr=False)  # "<variant>/gps" -> every NEES_EVERY

    def ratio(self, gps: str, variant: str = "em", against: str = "data-sheet") -> float:
        return self.rms_m[f"{variant}/{gps}"] / self.rms_m[f"{against}/{gps}"]


def rms_error(res: Any, x: np.ndarray) -> tuple[float, np.ndarray]:
    return rms_error_ne(x, res.column("north_m"), res.column("east_m"))


def rms_error_ne(x: np.ndarray, north_m: np.ndarray, east_m: np.ndarray) -> tuple[float, np.ndarray]:
    """The RMS horizontal error of the filter states ``x`` (rows of ``NavState``) against the truth, and the error."""
    err = np.hypot(x[:, 3] - north_m, x[:, 4] - east_m)
    return float(np.sqrt(np.mean(err**2))), err


def evaluate(cfg: Config, res: Any, noise: FilterNoise | dict[str, FilterNoise], curve: str = "none",
             extra: dict[str, Config] | None = None) -> tuple[SeedResult, dict[str, np.ndarray]]:
    """Replay a held-out run through the data-sheet filters, nine-state (``data-sheet``) and default
    (``error-states``, nav.bias_states), and through one filter per calibration in ``noise`` (a ``FilterNoise``
    is ``{"em": noise}``; a calibration of the 13-state model flies the error states, one of the nine-state model
    the paper's filter: ``FilterNoise.config``) and per config in ``extra`` (e.g. the oracle's), with GPS and
    without: the RMS horizontal position error of each, and with GPS its position NEES every ``NEES_EVERY``
    steps."""
    imu, calibrated = samples(res, curve)
    init = dataclasses.replace(strategy_init(res.scenario), heading_calibrated=calibrated)
    inp = inputs_from_samples(imu, res.commands, res.gps, res.origin)
    out = SeedResult(seed=res.seed, distance_m=res.distance_m)
    errs: dict[str, np.ndarray] = {}
    noises = {"em": noise} if isinstance(noise, FilterNoise) else dict(noise)
    paper = config_replace(cfg, {"nav": {"bias_states": False}})
    errstates = config_replace(cfg, {"nav": {"bias_states": True}})
    for gps, use in (("gps", True), ("nogps", False)):
        filters = [("data-sheet", MainsFilter(paper, init, use_gps=use)),
                   ("error-states", MainsFilter(errstates, init, use_gps=use))]
        filters += [(name, calibrated_filter(cfg, init, nz, use_gps=use)) for name, nz in noises.items()]
        filters += [(name, MainsFilter(c, init, use_gps=use)) for name, c in (extra or {}).items()]
        for name, f in filters:
            b = f.run_batch(inp)
            if not np.all(np.isfinite(b.x[:, 3:5])):
                raise EmEvalError(f"seed {res.seed}: the {name} filter ({gps}) produced non-finite positions")
            out.rms_m[f"{name}/{gps}"], errs[f"{name}/{gps}"] = rms_error(res, b.x)
            if use:
                k = slice(None, None, NEES_EVERY)
                out.nees[f"{name}/{gps}"] = position_nees(b.x[k, 3], b.x[k, 4], res.column("north_m")[k],
                                                          res.column("east_m")[k], b.p_diag[k, 3], b.p_diag[k, 4],
                                                          b.p_ne[k])
    return out, errs


def nees_inside(results: list[SeedResult], variant: str) -> dict[str, float]:
    """The position NEES with GPS averaged over the seeds at each sampled time against the 95 % band of that
    average (2 degrees of freedom, as many runs as seeds): the share of time inside, below and above, the mean."""
    rows = [r.nees[f"{variant}/gps"] for r in results]
    n = min(a.size for a in rows)
    a = np.vstack([r[:n] for r in rows])
    ok = np.all(np.isfinite(a), axis=0)
    avg = np.mean(a[:, ok], axis=0)
    lo, hi = nees_band(2, a.shape[0])
    return {"band_lo": lo, "band_hi": hi, "mean": float(np.mean(avg)),
            "inside": float(np.mean((avg >= lo) & (avg <= hi))), "below": float(np.mean(avg < lo)),
            "above": float(np.mean(avg > hi))}


@dataclass(frozen=True)
class Replay:
    """A held-out run as the oracle replays it: the filter's inputs, its start, the truth's positions."""

    seed: int
    inputs: np.ndarray
    init: Any  # StrategyInit
    north_m: np.ndarray
    east_m: np.ndarray

    @classmethod
    def of(cls, res: Any, curve: str = "none") -> Replay:
        imu, calibrated = samples(res, curve)
        return cls(seed=res.seed, inputs=inputs_from_samples(imu, res.commands, res.gps, res.origin),
                   init=dataclasses.replace(strategy_init(res.scenario), heading_calibrated=calibrated),
                   north_m=res.column("north_m"), east_m=res.column("east_m"))


@dataclass
class OracleResult:
    factors: dict[str, float]  # per ORACLE_KEYS: the data sheet's value times this
    median_ratio_gps: float  # the tuned filter's RMS over the data sheet's, median over the seeds
    ratio_gps: list[float]  # per seed
    replays: int
    refused: int  # trials whose value a parameter's bounds refuse (skipped)
    rms_gps_m: list[float] = field(default_factory=list)  # per seed: the tuned filter's RMS
    config: Config | None = None  # the tuned filter's


def _scaled(cfg: Config, factors: dict[str, float], *, bias_states: bool = False,
            heading_calibrated: bool = False) -> Config:
    """The nine-state filter (or with ``bias_states`` the default one) with its noise scaled (``r_du_ins_mps``
    scales the sway increment's too: EM and the filter take one std for both; ``heading_bias_std`` the heading
    error's std of the case, ``heading_std_key``)."""
    base = cfg.nav.noise.model_dump()
    nav = cfg.nav.model_dump()
    nz = {k: base[k] * f for k, f in factors.items() if k in base}
    if "r_du_ins_mps" in factors:
        nz["r_dv_ins_mps"] = base["r_dv_ins_mps"] * factors["r_du_ins_mps"]
    gps = cfg.nav.gps_variance_m2 * factors.get("gps_variance_m2", 1.0)
    out: dict[str, Any] = {"bias_states": bias_states, "noise": nz, "gps_variance_m2": gps}
    for k, f in factors.items():
        key = heading_std_key(heading_calibrated) if k == "heading_bias_std" else k
        if k in ORACLE_GM_KEYS:
            out[key] = nav[key] * f
    return config_replace(cfg, {"nav": out})


def oracle_tune(cfg: Config, replays: list[Replay], *, keys: tuple[str, ...] = ORACLE_KEYS,
                factors: tuple[float, ...] = ORACLE_FACTORS, passes: int = 2,
                progress: Callable[[int], None] | None = None,
                on_best: Callable[[float], None] | None = None, bias_states: bool = False) -> OracleResult:
    """Coordinate descent of the nine-state filter's noise (with GPS) on ``replays``, from the data sheet: each key
    times each factor in turn, kept when the median RMS ratio to the data sheet falls. Tuned on the runs it is
    judged on, so it is a bound no calibration from other runs can beat (the noise is diagonal, as EM's).
    ``progress(1)`` after each of the ``passes * len(keys) * len(factors)`` trials; ``on_best(ratio)`` at each
    improvement. ``bias_states``: tune the default filter (the error states on; add ``ORACLE_GM_KEYS`` to
    ``keys`` to tune their parameters too) instead of the nine-state one."""
    cal = bool(replays[0].init.heading_calibrated)

    def rms(fac: dict[str, float]) -> list[float] | None:
        try:
            c = _scaled(cfg, fac, bias_states=bias_states, heading_calibrated=cal)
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
                        refused=refused, rms_gps_m=[p * r for p, r in zip(best_per, ref, strict=True)],
                        config=_scaled(cfg, best, bias_states=bias_states, heading_calibrated=cal))


# --------------------------------------------------------------------------------------------------
# output


VARIANTS: tuple[tuple[str, str], ...] = (("data-sheet", "9 sheet"), ("em", "9 EM"), ("error-states", "13 sheet"),
                                         ("em-default", "13 EM"), ("em-default-held", "13 EMh"))
# the default filter EM-calibrated: all four Gauss-Markov parameters learnt, or the times held (stds learnt)
DEFAULT_EM: tuple[tuple[str, str], ...] = (("em-default", "13 EM"), ("em-default-held", "13 EMh"))


def summary(results: list[SeedResult], oracle: OracleResult | None) -> dict[str, Any]:
    """The goals' figures: medians over the seeds of the per-seed ratios, and the NEES of the default filter
    EM-calibrated (and of the data-sheet one) with GPS."""
    med: dict[str, Any] = {}
    for gps in ("gps", "nogps"):
        med[f"nine_em_over_sheet/{gps}"] = float(np.median([r.ratio(gps) for r in results]))
        med[f"default_sheet_over_nine_sheet/{gps}"] = float(np.median([r.ratio(gps, "error-states")
                                                                      for r in results]))
        for v, _ in DEFAULT_EM:
            med[f"{v}_over_sheet/{gps}"] = float(np.median([r.ratio(gps, v, "error-states") for r in results]))
            med[f"{v}_over_nine_em/{gps}"] = float(np.median([r.ratio(gps, v, "em") for r in results]))
    if oracle is not None:
        med["oracle_over_sheet/gps"] = oracle.median_ratio_gps
        med["oracle_over_nine_em/gps"] = float(np.median([o / r.rms_m["em/gps"]
                                                          for r, o in zip(results, oracle.rms_gps_m, strict=True)]))
        for v, _ in DEFAULT_EM:
            per = [r.rms_m[f"{v}/gps"] / o for r, o in zip(results, oracle.rms_gps_m, strict=True)]
            med[f"{v}_over_oracle/gps"] = float(np.median(per))
            med[f"{v}_over_oracle_per_seed"] = per
    for v in ("em-default", "em-default-held", "error-states", "em", "data-sheet"):
        med[f"nees/{v}"] = nees_inside(results, v)
    return med


def table(results: list[SeedResult], oracle: OracleResult | None = None) -> str:
    """Per seed the RMS position error of each filter, with GPS (and the oracle's) and without; then the goals."""
    cols = "".join(f" {lab:>9}" for _, lab in VARIANTS)
    head = f"{'seed':>6} {'dist km':>8} | with GPS, m:{cols}{' oracle':>9} | no GPS, m:{cols}"
    lines = [head, "-" * len(head)]
    for k, r in enumerate(results):
        g = "".join(f" {r.rms_m[f'{v}/gps']:9.2f}" for v, _ in VARIANTS)
        o = f" {oracle.rms_gps_m[k]:8.2f}" if oracle is not None else f" {'-':>8}"
        n = "".join(f" {r.rms_m[f'{v}/nogps']:9.2f}" for v, _ in VARIANTS)
        lines.append(f"{r.seed:>6} {r.distance_m / 1000:8.2f} | {'':>12}{g}{o} | {'':>10}{n}")
    m = summary(results, oracle)
    lines.append("-" * len(head))
    lines.append("medians over the seeds of the per-seed ratios (9: the paper's nine-state filter; 13: the default "
                 "filter with the error states; sheet: the config's data sheet; EM: calibrated on the training runs)")
    lines.append("  (13 EM: all four Gauss-Markov parameters learnt; 13 EMh: the correlation times held at the "
                 "config's)")
    if oracle is not None:
        lines.append(f"  the oracle (13, tuned on these runs) / 13 sheet, with GPS: {m['oracle_over_sheet/gps']:.3f}; "
                     f"the oracle / 9 EM {m['oracle_over_nine_em/gps']:.3f}")
        for v, lab in DEFAULT_EM:
            per = ", ".join(f"{x:.3f}" for x in m[f"{v}_over_oracle_per_seed"])
            ok = m[f"{v}_over_oracle/gps"] <= GOAL_ORACLE
            lines.append(f"  {lab} / the oracle, with GPS: {m[f'{v}_over_oracle/gps']:.3f} (per seed {per}; goal "
                         f"{GOAL_ORACLE} or less: {'met' if ok else 'MISSED'})")
    for gps, label in (("gps", "with GPS"), ("nogps", "no GPS")):
        for v, lab in DEFAULT_EM:
            x = m[f"{v}_over_nine_em/{gps}"]
            lines.append(f"  {lab} / 9 EM, {label}: {x:.3f} (goal 1 or less: {'met' if x <= 1.0 else 'MISSED'}); "
                         f"{lab} / 13 sheet {m[f'{v}_over_sheet/{gps}']:.3f}")
        lines.append(f"  9 EM / 9 sheet, {label}: {m[f'nine_em_over_sheet/{gps}']:.3f} (the old goal {GOAL_RATIO}); "
                     f"13 sheet / 9 sheet {m[f'default_sheet_over_nine_sheet/{gps}']:.3f}")
    for v, lab in (*DEFAULT_EM, ("error-states", "13 sheet"), ("em", "9 EM"), ("data-sheet", "9 sheet")):
        ne = m[f"nees/{v}"]
        lines.append(f"  position NEES with GPS, {lab}: mean over the seeds {ne['mean']:.2f}, inside its 95 % band "
                     f"[{ne['band_lo']:.2f}, {ne['band_hi']:.2f}] {100 * ne['inside']:.0f} % of the time "
                     f"(below {100 * ne['below']:.0f} %, above {100 * ne['above']:.0f} %)")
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
