"""A scenario flown in-process (``sim.harness``): the scenario built from its name, a plan and overrides,
the strategies named, the run's plots, summary and mission outcome, and the run as a rerun recording.
``hrc-auv simulate`` and ``evaluate`` are its front-ends; the files it writes are ``tools.runs.files``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from app.config import Config
from app.mission import MissionError, MissionState
from app.mission import mission_summary as summary_of
from app.nav.strategy import STRATEGIES
from app.viz import save_run
from drivers.vocab.truth_columns import TC
from sim.harness import MissionController, RunResult
from sim.scenarios import SCENARIOS, Scenario, get_scenario, plan_scenario
from tools.errors import InputError

MAX_DURATION_S = 24 * 3600.0
NAV_DEFAULT = ("mains", "baseline", "ins", "vdnm-open-loop")


class ScenarioError(InputError):
    """A scenario, plan or override that cannot be flown; the message names the parameter."""


class StrategyError(InputError):
    """A strategy list naming an unknown strategy or one twice; the message quotes the names, no option."""


def strategy_names(text: str) -> list[str]:
    """``"mains,baseline"`` -> ``["mains", "baseline"]`` (``""`` or ``"none"``: none), each known and once."""
    if text.strip().lower() in ("", "none"):
        return []
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in STRATEGIES]
    if bad:
        raise StrategyError(f"{','.join(bad)}: unknown strategy; known: {', '.join(STRATEGIES)}")
    if len(set(names)) != len(names):
        raise StrategyError(f"{text}: a strategy is named twice")
    return names


def build_scenario(cfg: Config, scenario: str | None, *, mission: str | Path | None = None,
                   duration_s: float | None = None, current_speed_mps: float | None = None,
                   current_dir_deg: float | None = None, rpm: float | None = None,
                   rudder_deg: float | None = None) -> Scenario:
    """The scenario ``scenario`` (default S2 when a ``mission`` plan is flown in its environment), with the
    overrides given (None: the scenario's own)."""
    if scenario is None and mission is None:
        raise ScenarioError("give a scenario (" + ", ".join(sorted(SCENARIOS)) + ") or a mission file")
    try:
        sc = get_scenario(scenario or "S2", cfg)
    except KeyError as e:
        raise ScenarioError(str(e.args[0])) from None
    if mission is not None:
        try:
            sc = plan_scenario(sc, mission, cfg)
        except MissionError as e:
            raise ScenarioError(f"mission {mission}: {e}") from None
    if rudder_deg is not None and sc.schedule is None:
        raise ScenarioError(f"rudder_deg contradicts scenario {sc.name}: it flies a mission, not an open-loop "
                            "schedule")
    return sc.with_overrides(duration_s=duration_s, current_speed_mps=current_speed_mps,
                             current_dir_deg=current_dir_deg, rpm=rpm, rudder_deg=rudder_deg)


def write_nav_png(path: Path, res: RunResult, title: str) -> None:
    import matplotlib  # the analysis extra, loaded only to plot (and its file backend chosen first)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the backend is chosen

    t = res.column("t_s")
    tn, te = res.column("north_m"), res.column("east_m")
    fig, axes = plt.subplots(1, 3, figsize=(17, 5.5))
    ax0, ax1, ax2 = axes
    ax0.plot(te, tn, "k", lw=2.0, label="truth (NLDM)")
    for name in res.nav:
        n, e, vc = (res.nav_array(name, f) for f in ("north_m", "east_m", "current_speed_mps"))
        ax0.plot(e, n, lw=1.0, label=name)
        ax1.plot(t, np.hypot(n - tn, e - te), lw=1.0, label=name)
        if np.isfinite(vc).any():
            ax2.plot(t, vc, lw=1.0, label=name)
    ax2.plot(t, res.column("current_speed_mps"), "k", lw=1.5, label="truth")
    # frame the truth: a strategy that runs away (INS alone) leaves the frame rather than squash it
    span = max(float(np.ptp(tn)), float(np.ptp(te)), 50.0)
    ax0.set_xlim(float(np.min(te)) - 0.3 * span, float(np.max(te)) + 0.3 * span)
    ax0.set_ylim(float(np.min(tn)) - 0.3 * span, float(np.max(tn)) + 0.3 * span)
    ax0.set_aspect("equal", adjustable="box")
    ax0.set_xlabel("east [m]")
    ax0.set_ylabel("north [m]")
    ax0.set_title("paths")
    ax1.set_yscale("log")
    ax1.set_xlabel("time [s]")
    ax1.set_ylabel("horizontal error against truth [m]")
    ax1.set_title("position error")
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel("current speed [m/s]")
    ax2.set_title("current speed estimate")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_track_png(path: Path, res: RunResult, title: str) -> None:
    import matplotlib  # the analysis extra, loaded only to plot (and its file backend chosen first)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the backend is chosen

    n, e = res.column("north_m"), res.column("east_m")
    fig, ax = plt.subplots(figsize=(7, 7))
    ax.plot(e, n, lw=1.2, label="truth (NLDM)")
    ax.plot(e[0], n[0], "go", label="start")
    ax.plot(e[-1], n[-1], "rs", label="end")
    if res.gps:
        gn, ge = zip(*(res.origin.to_ned(f.lat_deg, f.lon_deg) for f in res.gps), strict=True)
        ax.plot(ge, gn, ".", ms=2, alpha=0.4, label="GPS fixes")
    vc = res.scenario.current_speed_mps
    if vc > 0:
        beta = math.radians(res.scenario.current_dir_deg)
        span = max(np.ptp(n), np.ptp(e), 10.0)
        L = 0.15 * span
        cx, cy = float(np.min(e)) + 0.1 * span, float(np.max(n)) - 0.1 * span
        ax.annotate("", xy=(cx + L * math.sin(beta), cy + L * math.cos(beta)), xytext=(cx, cy),
                    arrowprops={"arrowstyle": "->", "color": "tab:red", "lw": 2})
        ax.text(cx, cy - 0.03 * span, f"current {vc:.2f} m/s to {res.scenario.current_dir_deg:.0f} deg",
                color="tab:red", fontsize=9, va="top")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def nav_metrics(res: RunResult) -> dict[str, dict[str, object]]:
    return {name: m.to_dict() for name, m in res.metrics().items()}


def summary(res: RunResult, wall_s: float) -> dict[str, object]:
    return {
        "scenario": res.scenario.name,
        "seed": res.seed,
        "sim_time_s": round(res.sim_time_s + res.dt_s, 6),
        "wall_time_s": round(wall_s, 3),
        "realtime_factor": round((res.sim_time_s + res.dt_s) / max(wall_s, 1e-9), 1),
        "distance_m": round(res.distance_m, 3),
    }


def mission_summary(mc: MissionController) -> dict[str, object]:
    """The mission's outcome (``app.mission.mission_summary``) with what the guidance steered on."""
    return {"steer_on": mc.steer_on, **summary_of(mc.mission, mc.log, mc.warnings)}


def rerun_recording(target: object, res: RunResult, controller: MissionController | None, name: str) -> Any:
    """The run as a rerun recording (``app.viz.save_run``) to ``target``; its logger. ``app.viz.VizError``
    when the viewer or file cannot be reached."""

    t = res.column("t_s")
    n = len(t)
    depth = np.full(n, np.nan)
    if res.depth:
        td = np.array([d.t_s for d in res.depth])
        idx = np.searchsorted(td, t + 1e-9, side="right") - 1  # the last reading at or before each step
        vals = np.array([d.depth_m for d in res.depth])
        depth = np.where(idx >= 0, vals[np.clip(idx, 0, None)], np.nan)
    kw: dict[str, object] = {}
    events: list[tuple[float, str, str]] = []
    waypoints: tuple[object, ...] = ()
    if controller is not None:
        if len(controller.reference) == n:
            ref = np.array([r[1] for r in controller.reference])
            state = np.array([r[3] for r in controller.reference])  # the reference is only flown while RUNNING
            kw["heading_ref_rad"] = np.where(state == int(MissionState.RUNNING), ref, np.nan)
            kw["active_seq"] = np.array([r[4] for r in controller.reference])
        events = [(tr.t_s, f"mission: {tr}", "INFO") for tr in controller.log.transitions]
        events += [(rp.t_s, f"mission: item {rp.seq} {rp.outcome}", "INFO") for rp in controller.log.reports]
        waypoints = controller.mission.items
    truth = res.truth[:, [TC["t_s"], TC["north_m"], TC["east_m"], TC["current_speed_mps"]]]
    return save_run(target, list(res.nav), name=name, origin=res.origin, waypoints=waypoints, t_s=t,
                    nav=res.nav, heading_rad=[i.heading_rad for i in res.imu], commands=res.commands,
                    depth_m=depth, truth=truth, gps=res.gps, events=events, **kw)
