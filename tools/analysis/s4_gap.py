"""S4's gap between the MA-INS and the ideal estimator of the current, located by ablation (``hrc-auv s4-gap``).

S4's goal against the ideal asks the MA-INS's second-half current-speed error (each seed's own sensor errors, the
current across ``beta_c`` unknown as on the vehicle, the curve from an earlier run: ``--heading-cal earlier-run``) to be
within 1.10x the ideal estimator's (``tools/analysis/current_bound.py``'s ``ideal_on_run_errors``, the
``ideal-own-cross`` rows of ``hrc-auv evaluate S4``), and the gap located. Each candidate is measured by an
ablation: the filter is given the truth (or the ideal's model) for that one thing and the ratio is measured
again on the same flights; and two reverse ablations take one advantage away from the ideal instead
(``ideal_without_heading_coupling``, ``ideal_on_learnt_curve``).

How: every seed is flown once (``fly_seed``: the evaluation's own run, ``tools/analysis/evaluation.py``) with a
recorder beside the MA-INS that keeps the very input rows the vehicle tick fed it (the AHRS sample corrected by
the curve in use, the command, the fix as placed), the truth, the AHRS's own heading error, the simulator's GPS
Gauss-Markov state at each fix. S4 is flown open loop (a rudder schedule), so the flight does not depend on the
estimator, and every ablation is a replay of the MA-INS on those rows (``replay``): the filter as the vehicle
runs it (checked against the online estimate of the same flight), or a variant. The variants live in tools, not
in ``app/nav``: a tools-only step (``tools/analysis/s4_replay.py``) built from the filter's own compiled parts,
reading the truth from an oracle array that the vehicle's code path never sees.

Ratio: the RMS over the seeds of the MA-INS's second-half mean error (per cent of the truth's mean there) over
the same RMS of the ideal estimator on the same seeds' errors; "first within 10 %" as ``app/nav/metrics.py``.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from app.config import Config, replace
from app.nav.base import N_INP, Inp
from app.nav.heading_cal import basis
from app.nav.mains import MainsFilter, input_row
from app.nav.metrics import wrap_rad
from drivers.vocab.messages import ActuatorCommand, GpsFix, ImuSample, NavEstimate
from sim.harness import Harness, strategy_init
from sim.scenarios import Scenario
from tools.analysis.current_bound import (
    DT_S,
    VBAR,
    VGM,
    _grid,
    _model,
    _ned_water_velocity,
    _update,
    ideal_on_run_errors,
    run_heading_error_rad,
)
from tools.analysis.evaluation import SeedJob, _seed_config
from tools.analysis.parallel import run_in_processes
from tools.analysis.s4_replay import (
    M_CLAMP_TURNS,
    M_CLAMP_UV,
    M_INS_BPSI,
    M_INS_TRUE,
    N_ORA,
    O_HERR,
    O_TURN,
    O_UR,
    O_VR,
    replay_rows,
)
from tools.analysis.seeds import format_seed_list
from tools.analysis.tables import text_table

WITHIN_FRAC = 0.10  # S4's "first within 10 %"
REPLAY_TOL_MPS = 1e-9  # the as-flown replay against the online estimate (the same compiled parts: bit for bit)
FLIGHT_VERSION = 1  # the cached flight's layout (npz); a mismatch flies again
# the truth columns a replay and its oracles read
TRUTH_KEEP = ("t_s", "north_m", "east_m", "heading_rad", "wave_heading_rad", "ur_mps", "vr_mps", "r_radps",
              "current_speed_mps", "current_dir_rad")


class _Recorder:
    """An estimator beside the MA-INS that keeps its input rows (``app.nav.mains.input_row``'s layout) as the
    tick builds them for the row strategies: the corrected AHRS sample, the command, the placed fix."""

    def __init__(self) -> None:
        self.origin: Any = None
        self.rows: list[np.ndarray] = []
        self._est = NavEstimate(t_s=0.0, strategy="rec", north_m=0.0, east_m=0.0, heading_rad=0.0, u_mps=0.0,
                                v_mps=0.0, r_radps=0.0, current_speed_mps=math.nan, current_dir_rad=math.nan,
                                std_north_m=math.nan, std_east_m=math.nan, lat_deg=0.0, lon_deg=0.0)

    def step(self, imu: ImuSample, cmd: ActuatorCommand, gps: GpsFix | None) -> NavEstimate:
        ne = self.origin.to_ned(gps.lat_deg, gps.lon_deg) if gps is not None and gps.fix_quality > 0 else None
        self.rows.append(input_row(imu, cmd, ne))
        return self._est


@dataclass
class Flight:
    """One seed's S4 flight as the replays need it (``fly_seed``; saved and loaded as npz)."""

    seed: int
    rows: np.ndarray  # (N, N_INP): the MA-INS's input rows as the tick fed them
    truth: dict[str, np.ndarray]  # TRUTH_KEEP, per row
    raw_heading_rad: np.ndarray  # the AHRS's heading before the curve's correction
    ahrs_err_rad: np.ndarray  # the AHRS's Gauss-Markov + white heading error (the curve and the waves out)
    gps_gm_ne_m: np.ndarray  # (N, 2): the simulator's GPS Gauss-Markov error at each fix row, NaN elsewhere
    dev_true_rad: np.ndarray  # the simulator's A..E
    curve_used_rad: np.ndarray  # the curve the tick corrected by (an earlier run's)
    online_vc_mps: np.ndarray  # the online MA-INS's published current speed (the replay's check)
    meta: dict[str, Any] = field(default_factory=dict)

    def save(self, path: Path) -> None:
        arrays = {f"truth_{k}": v for k, v in self.truth.items()}
        tmp = path.with_name(f".{path.name}.part")
        with open(tmp, "wb") as fh:  # written beside and renamed: a reader never sees half a flight
            np.savez_compressed(fh, version=FLIGHT_VERSION, seed=self.seed, rows=self.rows,
                                raw_heading_rad=self.raw_heading_rad, ahrs_err_rad=self.ahrs_err_rad,
                                gps_gm_ne_m=self.gps_gm_ne_m, dev_true_rad=self.dev_true_rad,
                                curve_used_rad=self.curve_used_rad, online_vc_mps=self.online_vc_mps, **arrays)
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> Flight | None:
        with np.load(path) as z:
            if int(z["version"]) != FLIGHT_VERSION:
                return None
            return cls(seed=int(z["seed"]), rows=z["rows"], truth={k: z[f"truth_{k}"] for k in TRUTH_KEEP},
                       raw_heading_rad=z["raw_heading_rad"], ahrs_err_rad=z["ahrs_err_rad"],
                       gps_gm_ne_m=z["gps_gm_ne_m"], dev_true_rad=z["dev_true_rad"],
                       curve_used_rad=z["curve_used_rad"], online_vc_mps=z["online_vc_mps"])


def seed_job(cfg: Config, sc: Scenario, seed: int, *, earlier_circle_s: float = 600.0,
             heading_cal: str = "earlier-run") -> SeedJob:
    """The evaluation's job for one seed, as ``hrc-auv evaluate S4 --heading-cal earlier-run`` builds it."""
    return SeedJob(cfg=cfg, scenario=sc, seed=seed, nav=("mains",), heading_cal=heading_cal,
                   earlier_circle_s=earlier_circle_s)


def fly_seed(job: SeedJob) -> Flight:
    """Fly one seed of S4 as ``hrc-auv evaluate`` does (``evaluation.run_seed``'s config, curve and harness), with
    the recorder beside the MA-INS (a module-level function: it pickles for the worker processes)."""
    cfg, sc, curve = _seed_config(job)
    if sc.schedule is None:
        raise ValueError(f"s4-gap: scenario {sc.name} is flown closed loop; the replays need an open-loop one")
    rec = _Recorder()
    harness = Harness(cfg, sc, seed=job.seed, nav=("mains",), heading_cal=curve, estimators={"rec": rec})
    rec.origin = harness.origin
    gps = harness.world.sensors.gps
    gm: dict[float, tuple[float, float]] = {}

    def keep_gm(ctx: Any, _cmd: ActuatorCommand) -> None:
        if ctx.gps is not None:  # the error process's state the fix was made with
            gm[ctx.t_s] = (gps._gm_n, gps._gm_e)

    res = harness.run(hooks=(keep_gm,))
    rows = np.array(rec.rows, float).reshape(-1, N_INP)
    t = res.column("t_s")
    if rows.shape[0] != t.size:
        raise RuntimeError(f"s4-gap: {rows.shape[0]} recorded rows against {t.size} steps")
    gm_ne = np.full((t.size, 2), np.nan)
    for k in np.flatnonzero(rows[:, Inp.GPS_VALID] != 0.0):
        v = gm.get(float(rows[k, Inp.T]))
        if v is not None:
            gm_ne[k] = v
    raw = np.array([s.heading_rad for s in res.imu], float)
    dev = np.asarray(res.deviation_coeffs_rad, float)
    used = harness.tick.heading_curve
    return Flight(seed=job.seed, rows=rows, truth={k: res.column(k).copy() for k in TRUTH_KEEP},
                  raw_heading_rad=raw,
                  ahrs_err_rad=run_heading_error_rad(raw, res.column("heading_rad"), res.column("wave_heading_rad"),
                                                     dev),
                  gps_gm_ne_m=gm_ne, dev_true_rad=dev,
                  curve_used_rad=np.array([v if used.identified[i] else 0.0 for i, v in enumerate(used.coeffs_rad)]),
                  online_vc_mps=res.nav_array("mains", "current_speed_mps"))


def flight_path(folder: Path, seed: int) -> Path:
    return folder / f"s4_seed{seed}.npz"


def fly_and_save(job: SeedJob, folder: Path) -> Path:
    """``fly_seed`` and the flight saved into ``folder`` at once (a worker's function: a long run keeps what it
    has flown)."""
    path = flight_path(folder, job.seed)
    fly_seed(job).save(path)
    return path


def flights(jobs: Sequence[SeedJob], folder: Path, workers: int, *,
            progress: Callable[[int], None] | None = None) -> dict[int, Flight]:
    """Each job's flight, from ``folder`` when it holds one, else flown (``workers`` processes) and saved there."""
    folder.mkdir(parents=True, exist_ok=True)
    todo = []
    for j in jobs:
        p = flight_path(folder, j.seed)
        if p.is_file() and Flight.load(p) is not None:
            if progress is not None:
                progress(1)
        else:
            todo.append(j)
    if todo:
        run_in_processes(partial(fly_and_save, folder=folder), todo, workers,
                         note=lambda j: f"s4-gap: seed {j.seed}", progress=progress)
    out = {}
    for j in jobs:
        f = Flight.load(flight_path(folder, j.seed))
        if f is None:
            raise RuntimeError(f"s4-gap: the flight of seed {j.seed} in {folder} is of another layout")
        out[j.seed] = f
    return dict(sorted(out.items()))


# --------------------------------------------------------------------------------------------------
# The replay: the MA-INS's own compiled step, with the oracles' hooks
# --------------------------------------------------------------------------------------------------

TURN_RATE_RADPS = math.radians(0.1)  # a turn: the true rate above this (S4's turns are 0.8 deg/s) ...
TURN_TAIL_S = 30.0  # ... and the sway's settling after it (the surge's time constant is 1.7 s)


def replay(cfg: Config, sc: Scenario, rows: np.ndarray, ora: np.ndarray, mode: int) -> np.ndarray:
    """The MA-INS of ``cfg`` started as the harness starts it on ``sc`` (``sim.harness.strategy_init``), over
    ``rows``, with the hooks of ``mode`` reading ``ora``; its published current speed per row."""
    f = MainsFilter(cfg, strategy_init(sc))
    rows = np.ascontiguousarray(rows, float)
    ora = np.ascontiguousarray(ora, float)
    out = np.empty(rows.shape[0])
    k = 0
    while k < rows.shape[0]:
        k = replay_rows(f._fbuf, f._ibuf, rows, ora, int(mode), k, f.M, f.hidx, f.hv, f.model.psi0_rad, out)
        if k < rows.shape[0]:
            f._rebuild()
    return out


# --------------------------------------------------------------------------------------------------
# The ablations
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Ablation:
    """One variant of the replay: what the MA-INS is given (``mode``'s oracles, its config's ``nav`` section,
    its input rows) and the data the ideal runs on."""

    candidate: str  # the candidate cause of the gap it measures
    what: str
    mode: int = 0
    nav: dict[str, Any] = field(default_factory=dict)  # overrides of the filter's [nav]
    # the rows: "as-flown", "true-curve" (the heading corrected by the simulator's own curve), "gps-white" (the
    # fixes less the simulator's Gauss-Markov error)
    rows: str = "as-flown"
    # the ideal's data: "as-flown", or "gps-white" (the same fixes as the rows, its GPS model white)
    ideal: str = "as-flown"


GPS_TINY_FRACTION = 1e-6  # a GPS "without" its correlated part: its state kept, as good as absent
ABLATIONS: dict[str, Ablation] = {
    "as-flown": Ablation("-", "the MA-INS as the vehicle runs it, on the flight's own rows (the reference)"),
    "true-curve": Ablation(
        "(beyond the four) the learnt curve's residual",
        "the AHRS heading corrected by the simulator's own curve, not the earlier run's (the ideal takes it out)",
        rows="true-curve"),
    "ins-true-heading": Ablation(
        "1 the INS feedback", "oracle: the fed-back INS turned by the true heading (the AHRS less its own "
        "Gauss-Markov and white error); the AHRS row as measured", mode=M_INS_TRUE),
    "ins-bpsi": Ablation(
        "1 the INS feedback", "no truth: the INS turned by the AHRS less the filter's b_psi, with b_psi's column "
        "in its position rows (dt J R(psi) [u, v], the ideal's coupling of the heading error to the position)",
        mode=M_INS_BPSI),
    "water-velocity": Ablation(
        "2 (upper bound) the model's water velocity", "oracle: u, v the truth's water velocity at every step",
        mode=M_CLAMP_UV),
    "turns-velocity": Ablation(
        "2 the linearisation at u0 in turns", "oracle: u, v the truth's in the turns (the true rate above 0.1 "
        f"deg/s, and {TURN_TAIL_S:g} s after) only", mode=M_CLAMP_UV | M_CLAMP_TURNS),
    "relinearise-0.5": Ablation(
        "2 the linearisation in heading", "no truth: the operating point rebuilt every 0.5 deg (psi0 grid "
        "0.1 deg) instead of 6 deg", nav={"relinearise_deg": 0.5, "psi0_quantum_deg": 0.1}),
    "gps-white": Ablation(
        "3 the correlated GPS", "both given the fixes less the simulator's Gauss-Markov error and told the GPS "
        "is white (its white part); the ideal again on those fixes", rows="gps-white", ideal="gps-white"),
    "gps-oracle": Ablation(
        "3 the correlated GPS (upper bound)", "oracle, the MA-INS only: the fixes less the simulator's "
        "Gauss-Markov error, told white; the ideal as flown", rows="gps-white"),
    "bias-sim": Ablation(
        "4 heading_bias_* against the simulator", "heading_bias_std_deg 0.3, heading_bias_time_s 300 (the "
        "simulator's heading Gauss-Markov)", nav={"heading_bias_std_deg": 0.3, "heading_bias_time_s": 300.0}),
    "bias-std-0.6": Ablation("4 heading_bias_* (sweep)", "heading_bias_std_deg 0.6", nav={"heading_bias_std_deg": 0.6}),
    "bias-time-1000": Ablation("4 heading_bias_* (sweep)", "heading_bias_time_s 1000",
                               nav={"heading_bias_time_s": 1000.0}),
    "current-q-third": Ablation(
        "(beyond the four) the current's process", "nav.noise.q_vc_mps_rthz a third (0.0001): the ideal's current "
        "is a constant mean and a bounded 0.005 m/s wander, the MA-INS's a random walk of 0.014 m/s over S4",
        nav={"noise": {"q_vc_mps_rthz": 0.0001}}),
    "bpsi+turns": Ablation(
        "1+2 together", "ins-bpsi and turns-velocity together",
        mode=M_INS_BPSI | M_CLAMP_UV | M_CLAMP_TURNS),
    "bpsi+water": Ablation(
        "1+2 the ideal's two advantages", "ins-bpsi and water-velocity together: the ideal's coupling of the "
        "heading error to the position and its water velocity, no truth of the heading error",
        mode=M_INS_BPSI | M_CLAMP_UV),
    "curve+water": Ablation(
        "(beyond the four) the curve's residual", "true-curve and water-velocity together: whether the learnt curve "
        "(its A from the MA-INS's own water velocity on an earlier mission's legs) makes up for a bias of that "
        "velocity", mode=M_CLAMP_UV, rows="true-curve"),
    "bpsi+curve": Ablation(
        "1 and the curve's residual", "ins-bpsi on the rows corrected by the simulator's own curve: the coupling "
        "on the data the ideal sees", mode=M_INS_BPSI, rows="true-curve"),
    "all-oracles": Ablation(
        "1+2+curve", "true-curve, ins-true-heading and water-velocity together", mode=M_INS_TRUE | M_CLAMP_UV,
        rows="true-curve"),
}
DEFAULT_ABLATIONS = tuple(ABLATIONS)


def oracle_array(fl: Flight) -> np.ndarray:
    """The oracle columns (``O_*``) of a flight: what the hooks read, per row."""
    tr = fl.truth
    t = tr["t_s"]
    turning = np.abs(tr["r_radps"]) > TURN_RATE_RADPS
    # a turn and its tail: every row within TURN_TAIL_S after a turning row
    last = np.where(turning, t, -np.inf)
    last = np.maximum.accumulate(last)
    ora = np.zeros((t.size, N_ORA))
    ora[:, O_HERR] = fl.ahrs_err_rad
    ora[:, O_UR] = tr["ur_mps"]
    ora[:, O_VR] = tr["vr_mps"]
    ora[:, O_TURN] = (t - last <= TURN_TAIL_S).astype(float)
    return ora


def variant_rows(fl: Flight, how: str) -> np.ndarray:
    """The input rows of a variant (``Ablation.rows``)."""
    rows = fl.rows.copy()
    if how == "true-curve":
        dev = basis(fl.truth["heading_rad"]) @ fl.dev_true_rad
        rows[:, Inp.HEADING] = wrap_rad(fl.raw_heading_rad - dev)
    elif how == "gps-white":
        k = np.flatnonzero(rows[:, Inp.GPS_VALID] != 0.0)
        rows[k, Inp.GPS_N] -= fl.gps_gm_ne_m[k, 0]
        rows[k, Inp.GPS_E] -= fl.gps_gm_ne_m[k, 1]
    elif how != "as-flown":
        raise ValueError(f"s4-gap: rows {how!r}")
    return rows


def white_gps_nav(cfg: Config) -> dict[str, Any]:
    """The filter's [nav] for a GPS without its correlated part: the white part's variance, its state idle."""
    return {"gps_variance_m2": (1.0 - cfg.nav.gps_correlated_fraction) * cfg.nav.gps_variance_m2,
            "gps_correlated_fraction": GPS_TINY_FRACTION}


def current_figures(t_s: np.ndarray, est_mps: np.ndarray, true_mps: np.ndarray) -> dict[str, float]:
    """S4's figures of one estimate of the current speed, as ``app/nav/metrics.py`` takes them: the second
    half's mean error (per cent of the truth's mean there) and the first time within 10 % (inf: never)."""
    half = t_s.size // 2
    mean_err = float(np.mean(est_mps[half:]) / np.mean(true_mps[half:]) - 1.0)
    within = np.flatnonzero(np.abs(est_mps - true_mps) <= WITHIN_FRAC * np.abs(true_mps))
    return {"err_pct": 100.0 * mean_err,
            "first_s": float(t_s[within[0]] - t_s[0]) if within.size else math.inf}


def ideal_figures(cfg: Config, sc: Scenario, fl: Flight, rows: np.ndarray, gps_white: bool) -> dict[str, float]:
    """The ideal estimator on this flight's own errors (``ideal_on_run_errors``, the current across ``beta_c``
    unknown: ``hrc-auv evaluate``'s ``ideal-own-cross``), on the fixes of ``rows``; ``gps_white``: its GPS model
    the white part alone."""
    tr = fl.truth
    k = np.flatnonzero(rows[:, Inp.GPS_VALID] != 0.0)
    vc0 = sc.nav_init.current_speed_mps if sc.nav_init.current_speed_mps is not None else sc.current_speed_mps
    vc0_std = (sc.nav_init.current_speed_std_mps if sc.nav_init.current_speed_std_mps is not None
               else cfg.nav.noise.p0_vc_mps)
    icfg = cfg
    if gps_white:
        g = cfg.sensors.gps
        icfg = replace(cfg, {"sensors": {"gps": {
            "horizontal_variance_m2": (1.0 - g.correlated_fraction) * g.horizontal_variance_m2,
            "correlated_fraction": GPS_TINY_FRACTION}}})
    own = ideal_on_run_errors(
        icfg, tr["t_s"], tr["heading_rad"], fl.ahrs_err_rad, tr["ur_mps"], tr["vr_mps"],
        (float(tr["north_m"][0]), float(tr["east_m"][0])), rows[k, Inp.T], rows[k][:, [Inp.GPS_N, Inp.GPS_E]],
        tr["current_speed_mps"], beta_c_rad=math.radians(sc.current_dir_deg), vc0_mps=vc0, vc0_std_mps=vc0_std,
        within_frac=WITHIN_FRAC, cross_current_std_mps=vc0_std if cfg.nav.bias_states else 0.0)
    return {"err_pct": 100.0 * own.mean_err_2nd_half_frac,
            "first_s": own.first_within_s if math.isfinite(own.first_within_s) else math.inf}


def ideal_without_heading_coupling(cfg: Config, sc: Scenario, fl: Flight) -> dict[str, float]:
    """The reverse ablation of candidate 1: the ideal estimator on this flight's own errors (as ``ideal_figures``)
    with its one structural advantage on the heading taken away, the heading error's effect on the position
    (``d dp / dt = -J w e``: ``F``'s heading-error columns on the position rows) left out of its model, as the
    MA-INS's fed-back INS rows leave ``b_psi`` out. The data still carry the error; the estimator takes the AHRS
    heading for the true one."""
    tr = fl.truth
    t = tr["t_s"]
    k = np.flatnonzero(fl.rows[:, Inp.GPS_VALID] != 0.0)
    vc0 = sc.nav_init.current_speed_mps if sc.nav_init.current_speed_mps is not None else sc.current_speed_mps
    vc0_std = (sc.nav_init.current_speed_std_mps if sc.nav_init.current_speed_std_mps is not None
               else cfg.nav.noise.p0_vc_mps)
    dt = np.diff(t, append=t[-1])
    w_run = _ned_water_velocity(tr["heading_rad"] + fl.ahrs_err_rad, tr["ur_mps"], tr["vr_mps"])
    dr_n = tr["north_m"][0] + np.concatenate(([0.0], np.cumsum(w_run[0, :-1] * dt[:-1])))
    dr_e = tr["east_m"][0] + np.concatenate(([0.0], np.cumsum(w_run[1, :-1] * dt[:-1])))
    grid, idx = _grid(t)
    y_at: dict[int, np.ndarray] = {}
    for j in k:
        g = int(np.clip(np.searchsorted(grid, fl.rows[j, Inp.T] - 0.5 * DT_S), 0, grid.size - 1))
        y_at[g] = np.array([[fl.rows[j, Inp.GPS_N] - dr_n[j]], [fl.rows[j, Inp.GPS_E] - dr_e[j]]])
    m = _model(cfg, math.radians(sc.current_dir_deg), vc0_std, vc0_std if cfg.nav.bias_states else 0.0)
    F, P = m.F, m.P0  # F's heading-error columns stay 0: the coupling left out
    xh = np.zeros((P.shape[0], 1))
    xh[VBAR] = vc0
    est = np.empty(grid.size)
    for g in range(grid.size):
        if g > 0:
            xh = F @ xh
            P = F @ P @ F.T + m.Qd
        if g in y_at:
            xh, P = _update(xh, P, m.H, y_at[g], m.r_var)
        est[g] = xh[VBAR, 0] + xh[VGM, 0]
    return current_figures(grid, est, tr["current_speed_mps"][idx])


def ideal_on_learnt_curve(cfg: Config, sc: Scenario, fl: Flight) -> dict[str, float]:
    """The ideal estimator (as ``ideal_figures``) on the heading the MA-INS had: the AHRS corrected by the learnt
    curve, not the simulator's, so the curve's residual is in its heading error (and not in its model, which still
    takes that error for the sensor's 0.3 deg Gauss-Markov): the ideal on the MA-INS's own heading data."""
    tr = fl.truth
    herr = wrap_rad(fl.rows[:, Inp.HEADING] - tr["heading_rad"] - tr["wave_heading_rad"])
    twin = Flight(seed=fl.seed, rows=fl.rows, truth=tr, raw_heading_rad=fl.raw_heading_rad, ahrs_err_rad=herr,
                  gps_gm_ne_m=fl.gps_gm_ne_m, dev_true_rad=fl.dev_true_rad, curve_used_rad=fl.curve_used_rad,
                  online_vc_mps=fl.online_vc_mps)
    return ideal_figures(cfg, sc, twin, fl.rows, False)


def run_variant(cfg: Config, sc: Scenario, fl: Flight, name: str) -> dict[str, Any]:
    """One seed, one variant: the MA-INS's figures and the ideal's beside them."""
    ab = ABLATIONS[name]
    nav = dict(ab.nav)
    if ab.rows == "gps-white":
        nav.update(white_gps_nav(cfg))
    fcfg = replace(cfg, {"nav": nav}) if nav else cfg
    rows = variant_rows(fl, ab.rows)
    vc = replay(fcfg, sc, rows, oracle_array(fl), ab.mode)
    t, true_vc = fl.truth["t_s"], fl.truth["current_speed_mps"]
    out: dict[str, Any] = {"seed": fl.seed, "mains": current_figures(t, vc, true_vc),
                           "ideal": ideal_figures(cfg, sc, fl, rows if ab.ideal == "gps-white" else fl.rows,
                                                  ab.ideal == "gps-white")}
    if name == "as-flown":  # the replay against the flight's own online estimate
        out["replay_max_diff_mps"] = float(np.max(np.abs(vc - fl.online_vc_mps)))
    return out


def _rms(v: Sequence[float]) -> float:
    a = np.asarray(v, float)
    return float(np.sqrt(np.mean(a * a)))


def summarise(per_seed: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """A variant over the seeds: both RMS, their ratio, the medians of the first time within 10 %."""
    m = _rms([s["mains"]["err_pct"] for s in per_seed])
    i = _rms([s["ideal"]["err_pct"] for s in per_seed])
    return {"seeds": len(per_seed), "mains_rms_pct": m, "ideal_rms_pct": i, "ratio": m / i if i > 0.0 else math.nan,
            "mains_first_median_s": float(np.median([s["mains"]["first_s"] for s in per_seed])),
            "ideal_first_median_s": float(np.median([s["ideal"]["first_s"] for s in per_seed]))}


def fingerprint(cfg: Config, fl: Flight, name: str) -> str:
    """What a variant's result depends on: the flight's rows and truth, the config, the variant, the code of the
    replay, the filter and the ideal (a kept result is used again only for the same)."""
    h = hashlib.sha256()
    for a in (fl.rows, fl.ahrs_err_rad, fl.gps_gm_ne_m, fl.dev_true_rad, *fl.truth.values()):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(json.dumps(cfg.model_dump(), sort_keys=True, default=str).encode())
    h.update(repr(ABLATIONS[name]).encode())
    root = Path(__file__).resolve().parents[2]
    for rel in _CODE:
        h.update((root / rel).read_bytes())
    for fn in (run_variant, variant_rows, oracle_array, current_figures, ideal_figures, white_gps_nav, replay):
        h.update(inspect.getsource(fn).encode())
    return h.hexdigest()[:16]


# the code a replay runs beside this module's functions (``fingerprint``)
_CODE = ("tools/analysis/s4_replay.py", "tools/analysis/current_bound.py", "app/nav/mains.py", "app/nav/kfcore.py",
         "app/nav/ins.py", "app/nav/vdnm.py", "app/nav/model3dof.py", "app/nav/base.py")


BOOTSTRAP_DRAWS = 2000  # resamples of the seeds for a share's interval
SHARE_INTERVAL = (0.16, 0.84)  # its quantiles: one standard error each side, were it Gaussian


def _ratio_of(rows: Sequence[dict[str, Any]], idx: np.ndarray) -> np.ndarray:
    """The ratio of the two RMS over the seeds ``idx`` (one resample per row of ``idx``)."""
    m = np.array([r["mains"]["err_pct"] for r in rows])[idx]
    i = np.array([r["ideal"]["err_pct"] for r in rows])[idx]
    return np.sqrt(np.mean(m * m, axis=-1)) / np.sqrt(np.mean(i * i, axis=-1))


def share_interval(base: Sequence[dict[str, Any]], var: Sequence[dict[str, Any]]) -> list[float]:
    """A variant's share of the gap over resamples of the seeds (the same seeds for the as-flown ratio and the
    variant's: paired), at ``SHARE_INTERVAL``: how much of a share is the seeds' draw. Few seeds, a wide interval."""
    n = len(base)
    idx = np.random.default_rng(0).integers(0, n, size=(BOOTSTRAP_DRAWS, n))
    r0, r = _ratio_of(base, idx), _ratio_of(var, idx)
    with np.errstate(divide="ignore", invalid="ignore"):
        share = (r0 - r) / (r0 - 1.0)
    share = share[np.isfinite(share)]
    return [float(np.quantile(share, q)) for q in SHARE_INTERVAL] if share.size else [math.nan, math.nan]


def reverse_interval(base: Sequence[dict[str, Any]], rev: Sequence[dict[str, float]]) -> list[float]:
    """The reverse ablation's share, ``(RMS_nc / RMS_ideal - 1) / (ratio_as_flown - 1)``, over the same resamples
    of the seeds as ``share_interval``."""
    n = len(base)
    idx = np.random.default_rng(0).integers(0, n, size=(BOOTSTRAP_DRAWS, n))
    r0 = _ratio_of(base, idx)
    i = np.array([b["ideal"]["err_pct"] for b in base])[idx]
    nc = np.array([r["err_pct"] for r in rev])[idx]
    with np.errstate(divide="ignore", invalid="ignore"):
        share = (np.sqrt(np.mean(nc * nc, axis=-1)) / np.sqrt(np.mean(i * i, axis=-1)) - 1.0) / (r0 - 1.0)
    share = share[np.isfinite(share)]
    return [float(np.quantile(share, q)) for q in SHARE_INTERVAL] if share.size else [math.nan, math.nan]


def gap_report(cfg: Config, sc: Scenario, fl: dict[int, Flight], names: Sequence[str], *,
               progress: Callable[[int], None] | None = None, results: Path | None = None) -> dict[str, Any]:
    """Every variant over every flight: per seed, the summary, and each variant's share of the as-flown gap
    (``(ratio_as_flown - ratio) / (ratio_as_flown - 1)``: 1 closes it, above 1 overshoots to below the ideal).
    ``results``: a JSON-lines file of (seed, variant, fingerprint) records: those found are not replayed again,
    the new ones are appended as they are done (a long run keeps what it has)."""
    names = ["as-flown", *[n for n in names if n != "as-flown"]]
    kept: dict[tuple[int, str, str], dict[str, Any]] = {}
    if results is not None and results.is_file():
        for line in results.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                kept[(r["seed"], r["variant"], r["fingerprint"])] = r["result"]
    variants: dict[str, Any] = {}
    if progress is not None:
        progress(0)
    for name in names:
        per = []
        for seed, f in fl.items():
            key = (seed, name, fingerprint(cfg, f, name))
            r = kept.get(key)
            if r is None:
                r = run_variant(cfg, sc, f, name)
                if results is not None:
                    with open(results, "a") as fh:
                        fh.write(json.dumps({"seed": seed, "variant": name, "fingerprint": key[2],
                                             "result": r}) + "\n")
            per.append(r)
            if progress is not None:
                progress(1)
        variants[name] = {"candidate": ABLATIONS[name].candidate, "what": ABLATIONS[name].what,
                          "summary": summarise(per), "per_seed": per}
    r0 = variants["as-flown"]["summary"]["ratio"]
    base = variants["as-flown"]["per_seed"]
    for v in variants.values():
        r = v["summary"]["ratio"]
        v["summary"]["share_of_gap"] = (r0 - r) / (r0 - 1.0) if r0 != 1.0 else math.nan
        v["summary"]["share_interval"] = share_interval(base, v["per_seed"])
    # the reverse ablation of candidate 1: the ideal without its heading coupling, against the ideal
    rev = [ideal_without_heading_coupling(cfg, sc, f) for f in fl.values()]
    i_rms = variants["as-flown"]["summary"]["ideal_rms_pct"]
    r_rev = _rms([r["err_pct"] for r in rev]) / i_rms if i_rms > 0.0 else math.nan
    reverse = {"what": "the ideal with the heading error's effect on the position left out of its model (as the "
                       "MA-INS's INS rows leave b_psi out), against the ideal: the gap that one advantage makes",
               "per_seed": rev, "rms_pct": _rms([r["err_pct"] for r in rev]), "ratio_to_ideal": r_rev,
               "first_median_s": float(np.median([r["first_s"] for r in rev])),
               "share_of_gap": (r_rev - 1.0) / (r0 - 1.0) if r0 != 1.0 else math.nan,
               "share_interval": reverse_interval(base, rev)}
    # the ideal on the MA-INS's own heading (the learnt curve's residual in it): the ratio against that ideal
    lc = [ideal_on_learnt_curve(cfg, sc, f) for f in fl.values()]
    lc_rms = _rms([r["err_pct"] for r in lc])
    learnt = {"what": "the ideal on the heading the MA-INS had (the AHRS corrected by the learnt curve: its residual "
                      "in the ideal's heading error, not in its model)", "per_seed": lc, "rms_pct": lc_rms,
              "mains_ratio": variants["as-flown"]["summary"]["mains_rms_pct"] / lc_rms if lc_rms > 0.0 else math.nan,
              "first_median_s": float(np.median([r["first_s"] for r in lc]))}
    check = [s.get("replay_max_diff_mps", math.nan) for s in variants["as-flown"]["per_seed"]]
    if not max(check) <= REPLAY_TOL_MPS:
        raise RuntimeError(f"s4-gap: the as-flown replay is {max(check):.3g} m/s off the flight's online MA-INS: "
                           "the replay's step is not the vehicle's (a stale compiled cache of "
                           "tools/analysis/s4_replay.py after a change of app/nav/mains.py: touch it)")
    return {"scenario": sc.name, "seeds": sorted(fl), "replay_max_diff_mps": float(np.max(check)),
            "variants": variants, "ideal_without_heading_coupling": reverse, "ideal_on_learnt_curve": learnt}


def _reverse_line(report: dict[str, Any]) -> str:
    r = report["ideal_without_heading_coupling"]
    return (f"reverse, candidate 1: the ideal without the heading error's effect on the position in its model "
            f"(the data unchanged): RMS {r['rms_pct']:.2f} %, {r['ratio_to_ideal']:.3f}x the ideal's, "
            f"{100 * r['share_of_gap']:+.0f} % of the as-flown gap ({100 * r['share_interval'][0]:+.0f}.."
            f"{100 * r['share_interval'][1]:+.0f}); first within 10 % median "
            f"{r['first_median_s']:.0f} s")


def _learnt_line(report: dict[str, Any]) -> str:
    r = report["ideal_on_learnt_curve"]
    return (f"the ideal on the MA-INS's own heading (the learnt curve's residual in it, not in its model): RMS "
            f"{r['rms_pct']:.2f} %; the as-flown MA-INS {r['mains_ratio']:.3f}x that; first within 10 % median "
            f"{r['first_median_s']:.0f} s")


def format_gap(report: dict[str, Any]) -> str:
    """The tables: per variant over the seeds, then per seed the second-half error of each variant."""
    v = report["variants"]
    rows = [["variant", "candidate", "ratio", "share (68 %)", "MA-INS RMS %", "ideal RMS %", "MA first med s",
             "ideal first med s"]]
    for name, a in v.items():
        s = a["summary"]
        lo, hi = s["share_interval"]
        rows.append([name, a["candidate"], f"{s['ratio']:.3f}", "-" if name == "as-flown" else
                     f"{100 * s['share_of_gap']:+.0f} % ({100 * lo:+.0f}..{100 * hi:+.0f})",
                     f"{s['mains_rms_pct']:.2f}", f"{s['ideal_rms_pct']:.2f}",
                     f"{s['mains_first_median_s']:.0f}", f"{s['ideal_first_median_s']:.0f}"])
    seeds = report["seeds"]
    rev = report["ideal_without_heading_coupling"]["per_seed"]
    per = [["seed", "ideal %", "ideal-nc %", *v.keys()]]
    for j, seed in enumerate(seeds):
        per.append([str(seed), f"{v['as-flown']['per_seed'][j]['ideal']['err_pct']:+.2f}", f"{rev[j]['err_pct']:+.2f}",
                    *[f"{a['per_seed'][j]['mains']['err_pct']:+.2f}" for a in v.values()]])
    lines = [f"{report['scenario']}, seeds {format_seed_list(seeds)}: the MA-INS's second-half mean current-speed "
             "error against the ideal estimator's on the same seeds' errors (the current across beta_c unknown); "
             f"the as-flown replay within {report['replay_max_diff_mps']:.1e} m/s of the online estimate", "",
             text_table(rows), "", _reverse_line(report), _learnt_line(report), "",
             "ratio: RMS over the seeds of the MA-INS's second-half error over the ideal's; "
             "share: the part of the as-flown ratio's excess over 1 the variant closes, in brackets its 16-84 % over "
             f"{BOOTSTRAP_DRAWS} resamples of the seeds (paired)", "",
             "per seed, second-half mean error % (the ideal as flown, ideal-nc without its heading coupling; a "
             "variant's own ideal in the JSON):",
             text_table(per), "", "variants:"]
    lines += [f"  {n}: {a['what']}" for n, a in v.items()]
    return "\n".join(lines)
