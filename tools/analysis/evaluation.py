"""A scenario over many seeds (``hrc-auv evaluate``): each seed flown (``run_seed``) and judged per strategy
(``evaluate_run``), the figures aggregated over the seeds (``aggregate``) and held against their goals
(``goals``, docs/figures.md); the tables, evaluate.json / .csv / .png and the page over the seeds.

For each seed and strategy: the **figure** (for a run with a GPS gap, the first interval of at least
``gap_min_s`` without a fix reaching the estimators, the horizontal error of the last estimate before the
first fix after it, or the last estimate when the run ends inside it; with no gap the final error; also as a
percentage of the distance travelled up to it), the final, RMS and max errors, the MA-INS against the
baseline and the INS alone, the mission's outcome, and with GPS throughout the 2D KS test of the estimate
before each fix against the fixes (the truth at the same times tested the same way, as the reference), raw
and thinned to one fix per decorrelation time of the GPS error.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.config import Config, GpsConfig, replace
from app.nav.metrics import nees_band, position_nees
from app.nav.offline.ks2d import Ks2dError, ks2d_test
from app.runlog import decorrelation_time_s, thin_indices
from drivers.vocab.messages import NavState
from sim.harness import Harness, MissionController, RunResult
from sim.scenarios import Scenario, with_transit
from tools.analysis.current_bound import ideal_current_bound, ideal_on_run_errors, run_heading_error_rad
from tools.analysis.page import Section, write_page
from tools.analysis.parallel import Progress, run_in_processes, run_on_dask
from tools.analysis.seeds import format_seed_list
from tools.analysis.tables import fmt, text_table
from tools.calibration.heading import earlier_run_curve
from tools.runs.jsonable import jsonable
from tools.runs.simulate import mission_summary

GAP_MIN_S = 30.0  # an interval without GPS this long is a dive, not a dropped fix (GPS runs at 1 Hz)
SERIES_RATE_HZ = 1.0  # error-against-time samples kept per seed for the plot
# the goals (docs/figures.md; S5, no GPS after the dive; S2 at the surface)
GOAL_PCT_DISTANCE = 1.0
GOAL_BEAT_FRACTION = 0.8
GOAL_INS_RATIO = 20.0
KS_ALPHA = 0.05
GOAL_KS_THINNED = 0.8  # the thinned KS does not reject on at least 80 % of the seeds
# the goals (S4: the filter's current speed started off the truth): within 10 % after this long, and the mean
# over the second half within this fraction of the truth's, on each seed
GOAL_CURRENT_FIRST_S = 60.0
GOAL_CURRENT_MEAN_FRACTION = 0.02
CURRENT_STD_AT_S = GOAL_CURRENT_FIRST_S  # the filter's own std of the current speed is reported at this time
NEES_EVERY_S = 10.0  # the NEES series kept per seed (evaluate.json) and averaged over the seeds at these times
TRUTH_KS = "truth (ref)"  # the KS of the true positions against the GPS, beside the strategies'
CSV_COLUMNS: tuple[str, ...] = (
    "seed", "strategy", "final_state", "completed", "items_reached", "items_total", "figure", "figure_t_s",
    "figure_m", "figure_pct_distance", "figure_distance_m", "final_error_m", "final_error_pct_distance",
    "rms_error_m", "max_error_m", "mains_beats_baseline", "ins_over_mains", "ks_D", "ks_p_ff", "ks_p_matlab",
    "ks_reject",
)


@dataclass(frozen=True)
class SeedJob:
    """Everything a worker needs for one run (picklable: the config and the scenario travel whole)."""

    cfg: Config
    scenario: Scenario
    seed: int
    nav: tuple[str, ...]
    steer_on: str = "truth"
    nav_vc0_mps: float | None = None
    nav_beta_c_deg: float | None = None
    gap_min_s: float = GAP_MIN_S
    # the pre-mission circle flown (its length, s; None: the filters are told the current) and
    # the AHRS heading calibration: "paper" (none, the vehicle of the sensor model with a new curve per run),
    # "off" / "learn" / "earlier-run" (one vehicle per seed: sensors.ahrs.deviation_seed = the seed; its
    # curve not corrected / learnt in this mission's circle / from a circle of an earlier run of it)
    circle_s: float | None = None
    heading_cal: str = "paper"
    # the surface transit after the circle, before the dive (s; 0: none): the start moved back along the first
    # leg (sim.scenarios.with_transit), mission.transit_s set, the heading offset A learnt at its end
    transit_s: float = 0.0
    earlier_circle_s: float = 600.0
    nav_noise: Any = None  # an EM calibration for the MA-INS (app.nav.calibration_data.FilterNoise), or None
    # S4's goals judged: draws of the ideal estimator of the current speed on this seed's trajectory
    # (tools/analysis/current_bound.py); 0: not computed
    current_bound_draws: int = 0


@dataclass
class SeedResult:
    summary: dict[str, Any]  # JSON-ready: the per-seed record of evaluate.json
    series: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # name -> (t_s, error_m)


def gps_gap(fix_t_s: Sequence[float], end_s: float, gap_min_s: float) -> tuple[float, float, bool] | None:
    """The first interval of ``gap_min_s`` or more without a fix: (last fix before, first fix after, whether
    a fix came after). The interval from the last fix to ``end_s`` counts too (the run ends submerged); a
    run with no fix at all is one gap from 0. None: no gap."""
    t = np.asarray(fix_t_s, float)
    if t.size == 0:
        return (0.0, end_s, False) if end_s >= gap_min_s else None
    d = np.diff(t)
    big = np.flatnonzero(d >= gap_min_s)
    if big.size:
        i = int(big[0])
        return float(t[i]), float(t[i + 1]), True
    if end_s - t[-1] >= gap_min_s:
        return float(t[-1]), end_s, False
    return None


def _path_length_m(north_m: np.ndarray, east_m: np.ndarray) -> np.ndarray:
    """Cumulative truth path length over ground, one value per step (0 at the first)."""
    return np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(north_m), np.diff(east_m)))))


def _ks_record(est_ne: np.ndarray, gps_ne: np.ndarray) -> dict[str, Any]:
    try:
        ks = ks2d_test(est_ne, gps_ne, alpha=KS_ALPHA)
    except Ks2dError as exc:  # a strategy that ran away to NaN: its KS is undefined, say why
        return {"error": str(exc)}
    return {"D": ks.D, "p_ff": ks.p_ff, "p_matlab": ks.p_matlab, "n1": ks.n1, "n2": ks.n2, "reject": ks.reject,
            "reject_ff": ks.reject_ff}


def fixes_ne(res: RunResult) -> tuple[np.ndarray, np.ndarray]:
    """The run's valid GPS fixes: their times (s) and positions in the mission's NED plane (N x 2, m)."""
    fixes = [g for g in res.gps if g.valid]
    return (np.array([g.t_s for g in fixes], float),
            np.array([res.origin.to_ned(g.lat_deg, g.lon_deg) for g in fixes], float).reshape(-1, 2))


def evaluate_run(res: RunResult, controller: MissionController | None = None, *,
                 gap_min_s: float = GAP_MIN_S) -> SeedResult:
    """One run's figures per strategy (see the module docstring)."""
    t = res.column("t_s")
    tn, te = res.column("north_m"), res.column("east_m")
    path = _path_length_m(tn, te)
    fix_t, gps_ne = fixes_ne(res)
    end_s = float(t[-1]) if t.size else 0.0
    gap = gps_gap(fix_t, end_s, gap_min_s)
    if gap is not None and gap[2]:
        # the last estimate before the first fix after the gap: the step before that fix arrives
        k_fig = max(0, int(np.searchsorted(t, gap[1] - 1e-9)) - 1)
        figure = "error at surfacing"
    else:
        k_fig = t.size - 1
        figure = "final error, no GPS after the gap" if gap is not None else "final error"
    # step before each fix (predicted estimate); the fix of the first step has no such estimate
    k_fix = np.searchsorted(t, fix_t - 1e-9) - 1
    use_fix = k_fix >= 0
    with_ks = gap is None and int(use_fix.sum()) >= 2

    metrics = res.metrics()
    strategies: dict[str, dict[str, Any]] = {}
    series: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    every = max(1, round(1.0 / (SERIES_RATE_HZ * res.dt_s)))
    # the thinned KS: one fix per decorrelation time of the GPS error (the fixes against the truth)
    thin = None
    if with_ks:
        fu = np.flatnonzero(use_fix)
        truth_fix = np.column_stack((tn[k_fix[fu] + 1], te[k_fix[fu] + 1]))
        thin_s = decorrelation_time_s(fix_t[fu], gps_ne[fu] - truth_fix)
        if not math.isfinite(thin_s):  # too few fixes to measure it: the GPS model's correlation time
            thin_s = float(GpsConfig.model_fields["correlation_time_s"].default)
        thin = fu[thin_indices(fix_t[fu], thin_s)]
    nees_every = max(1, round(NEES_EVERY_S / res.dt_s))
    for name in res.nav:
        n, e = res.nav_array(name, "north_m"), res.nav_array(name, "east_m")
        err = np.hypot(n - tn, e - te)
        m = metrics[name]
        nees = _nees(res, name, n, e, tn, te)
        fig_m = float(err[k_fig])
        dist = float(path[k_fig])
        rec: dict[str, Any] = {
            "figure_m": fig_m, "figure_pct_distance": 100.0 * fig_m / dist if dist > 0.0 else math.nan,
            "figure_distance_m": dist, "final_error_m": m.final_error_m,
            "final_error_pct_distance": m.final_error_pct_distance, "rms_error_m": m.rms_error_m,
            "max_error_m": m.max_error_m, "cep95_m": m.cep95_m, "ks": None,
            # the current speed (S4's figures): when it stays within 10 % of the truth, its second-half mean
            "current_settle_10pct_s": m.current_speed_settling_10pct_s,
            "current_first_10pct_s": m.current_speed_first_10pct_s,
            "current_mean_2nd_half_mps": m.current_speed_mean_second_half_mps,
            "current_true_mean_2nd_half_mps": m.current_speed_true_mean_second_half_mps,
        }
        if with_ks:
            rec["ks"] = _ks_record(np.column_stack((n[k_fix[use_fix]], e[k_fix[use_fix]])), gps_ne[use_fix])
            if thin is not None and thin.size >= 2:
                rec["ks_thinned"] = _ks_record(np.column_stack((n[k_fix[thin]], e[k_fix[thin]])), gps_ne[thin])
        rec.update(_current_information(res, name, t, m.current_speed_mean_second_half_mps,
                                        m.current_speed_true_mean_second_half_mps))
        fin = nees[np.isfinite(nees)]
        rec["nees_mean"] = float(np.mean(fin)) if fin.size else None
        rec["nees_series"] = [None if not math.isfinite(v) else round(float(v), 4) for v in nees[::nees_every]]
        strategies[name] = rec
        series[name] = (t[::every].astype(np.float32), err[::every].astype(np.float32))

    summary: dict[str, Any] = {
        "seed": res.seed, "sim_time_s": round(res.sim_time_s + res.dt_s, 6), "distance_m": res.distance_m,
        "figure": figure, "figure_t_s": float(t[k_fig]) if t.size else math.nan,
        "gps": {"fixes": len(fix_t), "gap": None if gap is None else
                {"last_fix_before_s": gap[0], "first_fix_after_s": gap[1] if gap[2] else None,
                 "distance_without_gps_m": float(path[k_fig] - path[int(np.searchsorted(t, gap[0] - 1e-9))])}},
        "mission": None, "strategies": strategies,
        # the reference: the true positions at the same fix times. GPS errors are correlated in time (a
        # Gauss-Markov part), so with thousands of fixes the test can tell even the truth from the GPS
        "ks_truth": _ks_record(np.column_stack((tn[k_fix[use_fix] + 1], te[k_fix[use_fix] + 1])),
                               gps_ne[use_fix]) if with_ks else None,
        "mains_beats_baseline": None, "ins_over_mains": None,
    }
    if "mains" in strategies and "baseline" in strategies:
        summary["mains_beats_baseline"] = bool(strategies["mains"]["figure_m"] < strategies["baseline"]["figure_m"])
    if "mains" in strategies and "ins" in strategies:
        mf, inf_ = strategies["mains"]["figure_m"], strategies["ins"]["figure_m"]
        summary["ins_over_mains"] = inf_ / mf if mf > 0.0 else math.inf
    if controller is not None:
        ms = mission_summary(controller)
        reports = ms["items"]
        summary["mission"] = {
            "steer_on": ms["steer_on"], "final_state": ms["final_state"],
            "completed": ms["final_state"] == "COMPLETE",
            "items_total": len(controller.mission.items),
            # waypoints reached within their radius, and non-positional items (the stop) carried out
            "items_reached": sum(1 for r in reports if r["outcome"] in ("reached", "done")),
            "missed": [r["seq"] for r in reports if r["outcome"] == "missed"],
            "not_reached": ms["not_reached"],
            "worst_closest_m": max((r["closest_m"] for r in reports if r["closest_m"] is not None), default=None),
        }
    return SeedResult(summary=summary, series=series)


