"""Per-leg figures of a flown track against its plan: how well each leg was held, and how long it took.

From a track (time s, north m, east m: the truth, or the estimate) and the plan's points (NED, in item order),
with the leg boundaries (the times the mission finished each item) and, where the corners were flown as
fillets, the arcs (``app.mission.Mission.fillets``, keyed by the index of the corner's point):

- ``mean_xt_m``, ``rms_xt_m``: the signed cross-track offset from the leg's planned line (positive: right of
  it) over the leg's steady part: the samples on its straight part (beyond the entry arc's tangent plus
  ``settle_m``, before the exit arc's tangent) whose course over the ground is within ``steady_course_deg``
  of the leg's;
- ``max_from_plan_m``: the largest distance from the planned polyline over the leg;
- ``max_from_path_m``, ``rms_from_path_m``: the largest and the RMS distance from the path the guidance
  meant to fly (the polyline with its fillets, and a crossing flown as a loop replaced by the loop's arcs,
  ``app.guidance.loop``; without them, the polyline);
- ``time_s``: the leg's duration.

A leg flown as a loop has no steady part (it is all turn: its mean and RMS cross-track are NaN).

A library: no printing; ``format_table`` gives the text.
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from dataclasses import replace as dc_replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from app.guidance.fillet import Fillet, make_fillet
from app.mission import MissionState, item_has_position
from drivers.vocab.geo import Origin
from drivers.vocab.messages import MissionCommand, MissionItem
from drivers.vocab.truth_columns import TC
from tools.errors import InputError

if TYPE_CHECKING:
    from sim.harness import MissionController, RunResult


class LegsInputError(InputError):
    """A track or plan the per-leg figures cannot be computed from."""


Point = tuple[float, float]
MaybePoint = Point | None  # None: an item without a point of its own (a speed change): no leg ends there


@dataclass(frozen=True, slots=True)
class Segment:
    """One primitive of a path: a line from ``a`` to ``b``, or a fillet's arc."""

    a: Point
    b: Point
    arc: Fillet | None = None


def fillet_path(points: Sequence[Point], fillets: Mapping[int, Fillet] | None = None,
                loops: Mapping[int, Sequence[Fillet]] | None = None) -> list[Segment]:
    """The path meant to be flown: lines between the points, cut back to each fillet's tangent points and
    joined by its arc (``fillets`` by point index); the leg to a point in ``loops`` (by point index: the arcs of
    the loop flown to it from the point before, in order) is the loop's arcs instead of its line."""
    fillets = fillets or {}
    loops = loops or {}
    out: list[Segment] = []
    start = points[0] if points else (0.0, 0.0)
    for i in range(1, len(points)):
        if i in loops:  # the loop begins at the point before and ends at this one (no fillet at either)
            out.extend(Segment(f.in_ne, f.out_ne, f) for f in loops[i])
            start = points[i]
            continue
        f = fillets.get(i)
        end = f.in_ne if f is not None else points[i]
        out.append(Segment(start, end))
        if f is not None:
            out.append(Segment(f.in_ne, f.out_ne, f))
            start = f.out_ne
        else:
            start = points[i]
    return out


def _line_distance(a: Point, b: Point, n: np.ndarray, e: np.ndarray) -> np.ndarray:
    dn, de = b[0] - a[0], b[1] - a[1]
    l2 = dn * dn + de * de
    if l2 < 1e-12:
        return np.hypot(n - a[0], e - a[1])
    s = np.clip(((n - a[0]) * dn + (e - a[1]) * de) / l2, 0.0, 1.0)
    return np.hypot(n - (a[0] + s * dn), e - (a[1] + s * de))


