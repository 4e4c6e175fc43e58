"""One run judged on one page (``hrc-auv report``): the run's files located, its figures computed (the
paper's Table 6 analogue, errors, the current, the mission, failsafes and link events) and its plots drawn;
``sections_of`` gives the page (``tools.analysis.page``)."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.config import config_from_dict, load_config
from app.replay import ReplayError, find_truth, load_run, replay
from app.runlog import (
    decorrelation_time_s,
    fixes_ne,
    ks_table,
    metrics_against_fixes,
    metrics_against_truth,
    mission_outcome,
    path_length_m,
)
from drivers.tlog import TlogError, read_tlog
from drivers.vocab.geo import Origin
from drivers.vocab.truth_columns import TC
from tools.analysis.page import Section
from tools.errors import InputError


class ReportError(InputError):
    """A run folder or log that cannot be reported: no tlog, an unreadable one, no estimates in it."""


@dataclass
class RunFiles:
    log: Path
    folder: Path  # the run folder (where summary.json and truth.csv are looked for)
    config: Path | None = None
    summary: dict[str, Any] = field(default_factory=dict)


def locate(path: Path) -> RunFiles:
    if path.is_dir():
        for cand in (path / "app" / "run.tlog", path / "run.tlog"):
            if cand.is_file():
                log = cand
                break
        else:
            raise ReportError(f"{path}: no run.tlog (nor app/run.tlog) in the folder")
    elif path.is_file():
        log = path
    else:
        raise ReportError(f"{path}: no such run folder or tlog")
    folder = log.parent.parent if log.parent.name == "app" else log.parent
    cfg = log.parent / "config.json"
    summary: dict[str, Any] = {}
    for cand in (folder / "summary.json", log.parent / "summary.json"):
        if cand.is_file():
            with contextlib.suppress(ValueError):  # a broken summary only costs the scenario and seed lines
                summary = {**json.loads(cand.read_text()), **summary}
    return RunFiles(log=log, folder=folder, config=cfg if cfg.is_file() else None, summary=summary)


def config_hash(files: RunFiles) -> str | None:
    """The first 12 hex digits of the SHA-256 of the run's config (its canonical JSON)."""
    if files.config is None:
        return None
    data = json.loads(files.config.read_text())
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:12]


# --------------------------------------------------------------------------------------------------
# The figures of the run
# --------------------------------------------------------------------------------------------------


@dataclass
class Report:
    files: RunFiles
    info: dict[str, Any]
    ks: dict[str, dict[str, Any]]
    metrics: dict[str, Any]
    against: str
    mission: Any  # app.runlog.MissionOutcome
    figures: list[tuple[str, str, bytes]]  # (file name, caption, PNG)
    thin_s: float
    thin_source: str