HEADING_CAL_MODES = ("paper", "off", "learn", "earlier-run")


def _seed_config(job: SeedJob) -> tuple[Config, Scenario, Any]:
    """The run's config and scenario for the job's circle and heading-calibration options, and the curve the
    tick starts with (an earlier run's, or None)."""
    cfg, sc = job.cfg, job.scenario
    curve = None
    if job.heading_cal != "paper":
        if cfg.sensors.ahrs.deviation_seed < 0:
            cfg = replace(cfg, {"sensors": {"ahrs": {"deviation_seed": int(job.seed)}}})
        cfg = replace(cfg, {"nav": {"heading_cal": {"learn": job.heading_cal == "learn"}}})
    if job.heading_cal == "earlier-run":
        curve, _, _ = earlier_run_curve(cfg, job.seed, job.earlier_circle_s)
    if job.circle_s is not None:
        cfg = replace(cfg, {"mission": {"current_id_duration_s": float(job.circle_s), "current_id_turns": 0.0}})
        sc = sc.with_overrides(duration_s=sc.duration_s + float(job.circle_s))
    if job.transit_s > 0.0:
        cfg = replace(cfg, {"mission": {"transit_s": float(job.transit_s)}})
        sc = with_transit(sc, float(job.transit_s), cfg)
    return cfg, sc, curve


def _mains_covariance(res: RunResult, name: str, i: int, j: int, missing: float) -> np.ndarray | None:
    """Entry ``(i, j)`` of the MA-INS's published covariance (``NavState`` order) at every step, ``missing``
    where an estimate has none; None for another strategy (the baseline's covariance is its own error
    states') or a run without covariances."""
    ests = res.nav[name]
    if name != "mains" or not ests or ests[0].covariance is None:
        return None
    return np.fromiter((e.covariance[i, j] if e.covariance is not None else missing for e in ests), float, len(ests))