def _arc_distance(f: Fillet, n: np.ndarray, e: np.ndarray) -> np.ndarray:
    cn, ce = f.center_ne
    phi = np.arctan2(e - ce, n - cn)
    phi_in = math.atan2(f.in_ne[1] - ce, f.in_ne[0] - cn)
    theta = f.direction * (np.mod(phi - phi_in + math.pi, 2.0 * math.pi) - math.pi)
    on_arc = (theta >= 0.0) & (theta <= abs(f.turn_rad))
    radial = np.abs(np.hypot(n - cn, e - ce) - f.radius_m)
    ends = np.minimum(np.hypot(n - f.in_ne[0], e - f.in_ne[1]), np.hypot(n - f.out_ne[0], e - f.out_ne[1]))
    return np.where(on_arc, radial, ends)


def distance_to_path_m(path: Sequence[Segment], north_m: float | np.ndarray, east_m: float | np.ndarray
                       ) -> float | np.ndarray:
    """The distance from each point to the nearest part of ``path`` (a float for a float)."""
    n, e = np.asarray(north_m, dtype=float), np.asarray(east_m, dtype=float)
    d = np.full(n.shape, np.inf)
    for seg in path:
        d = np.minimum(d, _arc_distance(seg.arc, n, e) if seg.arc is not None else _line_distance(seg.a, seg.b, n, e))
    return float(d) if d.ndim == 0 else d


@dataclass(frozen=True, slots=True)
class LegFigures:
    leg: int  # the index of the point the leg ends at
    length_m: float
    time_s: float
    steady_samples: int
    mean_xt_m: float
    rms_xt_m: float
    max_from_plan_m: float
    max_from_path_m: float
    rms_from_path_m: float


def leg_figures(track: np.ndarray | Sequence[Sequence[float]], points: Sequence[MaybePoint],
                leg_end_times_s: Sequence[float], fillets: Mapping[int, Fillet] | None = None, *,
                settle_m: float = 80.0, steady_course_deg: float = 5.0,
                loops: Mapping[int, Sequence[Fillet]] | None = None) -> list[LegFigures]:
    """The figures of each leg (module docstring). ``leg_end_times_s[k]`` is when the leg to point ``k``
    ended (the mission's report of item k); the leg to point 0 (from the start) is included when its time
    is given. Legs without samples get NaN figures. ``points`` holds None for items without a point (no
    figures for them; the next leg starts at the point before). ``loops``: the arcs of the loops flown, by the
    index of the point each ends at (``fillet_path``)."""
    tr = np.asarray(track, dtype=float)
    if tr.ndim != 2 or tr.shape[1] < 3:
        raise LegsInputError(f"track must be rows of (t_s, north_m, east_m), got shape {tr.shape}")
    if len(leg_end_times_s) > len(points):
        raise LegsInputError(f"{len(leg_end_times_s)} leg end times for {len(points)} points")
    if not (settle_m >= 0.0 and 0.0 < steady_course_deg <= 90.0):
        raise LegsInputError(f"settle_m {settle_m} must be >= 0 and steady_course_deg {steady_course_deg} in (0, 90]")
    fillets = fillets or {}
    loops = loops or {}
    t, n, e = tr[:, 0], tr[:, 1], tr[:, 2]
    idx = [i for i, p in enumerate(points) if p is not None]
    pts: list[Point] = [p for p in points if p is not None]
    plan = fillet_path(pts)
    path = fillet_path(pts, {idx.index(k): f for k, f in fillets.items() if k in idx},
                       {idx.index(k): arcs for k, arcs in loops.items() if k in idx})
    d_plan = distance_to_path_m(plan, n, e)
    d_path = distance_to_path_m(path, n, e)
    cog = np.arctan2(np.gradient(e), np.gradient(n)) if len(t) > 1 else np.zeros_like(t)
    out = []
    t_prev = float(t[0]) if len(t) else 0.0
    prev_k: int | None = None
    for k, t_end in enumerate(leg_end_times_s):
        b = points[k]
        if b is None:
            continue
        sel = (t > t_prev) & (t <= t_end) if prev_k is not None else (t <= t_end)
        a = points[prev_k] if prev_k is not None else (float(n[0]), float(e[0])) if len(t) else b
        assert a is not None
        length = math.dist(a, b)
        alpha = math.atan2(b[1] - a[1], b[0] - a[0])
        s = (n - a[0]) * math.cos(alpha) + (e - a[1]) * math.sin(alpha)
        y = -(n - a[0]) * math.sin(alpha) + (e - a[1]) * math.cos(alpha)
        t_in = fillets[prev_k].tangent_m if prev_k is not None and prev_k in fillets else 0.0
        t_out = fillets[k].tangent_m if k in fillets else 0.0
        dcog = np.abs(np.mod(cog - alpha + math.pi, 2.0 * math.pi) - math.pi)
        steady = sel & (s >= t_in + settle_m) & (s <= length - t_out) & (dcog <= math.radians(steady_course_deg))
        if k in loops:
            steady &= False  # all turn: the loop's top crosses the leg's course far off its line
        ys = y[steady]
        nan = math.nan
        out.append(LegFigures(
            leg=k, length_m=length, time_s=t_end - t_prev, steady_samples=int(steady.sum()),
            mean_xt_m=float(ys.mean()) if ys.size else nan,
            rms_xt_m=float(np.sqrt(np.mean(ys * ys))) if ys.size else nan,
            max_from_plan_m=float(d_plan[sel].max()) if sel.any() else nan,
            max_from_path_m=float(d_path[sel].max()) if sel.any() else nan,
            rms_from_path_m=float(np.sqrt(np.mean(d_path[sel] ** 2))) if sel.any() else nan))
        t_prev, prev_k = t_end, k
    return out


