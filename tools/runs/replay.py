"""A replayed run's files (``app.replay`` replays the log): nav.csv in ``hrc-auv simulate``'s columns, nav.png
against the truth or the GPS, and the replay as a rerun recording."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from app.viz import save_run, severity_level
from drivers.vocab.truth_columns import TC
from tools.runs.files import NAV_COLUMNS, nav_csv_line


def write_nav_csv(path: Path, res: Any) -> None:
    """Every replayed estimate, at the AHRS rate, in ``hrc-auv simulate``'s columns."""
    with open(path, "w", newline="") as f:
        f.write(",".join(NAV_COLUMNS) + "\n")
        for name in res.strategies:
            for e in res.nav[name]:
                if e is not None:
                    f.write(nav_csv_line(name, e))


def write_nav_png(path: Path, inp: Any, res: Any, title: str) -> None:
    """Paths, error against the reference, current speed: against the truth when known, the GPS otherwise."""
    import matplotlib  # the analysis extra, loaded only to plot (and its file backend chosen first)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # (the extra, once its backend is chosen)

    fig, axes = plt.subplots(1, 3, figsize=(17, 5.5))
    ax0, ax1, ax2 = axes
    origin = inp.origin
    fixes = [g for g in inp.contents.gps if g.valid and math.isfinite(g.lat_deg)]
    if fixes:
        ne = np.array([origin.to_ned(g.lat_deg, g.lon_deg) for g in fixes])
        ax0.plot(ne[:, 1], ne[:, 0], ".", ms=2, color="0.6", label="GPS fixes")
    truth = inp.truth
    if truth is not None:
        ax0.plot(truth[:, TC["east_m"]], truth[:, TC["north_m"]], "k", lw=2.0, label="truth")
        ax2.plot(truth[:, TC["t_s"]], truth[:, TC["current_speed_mps"]], "k", lw=1.5, label="truth")
    for name in res.strategies:
        est = [e for e in res.nav[name] if e is not None]
        if not est:
            continue
        t = np.array([e.t_s for e in est])
        n = np.array([e.north_m for e in est])
        e_ = np.array([e.east_m for e in est])
        ax0.plot(e_, n, lw=1.0, label=name)
        vc = np.array([e.current_speed_mps for e in est])
        if np.isfinite(vc).any():
            ax2.plot(t, vc, lw=1.0, label=name)
        if truth is not None:
            tt = truth[:, TC["t_s"]]
            ax1.plot(tt, np.hypot(np.interp(tt, t, n) - truth[:, TC["north_m"]],
                                  np.interp(tt, t, e_) - truth[:, TC["east_m"]]), lw=1.0, label=name)
        elif fixes:
            tf = np.array([g.t_s for g in fixes])
            ax1.plot(tf, np.hypot(np.interp(tf, t, n) - ne[:, 0], np.interp(tf, t, e_) - ne[:, 1]), lw=1.0,
                     label=name)
    ref = "truth" if truth is not None else "GPS fixes"
    ax0.set_aspect("equal", adjustable="datalim")
    ax0.set(xlabel="east [m]", ylabel="north [m]", title="paths")
    ax1.set_yscale("log")
    ax1.set(xlabel="time [s]", ylabel=f"horizontal error against {ref} [m]", title="position error")
    ax2.set(xlabel="time [s]", ylabel="current speed [m/s]", title="current speed estimate")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def rerun_recording(target: Any, inp: Any, res: Any, name: str) -> Any:
    """The replay as a rerun recording (``app.viz.save_run``) to ``target``; its logger. ``app.viz.VizError``
    when the viewer or file cannot be reached."""

    steps = [s for s in inp.contents.steps if s.command is not None]  # res's steps, in order
    assert len(steps) == res.steps
    depth, last = np.full(len(steps), np.nan), math.nan
    for k, s in enumerate(steps):
        if s.depth:
            last = s.depth[-1].depth_m
        depth[k] = last
    truth = None
    if inp.truth is not None:
        truth = inp.truth[:, [TC["t_s"], TC["north_m"], TC["east_m"], TC["current_speed_mps"]]]
    if inp.contents.texts:  # the recorder's STATUSTEXT: transitions, notices, events
        events = [(t, text, severity_level(sev)) for t, sev, text in inp.contents.texts]
    else:
        events = [(tr.t_s, f"mission: {tr.from_state.name} -> {tr.to_state.name}", "INFO") for tr in inp.transitions]
    return save_run(target, res.strategies, name=name, origin=inp.origin, t_s=res.t_s, nav=res.nav,
                    heading_rad=[s.imu.heading_rad for s in steps], commands=[s.command for s in steps],
                    depth_m=depth, truth=truth, gps=inp.contents.gps, events=events)