def build(files: RunFiles, *, do_replay: bool = True) -> Report:
    try:
        contents = read_tlog(files.log, steps=True)
    except TlogError as e:
        raise ReportError(str(e)) from None
    nav = contents.nav_by_strategy()
    if not nav:
        raise ReportError(f"{files.log}: no navigation estimates in the log (LOCAL_POSITION_NED of a strategy)")
    try:
        inp = load_run(files.log, contents=contents) if do_replay else None
    except ReplayError:
        inp = None  # a log without commands can still be reported, without the open-loop replay
    truth, truth_source = find_truth(files.log, contents)

    cfg = config_from_dict(json.loads(files.config.read_text())) if files.config else load_config()
    origin = contents.origin or _origin(cfg)
    fix_t, fix_ne = fixes_ne(contents.gps, origin)
    mission = mission_outcome(contents.texts)
    first = next(iter(nav))
    steer = nav[first]
    # the GPS error's decorrelation time, from the fixes against the truth (else the filter's GPS error model, or
    # the fixes against the first strategy)
    thin_s, thin_source = math.nan, ""
    truth_at_fix = None
    if truth is not None and fix_t.size:
        tt = truth[:, TC["t_s"]]
        truth_at_fix = np.column_stack((np.interp(fix_t, tt, truth[:, TC["north_m"]]),
                                        np.interp(fix_t, tt, truth[:, TC["east_m"]])))
        thin_s = decorrelation_time_s(fix_t, fix_ne - truth_at_fix)
        thin_source = "the fixes against the truth"
    elif fix_t.size and cfg.nav.bias_states:
        # a filter that models the GPS error (nav.bias_states) leaves white residuals against the fixes, as an
        # optimal filter's innovations are: they cannot show the error's correlation, its model does
        thin_s = cfg.nav.gps_correlation_time_s
        thin_source = "the navigation's GPS error model (config nav.gps_correlation_time_s)"
    elif fix_t.size:
        et = np.array([e.t_s for e in steer])
        est = np.column_stack((np.interp(fix_t, et, [e.north_m for e in steer]),
                               np.interp(fix_t, et, [e.east_m for e in steer])))
        thin_s = decorrelation_time_s(fix_t, fix_ne - est)
        thin_source = f"the fixes against the {first} estimate"
    if not math.isfinite(thin_s):
        thin_s = cfg.sensors.gps.correlation_time_s
        thin_source = "the GPS model's correlation time (config sensors.gps.correlation_time_s)"
    ks = ks_table(nav, fix_t, fix_ne, thin_s, truth_at_fix) if fix_t.size >= 2 else {}
    if truth is not None:
        metrics, against = metrics_against_truth(nav, truth), f"the truth ({truth_source})"
        dist = path_length_m(truth[:, TC["north_m"]], truth[:, TC["east_m"]])
    else:
        metrics, against = metrics_against_fixes(nav, fix_t, fix_ne), "the GPS fixes (no truth for this run)"
        dist = path_length_m(np.array([e.north_m for e in steer]), np.array([e.east_m for e in steer]))
    t0 = contents.imu[0].t_s if contents.imu else steer[0].t_s
    t1 = contents.imu[-1].t_s if contents.imu else steer[-1].t_s
    s = files.summary
    info = {
        "log": str(files.log), "config_hash": config_hash(files), "scenario": s.get("scenario"),
        "seed": s.get("seed"), "duration_s": round(t1 - t0, 2), "distance_m": round(dist, 1),
        "strategies": ", ".join(nav), "fixes": int(fix_t.size), "truth": truth_source,
        "items": len(mission.items), "final_state": mission.final_state,
        "damage": "; ".join(contents.warnings) or None,
    }
    open_loop = nav.get("vdnm-open-loop")
    if open_loop is None and inp is not None:
        open_loop = replay(inp, ["vdnm-open-loop"]).started("vdnm-open-loop")
    figures = make_figures(contents, nav, truth, fix_t, fix_ne, open_loop, mission, origin)
    return Report(files=files, info=info, ks=ks, metrics=metrics, against=against, mission=mission,
                  figures=figures, thin_s=thin_s, thin_source=thin_source)


def _origin(cfg: Any) -> Any:
    return Origin(cfg.sensors.gps.origin_lat_deg, cfg.sensors.gps.origin_lon_deg)


