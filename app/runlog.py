"""What a run's log says, for the tools that judge a run after it (``hrc-auv sitl``'s summary, ``hrc-auv
report``): the mission's items and transitions, the current identified onboard, the failsafes and link events,
the estimates against the truth or the GPS fixes, the 2D KS test of the estimates against the fixes.

The texts are the recorder's STATUSTEXT lines (app/services/recorder.py): ``mission: t=... A -> B: reason``,
``mission: item N reached at t=... s, closest ... m``, ``mission: item N arc R ... m corner N,E in N,E out N,E``
(the arc flown at the item's corner, after its outcome; ``app.guidance.fillet.arc_text``), ``mission: item N loop
arc R ...`` (one per arc of the loop flown to the item, in order: its ``loop_arcs``),
``current identified: ...``, and every notice of the vehicle and its drivers with its MAVLink severity. No
printing; numpy only (no plotting).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.guidance.fillet import parse_arc_text
from app.nav.metrics import strategy_metrics
from drivers.vocab.geo import Origin
from drivers.vocab.messages import GpsFix, NavEstimate
from drivers.vocab.truth_columns import TC

_ITEM = re.compile(r"mission: item (\d+) (\w+) at t=([\d.]+) s(?:, closest ([\d.]+) m)?")
_TRANSITION = re.compile(r"^mission: t=(-?[\d.]+) s (\w+) -> (\w+): (.*)$")
_CURRENT = re.compile(r"^current identified: ([\d.]+) m/s to ([\d.]+) deg \(se ([\d.]+) m/s, ([\d.]+) deg\)")
WARNING_SEVERITY = 4  # MAV_SEVERITY_WARNING: this and more severe are failsafes, losses, refusals
# words of the drivers' and services' notices about their links and devices (up, lost, regained, back)
_LINK_WORDS = ("connected", "disconnected", "lost", "link", "back", "silent", "reconnect", "regained", " up:")


@dataclass
class MissionOutcome:
    final_state: str | None = None
    items: list[dict[str, Any]] = field(default_factory=list)  # seq, outcome, t_s, closest_m (and arc)
    transitions: list[dict[str, Any]] = field(default_factory=list)  # t_s, from, to, reason
    current_ids: list[dict[str, float]] = field(default_factory=list)  # speed_mps, dir_deg, se_mps, se_deg, t_s
    events: list[dict[str, Any]] = field(default_factory=list)  # t_s, severity, text: failsafes and link events

    def to_dict(self) -> dict[str, Any]:
        return {"final_state": self.final_state, "items": self.items,
                "transitions": [f"t={t['t_s']:.2f} s {t['from']} -> {t['to']}: {t['reason']}"
                                for t in self.transitions],
                "current_ids": self.current_ids, "events": self.events}


def mission_outcome(texts: Sequence[tuple[float, int, str]]) -> MissionOutcome:
    """The items, transitions, identifications and events of a run, from its logged STATUSTEXT lines (an item
    flown as an arc gets its ``arc``: radius_m, corner_ne, in_ne, out_ne)."""
    out = MissionOutcome()
    for t_s, severity, text in texts:
        if text.startswith("mission: item "):
            arc = parse_arc_text(text)
            if arc is not None:
                seq, a = arc
                for it in reversed(out.items):
                    if it["seq"] == seq:
                        if a.pop("loop", False):
                            it.setdefault("loop_arcs", []).append(a)  # the loop flown to the item, arc by arc
                        else:
                            it["arc"] = a
                        break
                continue
            m = _ITEM.match(text)
            if m:
                out.items.append({"seq": int(m.group(1)), "outcome": m.group(2), "t_s": float(m.group(3)),
                                  "closest_m": float(m.group(4)) if m.group(4) else None})
            continue
        m = _TRANSITION.match(text)
        if m:
            out.transitions.append({"t_s": float(m.group(1)), "from": m.group(2), "to": m.group(3),
                                    "reason": m.group(4)})
            out.final_state = m.group(3)
            continue
        m = _CURRENT.match(text)
        if m:
            out.current_ids.append({"t_s": t_s, "speed_mps": float(m.group(1)), "dir_deg": float(m.group(2)),
                                    "se_mps": float(m.group(3)), "se_deg": float(m.group(4))})
            continue
        low = text.lower()
        if severity <= WARNING_SEVERITY or (not text.startswith("event ") and any(w in low for w in _LINK_WORDS)):
            out.events.append({"t_s": t_s, "severity": severity, "text": text})
    return out


# --------------------------------------------------------------------------------------------------
# Estimates against a reference
# --------------------------------------------------------------------------------------------------


def path_length_m(north_m: np.ndarray, east_m: np.ndarray) -> float:
    return float(np.sum(np.hypot(np.diff(north_m), np.diff(east_m)))) if north_m.size > 1 else 0.0


def estimates_at(ests: Sequence[NavEstimate], t_s: np.ndarray, *, before: bool = False) -> np.ndarray:
    """Index into ``ests`` (sorted by t_s) per time: the estimate at that time (within 1e-6 s), or with
    ``before`` the last one strictly before it; -1 where there is none."""
    et = np.fromiter((e.t_s for e in ests), float, len(ests))
    if before:
        k = np.searchsorted(et, t_s - 1e-6) - 1
        return np.where(k >= 0, k, -1)
    k = np.clip(np.searchsorted(et, t_s - 1e-6), 0, max(len(et) - 1, 0))
    ok = (len(et) > 0) & (np.abs(et[k] - t_s) <= 1e-6) if len(et) else np.zeros(t_s.shape, bool)
    return np.where(ok, k, -1)


def fixes_ne(fixes: Sequence[GpsFix], origin: Origin) -> tuple[np.ndarray, np.ndarray]:
    """The valid fixes' times and north/east positions (n x 2) on the run's plane."""
    good = [g for g in fixes if g.valid and math.isfinite(g.lat_deg) and math.isfinite(g.lon_deg)]
    t = np.array([g.t_s for g in good])
    ne = np.array([origin.to_ned(g.lat_deg, g.lon_deg) for g in good]).reshape(-1, 2)
    return t, ne


def decorrelation_time_s(t_s: np.ndarray, err: np.ndarray, max_lag_s: float = 600.0) -> float:
    """The first lag at which the autocorrelation of a (roughly 1 Hz) error series falls below 1/e, from
    both axes of ``err`` (n x 2); NaN when it never does within ``max_lag_s`` or the series is too short."""
    if t_s.size < 30:
        return math.nan
    dt = float(np.median(np.diff(t_s)))
    if not dt > 0.0:
        return math.nan
    e = err - np.mean(err, axis=0)
    var = float(np.mean(np.sum(e * e, axis=1)))
    if not var > 0.0:
        return math.nan
    for lag in range(1, min(int(max_lag_s / dt), e.shape[0] // 3)):
        c = float(np.mean(np.sum(e[lag:] * e[:-lag], axis=1))) / var
        if c < math.exp(-1.0):
            return lag * dt
    return math.nan


def thin_indices(t_s: np.ndarray, every_s: float) -> np.ndarray:
    """Indices of samples at least ``every_s`` apart, from the first."""
    keep, last = [], -math.inf
    for i, t in enumerate(t_s):
        if t - last >= every_s - 1e-9:
            keep.append(i)
            last = t
    return np.array(keep, dtype=np.int64)


def ks_against_fixes(points_ne: np.ndarray, fix_ne: np.ndarray, alpha: float = 0.05) -> dict[str, Any]:
    # scipy: not at import (report --help imports this module)
    from app.nav.offline.ks2d import Ks2dError, ks2d_test

    try:
        ks = ks2d_test(points_ne, fix_ne, alpha=alpha)
    except Ks2dError as exc:  # too few points, or a strategy that ran away to NaN
        return {"error": str(exc), "n": int(points_ne.shape[0])}
    return {"D": ks.D, "p_ff": ks.p_ff, "p_matlab": ks.p_matlab, "n": ks.n1, "reject": ks.reject}


def ks_table(nav: Mapping[str, Sequence[NavEstimate]], fix_t: np.ndarray, fix_ne: np.ndarray,
             thin_s: float, truth_ne_at_fixes: np.ndarray | None = None) -> dict[str, dict[str, Any]]:
    """The paper's Table 6 analogue: per strategy, the estimate of the sample before each fix against the
    fixes (all of them, and thinned to one per ``thin_s``); the truth at the fix times beside when known."""
    out: dict[str, dict[str, Any]] = {}
    thin = thin_indices(fix_t, thin_s) if math.isfinite(thin_s) and thin_s > 0 else np.arange(fix_t.size)
    for name, ests in nav.items():
        k = estimates_at(ests, fix_t, before=True)
        use = k >= 0
        pts = np.array([(ests[i].north_m, ests[i].east_m) for i in k[use]]).reshape(-1, 2)
        rec = {"all": ks_against_fixes(pts, fix_ne[use])}
        use_thin = np.intersect1d(np.flatnonzero(use), thin)
        pts_t = np.array([(ests[k[i]].north_m, ests[k[i]].east_m) for i in use_thin]).reshape(-1, 2)
        rec["thinned"] = ks_against_fixes(pts_t, fix_ne[use_thin])
        out[name] = rec
    if truth_ne_at_fixes is not None:
        ok = np.all(np.isfinite(truth_ne_at_fixes), axis=1)
        rec = {"all": ks_against_fixes(truth_ne_at_fixes[ok], fix_ne[ok])}
        tt = np.intersect1d(np.flatnonzero(ok), thin)
        rec["thinned"] = ks_against_fixes(truth_ne_at_fixes[tt], fix_ne[tt])
        out["truth"] = rec
    return out


def metrics_against_truth(nav: Mapping[str, Sequence[NavEstimate]], truth: np.ndarray) -> dict[str, Any]:
    """Each strategy's figures (app.nav.metrics) on the truth rows (drivers.vocab.truth_columns.TRUTH_COLUMNS) it has an
    estimate at."""
    out = {}
    tt = truth[:, TC["t_s"]]
    for name, ests in nav.items():
        k = estimates_at(ests, tt)
        use = k >= 0
        if int(use.sum()) < 2:
            continue
        sel = [ests[i] for i in k[use]]
        tr = truth[use]

        def col(f: str, sel: list[NavEstimate] = sel) -> np.ndarray:
            return np.fromiter((getattr(e, f) for e in sel), float, len(sel))

        out[name] = strategy_metrics(name, tr[:, TC["t_s"]], col("north_m"), col("east_m"), tr[:, TC["north_m"]],
                                     tr[:, TC["east_m"]], est_current_speed_mps=col("current_speed_mps"),
                                     est_current_dir_rad=col("current_dir_rad"),
                                     true_current_speed_mps=tr[:, TC["current_speed_mps"]],
                                     true_current_dir_rad=tr[:, TC["current_dir_rad"]])
    return out


def metrics_against_fixes(nav: Mapping[str, Sequence[NavEstimate]], fix_t: np.ndarray,
                          fix_ne: np.ndarray) -> dict[str, Any]:
    """Without truth: each strategy at the fix times (the estimate of the sample before each fix) against
    the fixes; the GPS's own error, a few metres, is in these figures."""
    out = {}
    for name, ests in nav.items():
        k = estimates_at(ests, fix_t, before=True)
        use = k >= 0
        if int(use.sum()) < 2:
            continue
        sel = [ests[i] for i in k[use]]
        out[name] = strategy_metrics(name, fix_t[use], np.array([e.north_m for e in sel]),
                                     np.array([e.east_m for e in sel]), fix_ne[use, 0], fix_ne[use, 1])
    return out