COLUMNS = ("leg", "length_m", "time_s", "steady_samples", "mean_xt_m", "rms_xt_m", "max_from_plan_m",
           "max_from_path_m", "rms_from_path_m")


def format_table(rows: Sequence[LegFigures], title: str = "") -> str:
    """A fixed-width text table of the figures, one leg per line."""
    head = f"{'leg':>4} {'L m':>6} {'time s':>7} {'n':>6} {'mean xt':>8} {'rms xt':>7} {'max plan':>9} " \
           f"{'max path':>9} {'rms path':>9}"
    lines = [title, head] if title else [head]
    for r in rows:
        lines.append(f"{r.leg:>4d} {r.length_m:>6.0f} {r.time_s:>7.0f} {r.steady_samples:>6d} "
                     f"{r.mean_xt_m:>8.2f} {r.rms_xt_m:>7.2f} {r.max_from_plan_m:>9.1f} {r.max_from_path_m:>9.1f} "
                     f"{r.rms_from_path_m:>9.1f}")
    return "\n".join(lines)


def mission_legs(track: np.ndarray | Sequence[Sequence[float]], items: Sequence[MissionItem],
                 reached_t_s: Mapping[int, float], launch_ne: Point, fillets: Mapping[int, Fillet] | None = None,
                 loops: Mapping[int, Sequence[Fillet]] | None = None, **kw: Any) -> list[LegFigures]:
    """``leg_figures`` of a flown mission: ``items`` the mission's (``drivers.vocab.messages.MissionItem``: a
    point where it has one, the launch point for a return to launch), ``reached_t_s`` when each item (by seq)
    was finished, ``fillets`` the arcs flown (by item seq), ``launch_ne`` where the mission started (the first
    leg's start), ``loops`` the arcs of the loops flown (by the seq of the item each ends at). The legs up to the
    first item not finished."""
    points: list[MaybePoint] = []
    ends: list[float] = []
    by_index: dict[int, Fillet] = {}
    loops_by_index: dict[int, Sequence[Fillet]] = {}
    for i, it in enumerate(items):
        if it.seq not in reached_t_s:
            break
        if it.command == MissionCommand.NAV_RETURN_TO_LAUNCH:
            points.append(launch_ne)
        else:
            points.append((it.north_m, it.east_m) if item_has_position(it) else None)
        ends.append(float(reached_t_s[it.seq]))
        if fillets and it.seq in fillets:
            by_index[i] = fillets[it.seq]
        if loops and it.seq in loops:
            loops_by_index[i] = loops[it.seq]
    if not points:
        return []
    # the launch point heads the polyline, so the first leg's distance from the plan is from the leg flown
    tr = np.asarray(track, dtype=float)
    t0 = float(tr[0, 0]) if tr.ndim == 2 and len(tr) else 0.0
    rows = leg_figures(track, [launch_ne, *points], [t0, *ends], {i + 1: f for i, f in by_index.items()},
                       loops={i + 1: a for i, a in loops_by_index.items()}, **kw)
    return [dc_replace(r, leg=r.leg - 1) for r in rows[1:]]