def make_figures(contents: Any, nav: dict[str, list[Any]], truth: np.ndarray | None, fix_t: np.ndarray,
                 fix_ne: np.ndarray, open_loop: list[Any] | None, mission: Any, origin: Any
                 ) -> list[tuple[str, str, bytes]]:
    import matplotlib  # the analysis extra, loaded only to plot (and its file backend chosen first)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the backend is chosen

    figs: list[tuple[str, str, bytes]] = []

    def save(name: str, fig: Any, caption: str) -> None:
        buf = io.BytesIO()
        fig.tight_layout()
        fig.savefig(buf, format="png", dpi=90)
        plt.close(fig)
        figs.append((name, caption, buf.getvalue()))

    def arr(ests: list[Any], f: str) -> np.ndarray:
        return np.fromiter((getattr(e, f) for e in ests), float, len(ests))

    tt = truth[:, TC["t_s"]] if truth is not None else None
    # paths (Figs 12, 14, 16)
    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    if fix_t.size:
        ax.plot(fix_ne[:, 1], fix_ne[:, 0], ".", ms=2, color="0.65", label="GPS fixes")
    if truth is not None:
        ax.plot(truth[:, TC["east_m"]], truth[:, TC["north_m"]], "k", lw=2.0, label="truth (NLDM)")
    for name, ests in nav.items():
        ax.plot(arr(ests, "east_m"), arr(ests, "north_m"), lw=1.0, label=name)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(xlabel="east [m]", ylabel="north [m]", title="paths")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    save("paths.png", fig, "Paths on the local plane (east right, north up). Look for how far each estimate "
         "wanders from the truth (or from the cloud of GPS fixes) and where: at the turns, at the full stop.")
    # position error (Figs 13, 15, 17)
    fig, ax = plt.subplots(figsize=(9, 4.2))
    ref = "truth" if truth is not None else "GPS fixes"
    for name, ests in nav.items():
        et, n, e = arr(ests, "t_s"), arr(ests, "north_m"), arr(ests, "east_m")
        if truth is not None and tt is not None:
            ax.plot(tt, np.hypot(np.interp(tt, et, n) - truth[:, TC["north_m"]],
                                 np.interp(tt, et, e) - truth[:, TC["east_m"]]), lw=1.0, label=name)
        elif fix_t.size:
            ax.plot(fix_t, np.hypot(np.interp(fix_t, et, n) - fix_ne[:, 0], np.interp(fix_t, et, e) - fix_ne[:, 1]),
                    lw=1.0, label=name)
        std = np.hypot(arr(ests, "std_north_m"), arr(ests, "std_east_m"))
        if np.isfinite(std).any():
            ax.plot(et, std, lw=0.6, ls="--", label=f"{name} 1-sigma")
    ax.set_yscale("log")
    ax.set(xlabel="time [s]", ylabel=f"horizontal error against {ref} [m]", title="position error")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    save("error.png", fig, f"Horizontal position error against the {ref}, with each filter's own 1-sigma "
         "(dashed). Look for an error that stays inside a few sigma (a consistent filter) and for growth where "
         "GPS is missing (a dive).")
    # heading and rudder (Fig. 18)
    imu, cmd = contents.imu, contents.commands
    if imu and cmd:
        fig, (a0, a1) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
        ti = np.array([s.t_s for s in imu])
        a0.plot(ti, _broken_at_wrap(np.degrees(np.array([s.heading_rad for s in imu])) % 360.0), lw=0.8,
                label="AHRS heading")
        if truth is not None and tt is not None:
            a0.plot(tt, _broken_at_wrap(np.degrees(truth[:, TC["heading_rad"]]) % 360.0), "k", lw=0.6,
                    label="true heading")
        a0.set(ylabel="heading [deg]")
        a0.legend(fontsize=8)
        tc = np.array([c.t_s for c in cmd])
        a1.plot(tc, np.degrees(np.array([c.rudder_rad for c in cmd])), lw=0.8, label="rudder command")
        a1.set(xlabel="time [s]", ylabel="rudder [deg]")
        for a in (a0, a1):
            a.grid(True, alpha=0.3)
        save("heading_rudder.png", fig, "Heading (AHRS, and the truth's when known) and the rudder command. Look "
             "for the circle manoeuvre's steady rudder, turns that ride the heading-rate limit, and rudder chatter "
             "(waves in the loop).")
        # depth and stern plane (Fig. 19)
        fig, (a0, a1) = plt.subplots(2, 1, figsize=(9, 5.0), sharex=True)
        if contents.depth:
            a0.plot([d.t_s for d in contents.depth], [d.depth_m for d in contents.depth], lw=0.8, label="depth sensor")
        if truth is not None and tt is not None:
            a0.plot(tt, truth[:, TC["down_m"]], "k", lw=0.6, label="true depth")
        a0.invert_yaxis()
        a0.set(ylabel="depth [m]")
        a0.legend(fontsize=8)
        a1.plot(tc, np.degrees(np.array([c.stern_plane_rad for c in cmd])), lw=0.8, label="stern plane command")
        a1.plot(tc, np.array([c.thruster_rpm if c.thruster_on else 0.0 for c in cmd]) / 100.0, lw=0.8,
                label="thruster [100 rpm]")
        a1.set(xlabel="time [s]", ylabel="stern plane [deg]")
        a1.legend(fontsize=8)
        for a in (a0, a1):
            a.grid(True, alpha=0.3)
        save("depth_plane.png", fig, "Depth and the stern plane (with the thruster in hundreds of rpm). Look for "
             "depth held within centimetres, the dive and the surfacing, and the full stop (thruster off).")
    # current speed (Figs 20, 21)
    fig, ax = plt.subplots(figsize=(9, 4.0))
    for name, ests in nav.items():
        vc = arr(ests, "current_speed_mps")
        if np.isfinite(vc).any():
            ax.plot(arr(ests, "t_s"), vc, lw=1.0, label=name)
    if truth is not None and tt is not None:
        ax.plot(tt, truth[:, TC["current_speed_mps"]], "k", lw=1.5, label="truth")
    for c in mission.current_ids:
        ax.axhline(c["speed_mps"], color="0.4", ls=":", lw=1.0, label=f"identified onboard at {c['t_s']:.0f} s")
    ax.set(xlabel="time [s]", ylabel="current speed [m/s]", title="sea current speed estimate")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    save("current.png", fig, "The current speed each filter carries as a state, the truth's and the circle "
         "manoeuvre's identification. Look for the time to settle within 10 % and a bias on some headings (the "
         "AHRS's deviation curve reads as a pseudo-current).")
    # VDNM open loop against the NLDM (Fig. 13)
    if open_loop:
        fig, ax = plt.subplots(figsize=(7.5, 6.5))
        if truth is not None:
            ax.plot(truth[:, TC["east_m"]], truth[:, TC["north_m"]], "k", lw=2.0, label="truth (NLDM)")
        elif fix_t.size:
            ax.plot(fix_ne[:, 1], fix_ne[:, 0], ".", ms=2, color="0.65", label="GPS fixes")
        ax.plot(arr(open_loop, "east_m"), arr(open_loop, "north_m"), lw=1.2, label="VDNM open loop")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set(xlabel="east [m]", ylabel="north [m]", title="VDNM open loop against the NLDM")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        save("vdnm_open_loop.png", fig, "The linear model driven by the commands alone (no measurements), from "
             "the same start, against the nonlinear plant (or the GPS). Look for how well the linearisation "
             "holds far from its operating point: the full stop, the tight turns.")
    return figs


