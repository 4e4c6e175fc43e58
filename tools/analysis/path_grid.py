"""The path-following grid of the path-following goals (docs/path-following.md): plans x currents x directions x seeds,
each flown in-process with the app's guidance (fillets, crab feed-forward, integral LOS) and with the paper's
(plain LOS), steering on the MA-INS, and held against the goals:

- ``mean_xt``: the steady mean cross-track offset at most ``MEAN_XT_GOAL_M`` in magnitude on every leg (the
  estimate's track: what the guidance steers on; the truth's beside it);
- ``path_rms``: the RMS distance from the vehicle's own path (its fillets; plain LOS: the polyline) at most
  ``PATH_RMS_GOAL_M`` on every leg;
- ``plan_max``: the largest distance from the planned polyline at most what the fillets need (the largest arc's
  offset from its legs, ``Fillet.offset_from_legs_m``: 0.29 R at a 90 deg corner), or a crossing flown as a loop
  needs (the loop's largest distance from the polyline, ``UTurn.offset_from_plan_m``: 1.83 R beyond the line ends
  of a lawnmower's 300 m crossing at R = 183 m), plus ``PLAN_MAX_MARGIN_M``;
- ``time``: the mission no longer than with plain LOS (the same plan, current and seed).

``fly_case`` flies one case (a ``GridRow``); ``grid_cases`` enumerates a size; ``summarise`` and ``format_table``
give the table, plain LOS beside the app's guidance. A library: no printing (``hrc-auv path-grid`` prints).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from app.config import CONFIG_DIR, Config
from app.config import replace as replace_config
from app.guidance.fillet import Fillet
from app.mission import item_has_position
from sim.harness import Harness, MissionController, RunResult
from sim.scenarios import PAPER_GUIDANCE, get_scenario, plan_scenario
from tools.analysis.legs import LegFigures, leg_tracks
from tools.errors import InputError

MEAN_XT_GOAL_M = 1.0  # the goal: steady mean cross-track offset on every leg
PATH_RMS_GOAL_M = 10.0  # the goal: distance from the vehicle's own fillet path, RMS
PLAN_MAX_MARGIN_M = 10.0  # the goal: largest distance from the polyline beyond what the fillet needs

PLANS = {"S2": CONFIG_DIR / "missions" / "a_to_e.plan", "demo": CONFIG_DIR / "missions" / "demo.plan",
         "lawnmower": CONFIG_DIR / "missions" / "lawnmower.plan"}
GUIDANCES = ("app", "paper")  # the app's defaults; the paper's (config/profiles/paper.toml)


class PathGridInputError(InputError):
    """A plan, current or size the grid cannot fly."""


@dataclass(frozen=True, slots=True)
class GridSize:
    plans: tuple[str, ...]  # names in PLANS or paths to plan files
    currents_mps: tuple[float, ...]
    dirs_deg: tuple[float, ...]
    seeds: tuple[int, ...]
    duration_s: float | None = None  # None: the plan's own length (sim.scenarios.plan_scenario)
    steer_on: str = "mains"


# the goals' grid: 3 plans x 3 currents x 4 directions x 3 seeds, each flown both ways (216 runs)
FULL = GridSize(tuple(PLANS), (0.1, 0.2, 0.3), (0.0, 90.0, 180.0, 270.0), (1, 2, 3))
# a first look (``--size small``): the demo plan's two legs and one corner, one current across the first leg, both
# ways, steering on truth (no estimator: a minute); make test flies the same on the shorter test plan
SMALL = GridSize(("demo",), (0.2,), (90.0,), (1,), duration_s=600.0, steer_on="truth")


@dataclass(frozen=True, slots=True)
class GridCase:
    plan: str
    guidance: str
    current_mps: float
    dir_deg: float
    seed: int
    duration_s: float | None = None
    steer_on: str = "mains"


@dataclass(frozen=True, slots=True)
class GridRow:
    case: GridCase
    complete: bool
    mission_s: float  # the time to COMPLETE (NaN: not completed within the run)
    legs: int  # legs with a steady part, on the estimate's track
    mean_xt_worst_m: float  # the largest |mean cross-track| over the legs' steady parts, the estimate's track
    mean_xt_worst_truth_m: float
    path_rms_worst_m: float  # the largest per-leg RMS distance from its own path (estimate)
    plan_max_m: float  # the largest distance from the planned polyline (truth)
    plan_allow_m: float  # what the fillets need plus PLAN_MAX_MARGIN_M
    wall_s: float

    @property
    def mean_xt_ok(self) -> bool:
        return self.mean_xt_worst_m <= MEAN_XT_GOAL_M

    @property
    def path_rms_ok(self) -> bool:
        return self.path_rms_worst_m <= PATH_RMS_GOAL_M

    @property
    def plan_max_ok(self) -> bool:
        return self.plan_max_m <= self.plan_allow_m


def plan_path(name: str) -> Path:
    p = PLANS.get(name, Path(name))
    if not p.is_file():
        raise PathGridInputError(f"plan {name!r}: not one of {', '.join(PLANS)} nor a plan file")
    return p


def grid_cases(size: GridSize, guidances: Sequence[str] = GUIDANCES) -> list[GridCase]:
    """Every case of ``size``, both guidances of a (plan, current, direction, seed) next to each other."""
    for g in guidances:
        if g not in GUIDANCES:
            raise PathGridInputError(f"guidance {g!r}: one of {', '.join(GUIDANCES)}")
    for p in size.plans:
        plan_path(p)
    return [GridCase(p, g, v, d, s, size.duration_s, size.steer_on) for p in size.plans for v in size.currents_mps
            for d in size.dirs_deg for s in size.seeds for g in guidances]


def _worst(rows: Sequence[LegFigures], attr: str) -> float:
    return _maxf([abs(getattr(r, attr)) for r in rows])


def _fly(cfg: Config, case: GridCase) -> tuple[RunResult, MissionController]:
    """One case flown in-process in S2's sea (sea state 2) with the case's current. Its length is the plan's for
    the guidance flown (plain LOS: no loops, so not the app's longer run; the harness flies the whole length)."""
    plan_cfg = cfg if case.guidance == "app" else replace_config(cfg, {"guidance": {"fillet_turns": False}})
    sc = plan_scenario(get_scenario("S2", cfg), plan_path(case.plan), plan_cfg)
    sc = sc.with_overrides(current_speed_mps=case.current_mps, current_dir_deg=case.dir_deg,
                           duration_s=case.duration_s)
    if case.guidance == "paper":
        sc = replace(sc, profiles=(PAPER_GUIDANCE,))
    nav = [] if case.steer_on == "truth" else [case.steer_on]
    mc = MissionController(cfg, sc, steer_on=case.steer_on, record=False)
    return Harness(cfg, sc, seed=case.seed, nav=nav, controller=mc).run(), mc


def fly_case(cfg: Config, case: GridCase) -> GridRow:
    """One case flown in-process in S2's sea (sea state 2) with the case's current: its figures."""
    t0 = time.perf_counter()
    res, mc = _fly(cfg, case)
    return _row(case, res, mc, t0)


def _row(case: GridCase, res: RunResult, mc: MissionController, t0: float) -> GridRow:
    legs = leg_tracks(res, mc)
    est = legs.get(case.steer_on, legs.get("truth", []))
    truth = legs.get("truth", [])
    done = [tr.t_s for tr in mc.log.transitions if tr.to_state.name == "COMPLETE"]
    start = [tr.t_s for tr in mc.log.transitions if tr.to_state.name == "RUNNING"]
    need = max([f.offset_from_legs_m for f in mc.mission.fillets.values()]
               + [u.offset_from_plan_m for u in mc.mission.loops.values()], default=0.0)
    return GridRow(case=case, complete=bool(done), mission_s=done[0] - start[0] if done and start else math.nan,
                   legs=sum(1 for r in est if r.steady_samples > 0),
                   mean_xt_worst_m=_worst(est, "mean_xt_m"), mean_xt_worst_truth_m=_worst(truth, "mean_xt_m"),
                   path_rms_worst_m=_worst(est, "rms_from_path_m"), plan_max_m=_worst(truth, "max_from_plan_m"),
                   plan_allow_m=need + PLAN_MAX_MARGIN_M, wall_s=time.perf_counter() - t0)


@dataclass(frozen=True)
class CaseTrack:
    """One case as flown, for the figure: its figures, the plan's points (the launch point first, NED m), the
    arcs flown (the app's guidance: its fillets and its loops' arcs) and the tracks (time s, north m, east m) of
    the truth and of the estimate steered on (None: steered on truth)."""

    row: GridRow
    plan_ne: list[tuple[float, float]]
    fillets: list[Fillet]
    truth: np.ndarray
    estimate: np.ndarray | None


def fly_track(cfg: Config, case: GridCase) -> CaseTrack:
    """``fly_case``, keeping the track: the mission's part (from its start to its end), for ``plot_tracks``."""
    t0 = time.perf_counter()
    res, mc = _fly(cfg, case)
    row = _row(case, res, mc, t0)
    started = [tr.t_s for tr in mc.log.transitions if tr.to_state.name == "RUNNING"]
    done = [tr.t_s for tr in mc.log.transitions if tr.to_state.name == "COMPLETE"]
    t = res.column("t_s")
    keep = (t >= (started[0] if started else 0.0)) & (t <= (done[0] if done else math.inf))
    truth = np.column_stack((t, res.column("north_m"), res.column("east_m")))[keep]
    est = None
    if case.steer_on in res.nav:
        est = np.column_stack((t, res.nav_array(case.steer_on, "north_m"), res.nav_array(case.steer_on, "east_m")))
        est = est[keep]
    launch = (float(truth[0, 1]), float(truth[0, 2])) if len(truth) else (0.0, 0.0)
    pts = [launch] + [(it.north_m, it.east_m) for it in mc.mission.items if item_has_position(it)]
    arcs = list(mc.mission.fillets.values()) + [f for u in mc.mission.loops.values() for f in u.arcs]
    return CaseTrack(row, pts, arcs, truth, est)


def arc_points(f: Fillet, n: int = 40) -> np.ndarray:
    """Points along an arc flown, from its tangent point in to its tangent point out (north, east)."""
    cn, ce = f.center_ne
    a0 = math.atan2(f.in_ne[1] - ce, f.in_ne[0] - cn)
    a1 = math.atan2(f.out_ne[1] - ce, f.out_ne[0] - cn)
    sweep = (a1 - a0 + math.pi) % (2.0 * math.pi) - math.pi  # the short way round: a fillet turns under 180 deg
    a = a0 + sweep * np.linspace(0.0, 1.0, n)
    return np.column_stack((cn + f.radius_m * np.cos(a), ce + f.radius_m * np.sin(a)))


def plot_tracks(tracks: Sequence[CaseTrack], path: Path) -> Path:
    """One panel per case, side by side (the app's guidance and plain LOS on the same plan, current and seed):
    the planned polyline, the arcs the app's guidance flies, the true track and the estimate steered on, east
    to the right and north up, with the case's worst figures in each title. A PNG at ``path``."""
    import matplotlib  # the analysis extra, loaded only to plot (and its file backend chosen first)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # (the extra, once its backend is chosen)

    fig, axes = plt.subplots(1, len(tracks), figsize=(6.5 * len(tracks), 6.5), squeeze=False, sharex=True,
                             sharey=True)
    for ax, tr in zip(axes[0], tracks, strict=True):
        c, r = tr.row.case, tr.row
        plan = np.array(tr.plan_ne)
        ax.plot(plan[:, 1], plan[:, 0], "k--", lw=1.0, label="plan")
        for k, f in enumerate(tr.fillets):
            arc = arc_points(f)
            ax.plot(arc[:, 1], arc[:, 0], color="tab:green", lw=2.0, label="arcs flown" if k == 0 else None)
        ax.plot(tr.truth[:, 2], tr.truth[:, 1], color="tab:blue", lw=1.2, label="truth")
        if tr.estimate is not None:
            ax.plot(tr.estimate[:, 2], tr.estimate[:, 1], color="tab:orange", lw=0.8, ls=":",
                    label=f"estimate ({c.steer_on})")
        name = "app guidance (fillets, crab feed-forward, ILOS)" if c.guidance == "app" else "plain LOS (paper)"
        ax.set_title(f"{name}\n{Path(c.plan).stem}, current {c.current_mps:g} m/s to {c.dir_deg:g} deg, seed "
                     f"{c.seed}\nworst |mean xt| {r.mean_xt_worst_m:.2f} m, path RMS {r.path_rms_worst_m:.1f} m, "
                     f"plan max {r.plan_max_m:.0f} m, {r.mission_s:.0f} s", fontsize=9)
        ax.set_xlabel("east (m)")
        ax.set_aspect("equal")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[0][0].set_ylabel("north (m)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def row_json(r: GridRow) -> dict[str, Any]:
    """A row JSON-ready (NaN as None), as ``hrc-auv path-grid --jsonl`` writes it."""
    d = asdict(r)
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def row_from_json(d: dict[str, Any]) -> GridRow:
    """``row_json``'s inverse (None back to NaN)."""
    vals = {k: (math.nan if v is None else v) for k, v in d.items() if k != "case"}
    return GridRow(case=GridCase(**d["case"]), **vals)


def time_ok(rows: Sequence[GridRow]) -> dict[GridCase, bool]:
    """Per app-guidance case: its mission no longer than plain LOS's on the same plan, current and seed."""
    paper = {replace(r.case, guidance="app"): r for r in rows if r.case.guidance == "paper"}
    out = {}
    for r in rows:
        p = paper.get(r.case)
        if r.case.guidance == "app" and p is not None:
            out[r.case] = r.complete and (not p.complete or r.mission_s <= p.mission_s)
    return out


def _maxf(vals: Sequence[float]) -> float:
    """The largest finite value (NaN: none)."""
    fin = [v for v in vals if math.isfinite(v)]
    return max(fin) if fin else math.nan


def _f(v: float, fmt: str = "6.1f") -> str:
    return format(v, fmt) if math.isfinite(v) else "   -  "


def format_table(rows: Sequence[GridRow]) -> str:
    """One line per case, the goals' verdicts, then per plan and guidance the worst figures and the passes."""
    tok = time_ok(rows)
    head = (f"{'plan':<10} {'guid':<5} {'V_c':>4} {'dir':>4} {'seed':>4} {'done':>4} {'time s':>7} "
            f"{'|xt| est':>8} {'|xt| tru':>8} {'path rms':>8} {'plan max':>8} {'allow':>6}  goals")
    lines = [head]
    for r in rows:
        c = r.case
        goals = "".join(("x" if r.mean_xt_ok else "-", "p" if r.path_rms_ok else "-", "m" if r.plan_max_ok else "-",
                         ("t" if tok[c] else "-") if c in tok else " "))
        lines.append(f"{Path(c.plan).stem[:10]:<10} {c.guidance:<5} {c.current_mps:>4.1f} {c.dir_deg:>4.0f} "
                     f"{c.seed:>4d} {'yes' if r.complete else 'no':>4} {_f(r.mission_s, '7.0f')} "
                     f"{_f(r.mean_xt_worst_m, '8.2f')} {_f(r.mean_xt_worst_truth_m, '8.2f')} "
                     f"{_f(r.path_rms_worst_m, '8.1f')} {_f(r.plan_max_m, '8.1f')} {_f(r.plan_allow_m, '6.0f')}  "
                     f"{goals}")
    lines.append("")
    lines.append("goals: x |mean xt| <= 1 m every leg (estimate), p path RMS <= 10 m, m plan max <= fillet need "
                 "+ 10 m, t time <= plain LOS's")
    lines.append(f"{'plan':<10} {'guid':<5} {'runs':>4} {'worst |xt|':>10} {'worst rms':>9} {'worst max':>9} "
                 f"{'mean time':>9}  passes x/p/m/t")
    for plan in dict.fromkeys(r.case.plan for r in rows):
        for g in GUIDANCES:
            sel = [r for r in rows if r.case.plan == plan and r.case.guidance == g]
            if not sel:
                continue
            times = [r.mission_s for r in sel if math.isfinite(r.mission_s)]
            passes = (sum(r.mean_xt_ok for r in sel), sum(r.path_rms_ok for r in sel), sum(r.plan_max_ok for r in sel),
                      sum(tok.get(r.case, False) for r in sel) if g == "app" else None)
            lines.append(f"{Path(plan).stem[:10]:<10} {g:<5} {len(sel):>4d} "
                         f"{_f(_maxf([r.mean_xt_worst_m for r in sel]), '10.2f')} "
                         f"{_f(_maxf([r.path_rms_worst_m for r in sel]), '9.1f')} "
                         f"{_f(_maxf([r.plan_max_m for r in sel]), '9.1f')} "
                         f"{_f(sum(times) / len(times) if times else math.nan, '9.0f')}  "
                         f"{passes[0]}/{passes[1]}/{passes[2]}/{'-' if passes[3] is None else passes[3]}")
    return "\n".join(lines)