def legs_json(rows: Sequence[LegFigures]) -> list[dict[str, float | int | None]]:
    """The figures JSON-ready (NaN as None, rounded to cm and ms)."""
    out: list[dict[str, float | int | None]] = []
    for r in rows:
        d: dict[str, float | int | None] = {}
        for c in COLUMNS:
            v = getattr(r, c)
            d[c] = v if isinstance(v, int) else (round(float(v), 3) if math.isfinite(v) else None)
        out.append(d)
    return out


def leg_tracks(res: RunResult, mc: MissionController) -> dict[str, list[LegFigures]]:
    """The per-leg figures of the mission flown, from its start: of the truth track, and of the estimate's
    (what the vehicle believed it flew: the strategy steered on, else the first one run). The first leg from
    where the mission began it (``Mission.launch_ne``: the position steered on at its first step), the line the
    guidance flew: not the track's first sample, which for an estimate is its first update, already moved by the
    first fix (1.7 m on the demo plan at seed 1, which read as 0.9 m of mean offset on its 400 m first leg)."""
    started = [tr.t_s for tr in mc.log.transitions if tr.to_state == MissionState.RUNNING]
    if not started or not len(res.truth):
        return {}
    t = res.column("t_s")
    tracks = {"truth": np.column_stack((t, res.column("north_m"), res.column("east_m")))}
    est = mc.steer_on if mc.steer_on in res.nav else next(iter(res.nav), None)
    if est is not None:
        tracks[est] = np.column_stack((t, res.nav_array(est, "north_m"), res.nav_array(est, "east_m")))
    reached = {r.seq: r.t_s for r in mc.log.reports}
    out: dict[str, list[LegFigures]] = {}
    for name, tr in tracks.items():
        tr = tr[(tr[:, 0] >= started[0]) & np.isfinite(tr[:, 1]) & np.isfinite(tr[:, 2])]
        if len(tr):
            out[name] = mission_legs(tr, mc.mission.items, reached, mc.mission.launch_ne, mc.mission.fillets,
                                     {seq: u.arcs for seq, u in mc.mission.loops.items()})
    return out


def legs_summary(legs: dict[str, list[LegFigures]]) -> dict[str, list[dict[str, float | int | None]]]:
    return {name: legs_json(rows) for name, rows in legs.items()}


def legs_text(legs: dict[str, list[LegFigures]]) -> str:
    """The per-leg tables, the truth's first, each titled with its track."""
    return "\n\n".join(format_table(rows, f"per leg, {name} track (m, s):") for name, rows in legs.items() if rows)


_TO_RUNNING = re.compile(r"^t=(-?[\d.]+) s \w+ -> RUNNING")