def _broken_at_wrap(deg: np.ndarray) -> np.ndarray:
    """A heading in [0, 360) with NaN where it wraps, so the plot has no vertical line across the axis."""
    out = deg.astype(float).copy()
    out[1:][np.abs(np.diff(deg)) > 180.0] = np.nan
    return out


# --------------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------------


def _f(v: Any, spec: str) -> str:
    return format(v, spec) if isinstance(v, int | float) and math.isfinite(v) else "-"


def table_rows(rep: Report) -> dict[str, list[list[str]]]:
    t6 = [["strategy", "n", "D", "p (FF)", "p (MATLAB)", "reject at 5 %", "n thinned", "D thinned",
           "p (FF) thinned", "p (MATLAB) thinned", "reject thinned"]]
    for name, r in rep.ks.items():
        a, b = r["all"], r["thinned"]
        row = [name]
        for x in (a, b):
            if "error" in x:
                row += [str(x.get("n", "-")), "-", "-", "-", x["error"][:40]]
            else:
                row += [str(x["n"]), _f(x["D"], ".4f"), _f(x["p_ff"], ".3g"), _f(x["p_matlab"], ".3g"),
                        "yes" if x["reject"] else "no"]
        t6.append(row)
    m = [["strategy", "final m", "% dist", "RMS m", "CEP50 m", "CEP95 m", "max m", "Vc err final m/s",
          "Vc 2nd half m/s", "Vc true 2nd half", "Vc within 10 % after s"]]
    for name, x in rep.metrics.items():
        m.append([name, _f(x.final_error_m, ".2f"), _f(x.final_error_pct_distance, ".2f"), _f(x.rms_error_m, ".2f"),
                  _f(x.cep50_m, ".2f"), _f(x.cep95_m, ".2f"), _f(x.max_error_m, ".2f"),
                  _f(x.current_speed_error_final_mps, "+.4f"), _f(x.current_speed_mean_second_half_mps, ".4f"),
                  _f(x.current_speed_true_mean_second_half_mps, ".4f"), _f(x.current_speed_settling_10pct_s, ".0f")])
    items = [["item", "outcome", "t s", "closest m"]]
    for it in rep.mission.items:
        items.append([str(it["seq"]), it["outcome"], _f(it["t_s"], ".1f"), _f(it["closest_m"], ".1f")])
    tr = [["t s", "from", "to", "reason"]]
    for x in rep.mission.transitions:
        tr.append([_f(x["t_s"], ".2f"), x["from"], x["to"], x["reason"]])
    cid = [["t s", "speed m/s", "direction deg", "se m/s", "se deg"]]
    for c in rep.mission.current_ids:
        cid.append([_f(c["t_s"], ".1f"), _f(c["speed_mps"], ".4f"), _f(c["dir_deg"], ".2f"), _f(c["se_mps"], ".4f"),
                    _f(c["se_deg"], ".2f")])
    ev = [["t s", "severity", "text"]]
    for x in rep.mission.events:
        ev.append([_f(x["t_s"], ".2f"), str(x["severity"]), x["text"]])
    run = [["", ""]] + [[k.replace("_", " "), "-" if v is None else str(v)] for k, v in rep.info.items()]
    return {"run": run, "table6": t6, "metrics": m, "items": items, "transitions": tr, "current": cid, "events": ev,
            "legs": leg_rows(rep.files.summary.get("legs"))}