def _current_information(res: RunResult, name: str, t: np.ndarray, est_mean_mps: float,
                         true_mean_mps: float) -> dict[str, Any]:
    """What the filter itself says it knows of the current speed (the MA-INS's covariance): its std at
    ``CURRENT_STD_AT_S`` and averaged over the second half, and the second half's mean error (the metrics'
    means, ``est_mean_mps`` against ``true_mean_mps``) in that std. S4's goals are read against these: a miss
    the filter's own std predicts is the information the sensors give, not a filter fault."""
    k = int(NavState.VC)
    var = _mains_covariance(res, name, k, k, math.nan)
    if var is None or t.size < 2:
        return {"current_std_60s_mps": None, "current_std_2nd_half_mps": None, "current_z_2nd_half": None}
    std = np.sqrt(var)
    half = std[t.size // 2:]  # the half app/nav/metrics.py takes the means over
    s60 = float(std[min(t.size - 1, int(np.searchsorted(t - t[0], CURRENT_STD_AT_S)))])
    s2 = float(np.nanmean(half)) if np.isfinite(half).any() else math.nan
    z = (est_mean_mps - true_mean_mps) / s2 if s2 > 0.0 else math.nan
    return {"current_std_60s_mps": s60, "current_std_2nd_half_mps": s2, "current_z_2nd_half": z}


def _nees(res: RunResult, name: str, n: np.ndarray, e: np.ndarray, tn: np.ndarray, te: np.ndarray) -> np.ndarray:
    """The horizontal position NEES per step from the estimate's own standard deviations (and the MA-INS's
    north-east covariance from its state covariance)."""
    sn, se = res.nav_array(name, "std_north_m"), res.nav_array(name, "std_east_m")
    cne = _mains_covariance(res, name, int(NavState.X), int(NavState.Y), 0.0)
    return position_nees(n, e, tn, te, sn * sn, se * se, cne)


def run_seed(job: SeedJob) -> SeedResult:
    """Fly one seed and evaluate it (the worker's function: module level, so it pickles)."""
    t0 = time.perf_counter()
    cfg, sc, curve = _seed_config(job)
    controller = None
    if sc.schedule is None:
        controller = MissionController(cfg, sc, steer_on=job.steer_on, record=False,
                                       current_id=job.circle_s is not None)
    harness = Harness(cfg, sc, seed=job.seed, nav=job.nav, controller=controller,
                      nav_current_speed_mps=job.nav_vc0_mps, nav_current_dir_deg=job.nav_beta_c_deg,
                      heading_cal=curve, nav_noise=job.nav_noise)
    res = harness.run()
    out = evaluate_run(res, controller, gap_min_s=job.gap_min_s)
    used = harness.tick.heading_curve
    out.summary["heading_cal"] = {
        "mode": job.heading_cal, "circle_s": job.circle_s, "transit_s": job.transit_s,
        # each A applied during the run: when it acted, its value and std error (deg), what it came from
        "offsets": [{"t_s": ta, "A_deg": math.degrees(a), "se_deg": math.degrees(se), "from": what}
                    for ta, a, se, what in harness.tick.offsets_learnt],
        "true_deg": [math.degrees(v) for v in harness.world.sensors.ahrs.deviation_coeffs_rad],
        "used_deg": [math.degrees(v) if used.identified[i] else None for i, v in enumerate(used.coeffs_rad)],
        "std_err_deg": [math.degrees(v) if used.identified[i] else None for i, v in enumerate(used.se_rad)],
    }
    if job.current_bound_draws:
        out.summary.update(_current_bounds(job, cfg, sc, res))
    ci = harness.tick.current_id
    out.summary["current_id"] = None if ci is None else {"V_c_mps": ci.V_c_mps, "beta_c_deg": ci.beta_c_deg}
    out.summary["wall_time_s"] = round(time.perf_counter() - t0, 3)
    return out


def _current_bounds(job: SeedJob, cfg: Config, sc: Scenario, res: RunResult) -> dict[str, Any]:
    """The ideal estimator of the current speed on this run's true trajectory and GPS fixes, told what the
    filters were told at the start; the truth's mean and direction are the scenario's. Two: ``beta_c`` known,
    and (when the MA-INS carries the current across ``beta_c``, ``nav.bias_states``) not known, as the MA-INS."""
    ini = sc.nav_init
    vc0 = job.nav_vc0_mps if job.nav_vc0_mps is not None else ini.current_speed_mps
    vc0_std = ini.current_speed_std_mps if ini.current_speed_std_mps is not None else cfg.nav.noise.p0_vc_mps

    def bound(cross_std_mps: float) -> dict[str, Any]:
        return ideal_current_bound(
            cfg, res.column("t_s"), res.column("heading_rad"), res.column("ur_mps"), res.column("vr_mps"),
            np.array([g.t_s for g in res.gps], float), beta_c_rad=math.radians(sc.current_dir_deg),
            vc_mean_mps=sc.current_speed_mps, vc0_mps=sc.current_speed_mps if vc0 is None else vc0,
            vc0_std_mps=vc0_std, first_within_s=GOAL_CURRENT_FIRST_S, within_frac=0.10,
            mean_within_frac=GOAL_CURRENT_MEAN_FRACTION, draws=job.current_bound_draws, seed=job.seed,
            cross_current_std_mps=cross_std_mps).as_dict()

    # the same estimator once on this run's own errors: its fixes, its AHRS heading error with the curve taken out
    t, psi = res.column("t_s"), res.column("heading_rad")
    own: dict[str, Any] | None = None
    if res.deviation_coeffs_rad is not None and len(res.imu) == t.size:
        fix_t, fix_ne = fixes_ne(res)
        own = {"heading_err_rad": run_heading_error_rad(np.array([s.heading_rad for s in res.imu]), psi,
                                                        res.column("wave_heading_rad"), res.deviation_coeffs_rad),
               "fix_t_s": fix_t, "fix_ne_m": fix_ne}

    def on_own_errors(cross_std_mps: float) -> dict[str, Any] | None:
        if own is None:
            return None
        return ideal_on_run_errors(
            cfg, t, psi, own["heading_err_rad"], res.column("ur_mps"), res.column("vr_mps"),
            (float(res.column("north_m")[0]), float(res.column("east_m")[0])), own["fix_t_s"], own["fix_ne_m"],
            res.column("current_speed_mps"), beta_c_rad=math.radians(sc.current_dir_deg),
            vc0_mps=sc.current_speed_mps if vc0 is None else vc0, vc0_std_mps=vc0_std, within_frac=0.10,
            cross_current_std_mps=cross_std_mps).as_dict()

    # the MA-INS starts the current across beta_c with the speed's std (MainsFilter)
    cross = cfg.nav.bias_states
    return {"current_bound": bound(0.0), "current_bound_cross": bound(vc0_std) if cross else None,
            "current_ideal_own": on_own_errors(0.0),
            "current_ideal_own_cross": on_own_errors(vc0_std) if cross else None}


def run_seeds(jobs: Sequence[SeedJob], workers: int, *, progress: Progress | None = None,
              scheduler: str | None = None, warn: Callable[[str], None] | None = None) -> list[SeedResult]:
    """Every job, ``workers`` processes at a time (1: in this process), or on Dask (``scheduler``: a running
    one's address, or ``local``); results in job order, all or nothing (``tools.analysis.parallel``).
    ``progress(n)``: ``n`` more seeds done; ``warn``: a scheduler with no workers yet."""
    if scheduler is not None:
        return run_on_dask(run_seed, jobs, scheduler, workers, note=_note, progress=progress, warn=warn)
    return run_in_processes(run_seed, jobs, workers, note=_note, progress=progress)


def _note(job: SeedJob) -> str:
    return f"evaluate: seed {job.seed} of {job.scenario.name}"


# --------------------------------------------------------------------------------------------------
# Over seeds
# --------------------------------------------------------------------------------------------------


def _finite(xs: Iterable[Any]) -> np.ndarray:
    a = np.array([x for x in xs if x is not None], float)
    return a[np.isfinite(a)]


def _median(a: np.ndarray) -> float:
    return float(np.median(a)) if a.size else math.nan


def _worst(a: np.ndarray) -> float:
    return float(np.max(a)) if a.size else math.nan


def _ks_aggregate(records: Iterable[dict[str, Any] | None]) -> dict[str, Any] | None:
    ks = [k for k in records if k and "p_matlab" in k]
    if not ks:
        return None
    return {"seeds": len(ks), "not_rejected": sum(1 for k in ks if not k["reject"]),
            "not_rejected_ff": sum(1 for k in ks if not k["reject_ff"]),
            "p_matlab_min": min(k["p_matlab"] for k in ks), "p_ff_min": min(k["p_ff"] for k in ks),
            "p_ff_median": _median(_finite(k["p_ff"] for k in ks)),
            "D_median": _median(_finite(k["D"] for k in ks)), "D_max": max(k["D"] for k in ks)}


def _bound_aggregate(per_seed: Sequence[dict[str, Any]], key: str) -> dict[str, Any] | None:
    """The ideal estimator's figures over the seeds (medians, per cent) and its chance to meet S4's goals on
    every one of them (the product of each seed's); None unless every seed has it."""
    bounds = [s.get(key) for s in per_seed]
    if not bounds or any(b is None for b in bounds):
        return None
    return {"seeds": len(bounds), "std_60s_pct_median": 100.0 * _median(_finite(b["std_60s_frac"] for b in bounds)),
            "std_2nd_half_pct_median": 100.0 * _median(_finite(b["std_2nd_half_frac"] for b in bounds)),
            "mean_err_std_pct_median": 100.0 * _median(_finite(b["mean_err_std_2nd_half_frac"] for b in bounds)),
            "p_first_all_seeds": float(np.prod([b["p_first_within"] for b in bounds])),
            "p_mean_all_seeds": float(np.prod([b["p_mean_within"] for b in bounds])),
            "p_both_all_seeds": float(np.prod([b["p_both"] for b in bounds]))}


def aggregate(per_seed: Sequence[dict[str, Any]], names: Sequence[str]) -> dict[str, Any]:
    """Per strategy over the seeds it ran on: median and worst figure, final, RMS, max; the MA-INS against
    the baseline and the INS alone; the KS rejections; the mission outcomes."""
    strategies: dict[str, Any] = {}
    for name in names:
        recs = [s["strategies"][name] for s in per_seed if name in s["strategies"]]
        fig = _finite(r["figure_m"] for r in recs)
        pct = _finite(r["figure_pct_distance"] for r in recs)
        agg: dict[str, Any] = {
            "seeds": len(recs), "figure_median_m": _median(fig), "figure_worst_m": _worst(fig),
            "figure_pct_median": _median(pct), "figure_pct_worst": _worst(pct),
            "figure_pct_best": float(np.min(pct)) if pct.size else math.nan,
            "seeds_within_goal_pct": int(np.sum(pct <= GOAL_PCT_DISTANCE)),
            "final_error_median_m": _median(_finite(r["final_error_m"] for r in recs)),
            "rms_error_median_m": _median(_finite(r["rms_error_m"] for r in recs)),
            "max_error_worst_m": _worst(_finite(r["max_error_m"] for r in recs)),
            "ks": None,
        }
        agg["ks"] = _ks_aggregate(r.get("ks") for r in recs)
        agg["ks_thinned"] = _ks_aggregate(r.get("ks_thinned") for r in recs)
        agg["nees"] = _nees_aggregate([r.get("nees_series") for r in recs])
        agg["current"] = _current_aggregate(recs)
        strategies[name] = agg
    beats = [s["mains_beats_baseline"] for s in per_seed if s["mains_beats_baseline"] is not None]
    ratios = _finite(s["ins_over_mains"] for s in per_seed)
    missions = [s["mission"] for s in per_seed if s["mission"] is not None]
    return {
        "strategies": strategies,
        # the ideal estimator of the current (tools/analysis/current_bound.py): its chance to meet S4's goals on
        # every seed
        "current_bound": _bound_aggregate(per_seed, "current_bound"),
        "current_bound_cross": _bound_aggregate(per_seed, "current_bound_cross"),
        "ks_truth": _ks_aggregate(s.get("ks_truth") for s in per_seed),
        "mains_beats_baseline": None if not beats else
        {"seeds": len(beats), "wins": sum(beats), "fraction": sum(beats) / len(beats)},
        "ins_over_mains": None if not ratios.size else
        {"seeds": int(ratios.size), "median": _median(ratios), "min": float(np.min(ratios))},
        "missions": None if not missions else
        {"seeds": len(missions), "completed": sum(1 for m in missions if m["completed"]),
         "all_items_reached": sum(1 for m in missions if m["items_reached"] == m["items_total"]),
         "worst_closest_m": _worst(_finite(m["worst_closest_m"] for m in missions))},
    }


def _pct_of(value: float | None, ref: float | None) -> float | None:
    """``value`` in per cent of ``ref`` (None when either is missing or ``ref`` is 0)."""
    return None if value is None or not ref else 100.0 * value / ref


def _current_aggregate(recs: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """S4's figures over the seeds: the first time within 10 % of the truth and the second half's mean error
    (per cent of the truth's mean), each seed's and the worst; the filter's own std beside them."""
    first = [r.get("current_first_10pct_s") for r in recs]
    est = [r.get("current_mean_2nd_half_mps") for r in recs]
    tru = [r.get("current_true_mean_2nd_half_mps") for r in recs]
    if not recs or any(v is None for v in first + est + tru):
        return None
    pct = [math.nan if (p := _pct_of(e, tr)) is None else p - 100.0 for e, tr in zip(est, tru, strict=True)]

    def rel(key: str) -> list[float | None]:
        return [_pct_of(r.get(key), tr) for r, tr in zip(recs, tru, strict=True)]

    # a seed never within 10 % has inf: the worst is then inf, not the worst of the others
    return {"seeds": len(recs), "first_10pct_s": first, "mean_2nd_half_err_pct": pct,
            "first_worst_s": float(max(first)), "mean_err_worst_pct": _worst(np.abs(_finite(pct))),
            "seeds_first_within": sum(1 for f in first if f <= GOAL_CURRENT_FIRST_S),
            "seeds_mean_within": sum(1 for p in pct if abs(p) <= 100.0 * GOAL_CURRENT_MEAN_FRACTION),
            "std_60s_pct": rel("current_std_60s_mps"), "std_2nd_half_pct": rel("current_std_2nd_half_mps"),
            "z_2nd_half": [r.get("current_z_2nd_half") for r in recs]}


def _nees_aggregate(series: Sequence[list[float | None] | None]) -> dict[str, Any] | None:
    """The NEES averaged over the seeds at each time against the 95 % band of that average (2 degrees of
    freedom, as many runs as seeds): the share of time inside, below and above it, and the mean."""
    rows = [np.array([math.nan if v is None else v for v in s], float) for s in series if s]
    if not rows:
        return None
    n = min(r.size for r in rows)
    a = np.vstack([r[:n] for r in rows])
    ok = np.all(np.isfinite(a), axis=0)
    if not ok.any():
        return None
    avg = np.mean(a[:, ok], axis=0)
    lo, hi = nees_band(2, a.shape[0])
    return {"seeds": int(a.shape[0]), "band": [lo, hi], "mean": float(np.mean(avg)),
            "median": float(np.median(avg)), "inside": float(np.mean((avg >= lo) & (avg <= hi))),
            "below": float(np.mean(avg < lo)), "above": float(np.mean(avg > hi)), "samples": int(avg.size),
            "every_s": NEES_EVERY_S}


def goals(agg: dict[str, Any], has_gap: bool, current_goals: bool = False) -> list[dict[str, Any]]:
    """The goals that apply to this evaluation, each with the measured value and whether it is met
    (``current_goals``: S4's, for a run whose filters start off the true current speed)."""
    out: list[dict[str, Any]] = []
    st = agg["strategies"]
    c = st.get("mains", {}).get("current") if current_goals else None
    bound = agg.get("current_bound") or {}
    if c is not None:
        std60 = _finite(c["std_60s_pct"])
        std2 = _finite(c["std_2nd_half_pct"])
        out.append({"goal": f"MA-INS current speed within 10 % of the truth in <= {GOAL_CURRENT_FIRST_S:g} s, "
                            "each seed",
                    "measured": c["first_worst_s"], "seeds_within": f"{c['seeds_first_within']}/{c['seeds']}",
                    "filter_std_at_60s_pct_median": _median(std60),
                    "ideal_std_at_60s_pct": bound.get("std_60s_pct_median"),
                    "ideal_p_all_seeds": bound.get("p_first_all_seeds"),
                    "met": bool(c["seeds_first_within"] == c["seeds"])})
        out.append({"goal": f"MA-INS current speed mean over the second half within "
                            f"{100 * GOAL_CURRENT_MEAN_FRACTION:g} % of the truth's, each seed (worst |error| %)",
                    "measured": c["mean_err_worst_pct"], "seeds_within": f"{c['seeds_mean_within']}/{c['seeds']}",
                    "filter_std_2nd_half_pct_median": _median(std2),
                    "ideal_mean_err_std_pct": bound.get("mean_err_std_pct_median"),
                    "ideal_p_all_seeds": bound.get("p_mean_all_seeds"),
                    "met": bool(c["seeds_mean_within"] == c["seeds"])})
    if has_gap and "mains" in st and st["mains"]["seeds"]:
        m = st["mains"]
        out.append({"goal": f"MA-INS error with no GPS after the dive <= {GOAL_PCT_DISTANCE:g} % of distance "
                            "(worst seed)", "measured": m["figure_pct_worst"], "median": m["figure_pct_median"],
                    "seeds_within": f"{m['seeds_within_goal_pct']}/{m['seeds']}",
                    "met": bool(m["figure_pct_worst"] <= GOAL_PCT_DISTANCE)})
    if has_gap and agg["mains_beats_baseline"] is not None:
        b = agg["mains_beats_baseline"]
        out.append({"goal": f"MA-INS below the baseline on >= {100 * GOAL_BEAT_FRACTION:g} % of seeds",
                    "measured": b["fraction"], "met": bool(b["fraction"] >= GOAL_BEAT_FRACTION)})
    if has_gap and agg["ins_over_mains"] is not None:
        r = agg["ins_over_mains"]
        out.append({"goal": f"MA-INS below INS alone by >= {GOAL_INS_RATIO:g} times (smallest ratio)",
                    "measured": r["min"], "median": r["median"], "met": bool(r["min"] >= GOAL_INS_RATIO)})
    if "mains" in st and st["mains"]["ks"] is not None:
        k = st["mains"]["ks"]
        out.append({"goal": f"2D KS of MA-INS against GPS does not reject (p > {KS_ALPHA:g}) on every seed",
                    "measured": k["p_matlab_min"], "p_ff_min": k["p_ff_min"],
                    "met": bool(k["not_rejected"] == k["seeds"])})
    if "mains" in st and st["mains"].get("ks_thinned") is not None:
        k = st["mains"]["ks_thinned"]
        out.append({"goal": f"thinned 2D KS of MA-INS against GPS does not reject on >= {100 * GOAL_KS_THINNED:g} % "
                            "of seeds", "measured": k["not_rejected"] / k["seeds"],
                    "seeds": f"{k['not_rejected']}/{k['seeds']}", "met": bool(k["not_rejected"] >= GOAL_KS_THINNED *
                                                                              k["seeds"])})
    if "mains" in st and st["mains"].get("nees") is not None:
        nz = st["mains"]["nees"]
        out.append({"goal": "MA-INS position NEES, averaged over the seeds, inside its 95 % band (share of time)",
                    "measured": nz["inside"], "mean": nz["mean"], "band": nz["band"], "met": bool(nz["inside"] >= 0.9)})
    return out


# --------------------------------------------------------------------------------------------------
# Tables, files, plot
# --------------------------------------------------------------------------------------------------


def per_seed_table(report: dict[str, Any]) -> str:
    return text_table(per_seed_rows(report))


def per_seed_rows(report: dict[str, Any]) -> list[list[str]]:
    names = report["nav"]
    head = ["seed", "mission", "reached"]
    for n in names:
        head += [f"{n} m", f"{n} %"]
    head += ["MA<BL", "INS/MA"]
    rows = [head]
    for s in report["per_seed"]:
        m = s["mission"]
        row = [str(s["seed"]), m["final_state"] if m else "-",
               f"{m['items_reached']}/{m['items_total']}" if m else "-"]
        for n in names:
            r = s["strategies"].get(n)
            row += [fmt(r and r["figure_m"], "{:.1f}"), fmt(r and r["figure_pct_distance"], "{:.3f}")]
        b = s["mains_beats_baseline"]
        row += ["-" if b is None else ("yes" if b else "no"), fmt(s["ins_over_mains"], "{:.0f}")]
        rows.append(row)
    return rows


def ks_table(report: dict[str, Any]) -> str | None:
    rows = ks_rows(report)
    return text_table(rows) if len(rows) > 1 else None


def ks_rows(report: dict[str, Any]) -> list[list[str]]:
    rows = [["seed", "strategy", "n1", "n2", "D", "p_ff", "p_matlab", "rejects"]]
    for s in report["per_seed"]:
        records = [(n, r.get("ks")) for n, r in s["strategies"].items()] + [(TRUTH_KS, s.get("ks_truth"))]
        for n, k in records:
            if not k:
                continue
            if "error" in k:
                rows.append([str(s["seed"]), n, "-", "-", "-", "-", "-", k["error"]])
                continue
            rows.append([str(s["seed"]), n, str(k["n1"]), str(k["n2"]), f"{k['D']:.4f}", f"{k['p_ff']:.3f}",
                         f"{k['p_matlab']:.3f}", "yes" if k["reject"] else "no"])
    return rows


def current_table(report: dict[str, Any]) -> str | None:
    """Per seed and strategy, S4's figures of the current speed, when its goals were judged."""
    if not any(g["goal"].startswith("MA-INS current speed") for g in report["goals"]):
        return None
    rows = [["seed", "strategy", "first 10 % s", "stays 10 % s", "2nd half err %", "std 60 s %", "std 2nd %",
             "z"]]
    for s in report["per_seed"]:
        for n, r in s["strategies"].items():
            tr = r.get("current_true_mean_2nd_half_mps")
            pct = _pct_of(r.get("current_mean_2nd_half_mps"), tr)
            rows.append([str(s["seed"]), n, fmt(r.get("current_first_10pct_s"), "{:.0f}"),
                         fmt(r.get("current_settle_10pct_s"), "{:.0f}"), fmt(None if pct is None else pct - 100.0,
                                                                               "{:+.2f}"),
                         fmt(_pct_of(r.get("current_std_60s_mps"), tr), "{:.1f}"),
                         fmt(_pct_of(r.get("current_std_2nd_half_mps"), tr), "{:.2f}"),
                         fmt(r.get("current_z_2nd_half"), "{:+.2f}")])
        for key, label in (("current_ideal_own", "ideal-own"), ("current_ideal_own_cross", "ideal-own-cross")):
            o = s.get(key)
            if o is not None:
                rows.append([str(s["seed"]), label, fmt(o["first_within_s"], "{:.0f}"), "-",
                             fmt(100.0 * o["mean_err_2nd_half_frac"], "{:+.2f}"), "-", "-", "-"])
    return text_table(rows)


def _finite_le(v: float | None, limit: float) -> bool:
    """``v <= limit`` for a figure that may be None (a NaN read back from JSON) or NaN (never reached)."""
    return v is not None and math.isfinite(v) and v <= limit


def ideal_own_line(report: dict[str, Any]) -> str | None:
    """How often the ideal estimator, run on each seed's own errors, met S4's goals (None when not computed)."""
    seeds = report["per_seed"]
    parts = []
    for key, what in (("current_ideal_own", "beta_c known"),
                      ("current_ideal_own_cross", "the current across it unknown")):
        own = [s.get(key) for s in seeds]
        if not own or any(o is None for o in own):
            continue
        first = sum(1 for o in own if _finite_le(o["first_within_s"], GOAL_CURRENT_FIRST_S))
        mean = sum(1 for o in own if abs(o["mean_err_2nd_half_frac"]) <= GOAL_CURRENT_MEAN_FRACTION)
        parts.append(f"{what}: within 10 % in {GOAL_CURRENT_FIRST_S:g} s on {first}/{len(own)} seeds, 2nd-half mean "
                     f"within {100 * GOAL_CURRENT_MEAN_FRACTION:g} % on {mean}/{len(own)}")
    if not parts:
        return None
    return ("the ideal estimator once on each seed's own errors (its fixes, its AHRS heading error less the curve; "
            "the ideal-own rows above): " + "; ".join(parts))


GOAL_IDEAL_RATIO = 1.10  # S4: the MA-INS's second-half RMS current error within 10 % of the ideal's ...
GOAL_IDEAL_FIRST_S = 15.0  # ... and its median first time within 10 % at most the ideal's median plus this


def ideal_ratio(report: dict[str, Any], key: str = "current_ideal_own_cross") -> dict[str, Any] | None:
    """The MA-INS against the ideal estimator on the same seeds' own errors (``key``; default the current across
    ``beta_c`` unknown, as the MA-INS carries it), over the seeds: the RMS of each one's second-half mean error
    (per cent of the truth's mean), their ratio, and the medians of the first time within 10 % (a never counts as
    infinite). None unless every seed has both."""
    pairs = []
    for s in report["per_seed"]:
        r, o = s["strategies"].get("mains"), s.get(key)
        if r is None or o is None:
            return None
        est, tru = r.get("current_mean_2nd_half_mps"), r.get("current_true_mean_2nd_half_mps")
        if est is None or not tru:
            return None
        first_o = o["first_within_s"]
        pairs.append((100.0 * (est / tru - 1.0), 100.0 * o["mean_err_2nd_half_frac"],
                      r.get("current_first_10pct_s"), first_o if _finite_le(first_o, math.inf) else math.inf))
    if not pairs:
        return None
    a = np.array([[math.inf if v is None else v for v in p] for p in pairs], float)
    m_rms, i_rms = float(np.sqrt(np.mean(a[:, 0] ** 2))), float(np.sqrt(np.mean(a[:, 1] ** 2)))
    return {"seeds": len(pairs), "mains_rms_pct": m_rms, "ideal_rms_pct": i_rms,
            "ratio": m_rms / i_rms if i_rms > 0.0 else math.nan,
            "mains_first_median_s": float(np.median(a[:, 2])), "ideal_first_median_s": float(np.median(a[:, 3]))}


def ideal_ratio_line(report: dict[str, Any]) -> str | None:
    """S4's figure against the ideal: the MA-INS's second-half RMS current error over the ideal's on the same seeds'
    errors, and the medians of the first time within 10 %, each against its goal (None when not computed)."""
    r = ideal_ratio(report)
    if r is None:
        return None
    return (f"the MA-INS against the ideal on the same {r['seeds']} seeds' own errors (the current across beta_c "
            f"unknown): second-half RMS {r['mains_rms_pct']:.2f} % against {r['ideal_rms_pct']:.2f} %, ratio "
            f"{r['ratio']:.2f} (goal <= {GOAL_IDEAL_RATIO:.2f}); median first within 10 % "
            f"{r['mains_first_median_s']:.0f} s against {r['ideal_first_median_s']:.0f} s (goal <= the ideal's + "
            f"{GOAL_IDEAL_FIRST_S:g} s)")


def aggregate_table(report: dict[str, Any]) -> str:
    return text_table(aggregate_rows(report))


def aggregate_rows(report: dict[str, Any]) -> list[list[str]]:
    rows = [["strategy", "seeds", "median m", "worst m", "median %", "worst %", "final med m", "RMS med m",
             "max worst m"]]
    for n, a in report["aggregate"]["strategies"].items():
        rows.append([n, str(a["seeds"]), fmt(a["figure_median_m"], "{:.1f}"), fmt(a["figure_worst_m"], "{:.1f}"),
                     fmt(a["figure_pct_median"], "{:.3f}"), fmt(a["figure_pct_worst"], "{:.3f}"),
                     fmt(a["final_error_median_m"], "{:.1f}"), fmt(a["rms_error_median_m"], "{:.1f}"),
                     fmt(a["max_error_worst_m"], "{:.1f}")])
    return rows


def write_report_page(out: Path, report: dict[str, Any]) -> None:
    """``--report``: the same page as ``hrc-auv report``, over the seeds (report.html, report.md)."""
    goals_rows = [["goal", "measured", "met"]] + [[g["goal"], fmt(g["measured"], "{:.4g}"),
                                                    "yes" if g["met"] else "NO"] for g in report["goals"]]
    run_rows = [["", ""], ["scenario", f"{report['scenario']} ({report['description']})"],
                ["seeds", report["seeds_text"]], ["strategies", ", ".join(report["nav"])],
                ["steering on", report["steer_on"]], ["simulated per run", f"{report['duration_s']:g} s"],
                ["figure", report["figure"]], ["code", report["code_revision"] or "unknown"],
                ["wall time", f"{report['wall_time_s']:.0f} s on {report['jobs']} workers"]]
    sections = [Section("The evaluation", rows=run_rows),
                Section("Per seed", "The figure per strategy (m and % of the distance travelled up to it), the "
                        "mission's outcome, the MA-INS against the baseline and the INS alone.",
                        per_seed_rows(report)),
                Section("Over the seeds", "Median and worst of the figure; final error, RMS and max.",
                        aggregate_rows(report)),
                Section("Table 6 analogue per seed: 2D KS against the GPS fixes",
                        "Each strategy's estimate of the sample before each fix against the fixes, and the truth "
                        "at the fix times as the reference. The GPS error is correlated for about a minute, so "
                        "with thousands of fixes the raw test rejects even the truth; `hrc-auv report` of a single "
                        "run gives the thinned test beside.", ks_rows(report)),
                Section("Goals", rows=goals_rows)]
    figures = []
    png = out / "evaluate.png"
    if png.is_file():
        figures.append(("evaluate.png", png.read_bytes()))
    write_page(out, f"Evaluation: {report['scenario']}, seeds {report['seeds_text']}", sections,
               [(n, "Each seed's position error against time per strategy, and the figure over the seeds. Look "
                 "for the spread between seeds and for the seeds where the MA-INS loses to the baseline.", b)
                for n, b in figures])


def format_report(report: dict[str, Any]) -> str:
    """The human-readable result: the run, per seed, the aggregates, KS, goals."""
    agg = report["aggregate"]
    lines = [f"{report['scenario']} ({report['description']}), seeds {report['seeds_text']}, steering on "
             f"{report['steer_on']}, {report['duration_s']:g} s per run, wall {report['wall_time_s']:.0f} s, "
             f"code {report['code_revision'] or 'unknown'}",
             f"figure: {report['figure']} (per cent of the distance travelled up to it)", "",
             "per seed:", per_seed_table(report), "", "over seeds (figure: median and worst; final error, RMS, max):",
             aggregate_table(report)]
    b, r, m = agg["mains_beats_baseline"], agg["ins_over_mains"], agg["missions"]
    if b is not None:
        lines.append(f"MA-INS below the baseline on {b['wins']}/{b['seeds']} seeds ({100 * b['fraction']:.0f} %)")
    if r is not None:
        lines.append(f"INS alone / MA-INS: median {r['median']:.0f}x, smallest {r['min']:.0f}x ({r['seeds']} seeds)")
    if m is not None:
        lines.append(f"missions: {m['completed']}/{m['seeds']} completed, {m['all_items_reached']}/{m['seeds']} with "
                     f"every item reached (worst closest approach {fmt(m['worst_closest_m'], '{:.1f}')} m)")
    ks = ks_table(report)
    if ks is not None:
        lines += ["", f"2D KS, positions at the GPS fix times against GPS (rejects: p_matlab <= {KS_ALPHA:g}):", ks]
        refs = [(n, a["ks"]) for n, a in agg["strategies"].items()] + [(TRUTH_KS, agg["ks_truth"])]
        for n, k in refs:
            if k:
                lines.append(f"{n}: not rejected on {k['not_rejected']}/{k['seeds']} seeds (FF: "
                             f"{k['not_rejected_ff']}/{k['seeds']}), min p_matlab {k['p_matlab_min']:.3f}, "
                             f"min p_ff {k['p_ff_min']:.3f}, median D {k['D_median']:.4f}")
        for n, a in agg["strategies"].items():
            k = a.get("ks_thinned")
            if k:
                lines.append(f"{n}, thinned to one fix per decorrelation time of the GPS error: not rejected on "
                             f"{k['not_rejected']}/{k['seeds']} seeds, min p_matlab {k['p_matlab_min']:.3f}")
    nees = [(n, a["nees"]) for n, a in agg["strategies"].items() if a.get("nees")]
    if nees:
        lo, hi = nees[0][1]["band"]
        lines += ["", f"position NEES (2 dof), averaged over the seeds every {NEES_EVERY_S:g} s, 95 % band "
                  f"[{lo:.2f}, {hi:.2f}]:"]
        for n, z in nees:
            lines.append(f"{n}: mean {z['mean']:.2f}, median {z['median']:.2f}; inside the band "
                         f"{100 * z['inside']:.0f} % of the time, above {100 * z['above']:.0f} %, "
                         f"below {100 * z['below']:.0f} %")
    cur = current_table(report)
    if cur is not None:
        lines += ["", "current speed (the MA-INS's own std beside its error; z: the second half's mean error in "
                  "that std):", cur]
        for key, what in (("current_bound", "beta_c known exactly"),
                          ("current_bound_cross", "the current across beta_c unknown, as the MA-INS carries it")):
            b = agg.get(key)
            if b is not None:
                lines.append(
                    f"an ideal estimator on the same trajectories (the water velocity known exactly, {what}, the "
                    f"sensors' error models known; tools/analysis/current_bound.py): std "
                    f"{b['std_60s_pct_median']:.1f} % at "
                    f"{GOAL_CURRENT_FIRST_S:g} s, {b['std_2nd_half_pct_median']:.2f} % over the second half, its "
                    f"second-half mean error's std {b['mean_err_std_pct_median']:.2f} %; it meets the "
                    f"{GOAL_CURRENT_FIRST_S:g} s goal on all {b['seeds']} seeds with probability "
                    f"{b['p_first_all_seeds']:.2f}, the {100 * GOAL_CURRENT_MEAN_FRACTION:g} % goal "
                    f"{b['p_mean_all_seeds']:.2f}, both {b['p_both_all_seeds']:.2f}")
        own_line = ideal_own_line(report)
        if own_line is not None:
            lines.append(own_line)
        ratio_line = ideal_ratio_line(report)
        if ratio_line is not None:
            lines.append(ratio_line)
    off = offset_summary(report)
    if off is not None:
        lines += ["", "heading offset A learnt onboard (against the simulator's A; z: the error in the fit's own std "
                  "error):", text_table(offset_rows(report)),
                  f"A's error over {off['seeds']} seeds: RMS {off['err_rms_deg']:.3f} deg, worst "
                  f"{off['err_worst_deg']:.3f} deg; the fit's std error median {off['se_median_deg']:.3f} deg; "
                  f"|z| <= 2 on {off['z_within_2']}/{off['seeds']}, RMS z {off['z_rms']:.2f}; not learnt on "
                  f"{off['not_learnt']} seeds"]
    if report["goals"]:
        lines += ["", "goals:"]
        for g in report["goals"]:
            extra = "".join(f", {k} {fmt(v, '{:.4g}')}" for k, v in g.items() if k not in ("goal", "measured", "met"))
            lines.append(f"  [{'met' if g['met'] else 'NOT met'}] {g['goal']}: measured {fmt(g['measured'], '{:.4g}')}"
                         f"{extra}")
    return "\n".join(lines)


def _first_offset(s: dict[str, Any]) -> tuple[float, dict[str, Any] | None] | None:
    """A seed's true A (deg) and the first A applied during its run (None: none was), or None for a seed whose
    run did not learn its own curve."""
    hc = s.get("heading_cal") or {}
    if not hc.get("transit_s") or not hc.get("true_deg"):
        return None
    offs = hc.get("offsets") or []
    return float(hc["true_deg"][0]), (offs[0] if offs else None)


def offset_rows(report: dict[str, Any]) -> list[list[str]]:
    """Per seed flown with a transit: the simulator's A, the A learnt at the transit's end, its std error, the
    error and its z, and when it was applied."""
    rows = [["seed", "true A deg", "learnt A deg", "std err deg", "error deg", "z", "applied at s"]]
    for s in report["per_seed"]:
        got = _first_offset(s)
        if got is None:
            continue
        true_a, o = got
        if o is None:
            rows.append([str(s["seed"]), f"{true_a:+.3f}", "-", "-", "-", "-", "not learnt"])
            continue
        err = o["A_deg"] - true_a
        rows.append([str(s["seed"]), f"{true_a:+.3f}", f"{o['A_deg']:+.3f}", f"{o['se_deg']:.3f}", f"{err:+.3f}",
                     f"{err / o['se_deg']:+.2f}" if o["se_deg"] > 0 else "-", f"{o['t_s']:.0f}"])
    return rows


def offset_summary(report: dict[str, Any]) -> dict[str, Any] | None:
    """A learnt at the transit's end against the simulator's, over the seeds (None: no seed flew a transit)."""
    got = [g for s in report["per_seed"] if (g := _first_offset(s)) is not None]
    if not got:
        return None
    learnt = [(o["A_deg"] - a, o["se_deg"]) for a, o in got if o is not None]
    err = np.array([e for e, _ in learnt], float)
    se = np.array([x for _, x in learnt], float)
    z = err / se if err.size else err
    return {"seeds": len(got), "learnt": len(learnt), "not_learnt": len(got) - len(learnt),
            "err_rms_deg": float(np.sqrt(np.mean(err ** 2))) if err.size else math.nan,
            "err_worst_deg": float(np.max(np.abs(err))) if err.size else math.nan,
            "se_median_deg": _median(se), "z_within_2": int(np.sum(np.abs(z) <= 2.0)),
            "z_rms": float(np.sqrt(np.mean(z ** 2))) if z.size else math.nan}


def csv_rows(report: dict[str, Any]) -> list[list[str]]:
    rows: list[list[str]] = []
    for s in report["per_seed"]:
        m = s["mission"] or {}
        for n, r in s["strategies"].items():
            k = r.get("ks") or {}
            vals: dict[str, Any] = {
                "seed": s["seed"], "strategy": n, "final_state": m.get("final_state"), "completed": m.get("completed"),
                "items_reached": m.get("items_reached"), "items_total": m.get("items_total"),
                "figure": s["figure"], "figure_t_s": s["figure_t_s"], **{c: r[c] for c in (
                    "figure_m", "figure_pct_distance", "figure_distance_m", "final_error_m",
                    "final_error_pct_distance", "rms_error_m", "max_error_m")},
                "mains_beats_baseline": s["mains_beats_baseline"] if n == "mains" else None,
                "ins_over_mains": s["ins_over_mains"] if n == "mains" else None,
                "ks_D": k.get("D"), "ks_p_ff": k.get("p_ff"), "ks_p_matlab": k.get("p_matlab"),
                "ks_reject": k.get("reject"),
            }
            rows.append(_csv_cells(vals))
        k = s.get("ks_truth")
        if k and "p_matlab" in k:
            rows.append(_csv_cells({c: None for c in CSV_COLUMNS} | {
                "seed": s["seed"], "strategy": "truth", "ks_D": k["D"], "ks_p_ff": k["p_ff"],
                "ks_p_matlab": k["p_matlab"], "ks_reject": k["reject"]}))
    return rows


def _csv_cells(vals: dict[str, Any]) -> list[str]:
    return ["" if vals[c] is None or (isinstance(vals[c], float) and not math.isfinite(vals[c]))
            else repr(vals[c]) if isinstance(vals[c], float) else str(vals[c]) for c in CSV_COLUMNS]


def write_csv(path: Path, report: dict[str, Any]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")  # quotes the figure's name (it holds a comma)
        w.writerow(CSV_COLUMNS)
        w.writerows(csv_rows(report))


def write_png(path: Path, report: dict[str, Any], series: Sequence[dict[str, tuple[np.ndarray, np.ndarray]]]) -> None:
    import matplotlib  # the analysis extra, loaded only to plot (and its file backend chosen first)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # (the extra, once its backend is chosen)
    from matplotlib.ticker import MaxNLocator

    names = report["nav"]
    has_ks = any(r.get("ks") and "p_matlab" in r["ks"] for s in report["per_seed"] for r in s["strategies"].values())
    ncol = 3 if has_ks else 2
    fig, axes = plt.subplots(1, ncol, figsize=(6 * ncol, 5))
    ax0, ax1 = axes[0], axes[1]
    colors = {n: f"C{i}" for i, n in enumerate(names)}
    for n in names:
        pts = [(s["seed"], s["strategies"][n]["figure_pct_distance"]) for s in report["per_seed"]
               if n in s["strategies"]]
        if pts:
            x, y = zip(*pts, strict=True)
            ax0.plot(x, y, "o", color=colors[n], label=n, ms=5)
    if report["has_gap"]:
        ax0.axhline(GOAL_PCT_DISTANCE, color="k", ls="--", lw=1, label=f"goal {GOAL_PCT_DISTANCE:g} %")
    ax0.set_yscale("log")
    ax0.set_xlabel("seed")
    ax0.set_ylabel(f"{report['figure']} [% of distance]")
    ax0.set_title(f"{report['figure']}, per seed")
    for s in series:
        for n, (t, err) in s.items():
            ax1.plot(t, err, color=colors[n], lw=0.6, alpha=0.5)
    for n in names:
        ax1.plot([], [], color=colors[n], label=n)
    ax1.set_yscale("log")
    ax1.set_xlabel("time [s]")
    ax1.set_ylabel("horizontal error against truth [m]")
    ax1.set_title("error against time, every seed")
    if has_ks:
        ax2 = axes[2]
        for j, n in enumerate(names):
            pts = [(s["seed"], s["strategies"][n]["ks"]) for s in report["per_seed"]
                   if n in s["strategies"] and s["strategies"][n].get("ks") and "p_ff" in s["strategies"][n]["ks"]]
            if not pts:
                continue
            x = np.array([p[0] for p in pts], float) + 0.12 * (j - (len(names) - 1) / 2)
            ax2.plot(x, [p[1]["p_ff"] for p in pts], "o", color=colors[n], label=f"{n} p_ff")
            ax2.plot(x, [p[1]["p_matlab"] for p in pts], "^", mfc="none", color=colors[n], label=f"{n} p_matlab")
        ref = [(s["seed"], s["ks_truth"]) for s in report["per_seed"] if s.get("ks_truth") and "p_ff" in s["ks_truth"]]
        if ref:
            ax2.plot([p[0] for p in ref], [p[1]["p_ff"] for p in ref], "kx", label="truth (ref) p_ff")
        ax2.axhline(KS_ALPHA, color="r", ls="--", lw=1, label=f"alpha {KS_ALPHA:g}")
        ax2.set_yscale("log")
        ax2.set_ylim(top=1.5)
        ax2.set_xlabel("seed")
        ax2.set_ylabel("p-value")
        ax2.set_title("2D KS against GPS (p_matlab is capped at 0.2)")
    for ax in axes:
        ax.grid(True, alpha=0.3, which="both")
        ax.legend(fontsize=8)
    for ax in (ax0, *axes[2:]):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    fig.suptitle(f"{report['scenario']}: seeds {report['seeds_text']}, steering on {report['steer_on']}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def code_revision() -> str | None:
    """``git describe --always --dirty`` of the tree the tool runs from (None outside a git work tree): the
    figures depend on the estimators' code as much as on the config, and both change."""
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=10.0, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return (out.stdout.strip() or None) if out.returncode == 0 else None


def evaluation_report(cfg: Config, sc: Scenario, jobs: Sequence[SeedJob], results: Sequence[SeedResult], *,
                      names: Sequence[str], steer_on: str, gap_min_s: float, ins_seeds: Iterable[int], workers: int,
                      wall_s: float, current_goals: bool) -> dict[str, Any]:
    """evaluate.json's content (JSON-ready): the evaluation, the aggregates over the seeds, the goals and
    every seed's record. ``current_goals``: S4's goals judged (the filters started off the true current)."""
    seeds = [j.seed for j in jobs]
    per_seed = [r.summary for r in results]
    has_gap = any(s["gps"]["gap"] is not None for s in per_seed)
    agg = aggregate(per_seed, names)
    figures = sorted({s["figure"] for s in per_seed})
    report: dict[str, Any] = {
        "scenario": sc.name, "description": sc.description, "seeds": seeds, "seeds_text": format_seed_list(seeds),
        "ins_seeds": sorted(ins_seeds) if "ins" in names else [], "nav": list(names), "steer_on": steer_on,
        "duration_s": sc.duration_s, "gap_min_s": gap_min_s, "has_gap": has_gap,
        "figure": " / ".join(figures), "jobs": workers, "wall_time_s": round(wall_s, 2),
        "code_revision": code_revision(), "nav_config": cfg.nav.model_dump(), "aggregate": agg,
        "goals": goals(agg, has_gap, current_goals=current_goals), "per_seed": per_seed,
    }
    return jsonable(report)


def write_outputs(out: Path, report: dict[str, Any], results: Sequence[SeedResult], *, plot: bool = True,
                  page: bool = False) -> None:
    """evaluate.json, evaluate.csv, evaluate.png (``plot``) and report.html / report.md (``page``) into ``out``,
    all or nothing: written beside it and renamed into place."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        (tmp / "evaluate.json").write_text(json.dumps(report, indent=2) + "\n")
        write_csv(tmp / "evaluate.csv", report)
        if plot:
            write_png(tmp / "evaluate.png", report, [r.series for r in results])
        if page:
            write_report_page(tmp, report)
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