def folder_legs(folder: Path, items: Sequence[MissionItem], origin: Origin, mission: Mapping[str, Any]
                ) -> dict[str, list[LegFigures]]:
    """The per-leg figures of a run folder that has ``truth.csv`` and ``nav.csv`` (``hrc-auv sitl``'s): the truth
    track and the first strategy's (the one steered on), from the mission's logged outcome (``mission``:
    ``app.runlog.MissionOutcome.to_dict()``'s items and transitions). ``items`` as planned (lat, lon: projected
    on ``origin`` here). The arcs flown at the corners (the app's fillet guidance) come from the log's arc lines
    (``app.runlog.arc_text``): the path is the vehicle's own, as in-process; without them, the polyline."""
    starts = [float(m.group(1)) for tr in mission.get("transitions", []) if (m := _TO_RUNNING.match(str(tr)))]
    reached = {int(it["seq"]): float(it["t_s"]) for it in mission.get("items", [])}
    if not starts or not reached:
        return {}
    planned = []
    for it in items:
        if item_has_position(it):
            n, e = origin.to_ned(it.lat_deg, it.lon_deg)
            it = dc_replace(it, north_m=n, east_m=e)
        planned.append(it)
    arcs = logged_arcs(mission)
    loops = logged_loops(mission)
    truth = np.loadtxt(folder / "truth.csv", delimiter=",", skiprows=1, ndmin=2)
    tracks = {"truth": truth[:, [TC["t_s"], TC["north_m"], TC["east_m"]]]}
    nav_path = folder / "nav.csv"
    if nav_path.is_file():
        with nav_path.open() as f:
            rows = list(csv.DictReader(f))
        if rows:
            name = rows[0]["strategy"]
            tracks[name] = np.array([(float(r["t_s"]), float(r["north_m"]), float(r["east_m"]))
                                     for r in rows if r["strategy"] == name])
    out: dict[str, list[LegFigures]] = {}
    for name, tr in tracks.items():
        tr = tr[(tr[:, 0] >= starts[0]) & np.isfinite(tr[:, 1]) & np.isfinite(tr[:, 2])]
        if len(tr):
            out[name] = mission_legs(tr, planned, reached, (float(tr[0, 1]), float(tr[0, 2])), arcs or None,
                                     loops or None)
    return out


def logged_arcs(mission: Mapping[str, Any]) -> dict[int, Fillet]:
    """The arcs flown, by item seq, rebuilt from a mission outcome's logged arc lines (``app.runlog.arc_text``):
    the corner's legs, through its tangent points and drawn out past them (the centimetre rounding must not make a
    leg shorter than its tangent), with the logged radius give the arc the vehicle flew."""
    out: dict[int, Fillet] = {}
    for it in mission.get("items", []):
        a = it.get("arc")
        if not a:
            continue
        (cn, ce), (i_n, i_e), (o_n, o_e) = a["corner_ne"], a["in_ne"], a["out_ne"]
        f = make_fillet((cn + 2.0 * (i_n - cn), ce + 2.0 * (i_e - ce)), (cn, ce),
                        (cn + 2.0 * (o_n - cn), ce + 2.0 * (o_e - ce)), float(a["radius_m"]))
        if f is not None:
            out[int(it["seq"])] = f
    return out


def _rebuilt(a: Mapping[str, Any]) -> Fillet | None:
    (cn, ce), (i_n, i_e), (o_n, o_e) = a["corner_ne"], a["in_ne"], a["out_ne"]
    return make_fillet((cn + 2.0 * (i_n - cn), ce + 2.0 * (i_e - ce)), (cn, ce),
                       (cn + 2.0 * (o_n - cn), ce + 2.0 * (o_e - ce)), float(a["radius_m"]))


def logged_loops(mission: Mapping[str, Any]) -> dict[int, tuple[Fillet, ...]]:
    """The loops flown, by the seq of the item each ends at, rebuilt arc by arc from the logged loop arc lines as
    ``logged_arcs`` rebuilds a fillet (an arc under 1 deg is not rebuilt: it is under 1 % of the radius long)."""
    out: dict[int, tuple[Fillet, ...]] = {}
    for it in mission.get("items", []):
        arcs = [f for a in it.get("loop_arcs", ()) if (f := _rebuilt(a)) is not None]
        if arcs:
            out[int(it["seq"])] = tuple(arcs)
    return out