LEG_HEAD = ["track", "leg", "L m", "time s", "steady n", "mean xt m", "rms xt m", "max from plan m",
            "max from path m", "rms from path m"]


def leg_rows(legs: Any) -> list[list[str]]:
    """The per-leg figures the run's summary carries (``hrc-auv simulate`` and ``sitl`` write them), one row per
    leg and track; empty when the summary has none."""
    if not isinstance(legs, dict) or not legs:
        return []
    rows = [LEG_HEAD]
    for track, figs in legs.items():
        for r in figs if isinstance(figs, list) else []:
            rows.append([str(track), str(r.get("leg")), _f(r.get("length_m"), ".0f"), _f(r.get("time_s"), ".0f"),
                         str(r.get("steady_samples")), _f(r.get("mean_xt_m"), ".2f"), _f(r.get("rms_xt_m"), ".2f"),
                         _f(r.get("max_from_plan_m"), ".1f"), _f(r.get("max_from_path_m"), ".1f"),
                         _f(r.get("rms_from_path_m"), ".1f")])
    return rows if len(rows) > 1 else []


KS_NOTE = ("Each strategy's estimate of the sample before each GPS fix against the fixes, at the surface. The "
           "raw test treats every fix as independent, but the GPS error is correlated in time (Gauss-Markov): "
           "over a long run (thousands of fixes) it rejects even the truth against the fixes (the truth row, when "
           "the truth is known, shows whether it does here). The thinned columns keep one fix per decorrelation "
           "time ({thin:.0f} s, from {src}), as independent as the fixes allow.")


LEGS_NOTE = ("Each leg against the plan, for the truth track and the estimate's: the signed cross-track offset "
             "(mean, RMS) over its steady part, the largest distance from the planned polyline and from the path "
             "meant to be flown (with its fillets), the time it took.")


def sections_of(rep: Report) -> list[Section]:
    rows = table_rows(rep)
    return [Section("The run", rows=rows["run"]),
            Section("Table 6 analogue: 2D KS test against the GPS fixes",
                    KS_NOTE.format(thin=rep.thin_s, src=rep.thin_source), rows["table6"]),
            Section(f"Errors against {rep.against}", rows=rows["metrics"]),
            Section("The current identified onboard", rows=rows["current"]),
            Section("The mission", rows=rows["items"]),
            Section("Transitions", rows=rows["transitions"], level=3),
            *([Section("Per leg", LEGS_NOTE, rows["legs"], level=3)] if rows["legs"] else []),
            Section("Failsafes and link events", rows=rows["events"])]
