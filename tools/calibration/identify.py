"""The sea current identified from a logged circle manoeuvre (``hrc-auv identify-current``; docs/mathematics.md,
"Current identification").

The manoeuvre is found in the logged actuator commands (``manoeuvre_window``): the longest stretch of a
constant rudder (at least ``MIN_RUDDER_RAD``) with the thruster on, less ``settle_s`` at its start while
the turn settles; ``start_s`` / ``end_s`` choose the window instead. Positions come from a ``source``
(``SOURCES``): the logged GPS fixes; the strapdown INS alone (the log's own ``ins`` estimates, else
replayed from the logged AHRS samples from the GPS's position and velocity at the window's start); or GPS
minus the open-loop VDNM's displacement driven by the logged commands with no current (the residual, the
drift of the circle's centre, regressed directly). ``identify_source`` is the whole identification, for
anything with a tlog's fields (the current sweep calls it on in-process runs).

Refusals are ``IdentifyError``, worded in the functions' parameter names (``settle_s``, ``start_s``, ...);
``worded(FLAGS)`` words the same message in a command line's flags (``--settle-s``, ...).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.config import Config, CurrentIdConfig
from app.nav.current_id import (
    CurrentIdError,
    CurrentIdResult,
    identify_current,
    identify_current_from_residual,
    model_residual_positions,
)
from app.nav.strategy import StrategyInit, make_strategy
from app.vehicle_model import derive, steady_surge_speed_mps
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand
from tools.errors import InputError

SOURCES = ("gps", "ins", "model-residual")
MIN_RUDDER_RAD = 0.05  # a rudder held below this is steering, not the circle manoeuvre
RUDDER_TOL_RAD = 1e-3  # changes below this (float32 logging) are the same rudder
SETTLE_S = CurrentIdConfig.model_fields["settle_s"].default  # skipped after the rudder is set (nav.current_id)


# the functions' parameters a refusal can name, and the flag each is on this command's line
PARAMETERS = ("source", "settle_s", "start_s", "end_s")
FLAGS: dict[str, str] = {"source": "--source", "settle_s": "--settle-s", "start_s": "--start-s", "end_s": "--end-s"}


class IdentifyError(InputError):
    """The window or the positions cannot identify a current from these contents.

    ``template`` names the parameters it is about as ``{settle_s}``-style fields, and the other values
    as keywords: ``str(e)`` names the parameters (``settle_s -1.0: must be 0 or more``), ``worded(FLAGS)``
    names a command line's flags instead (``--settle-s -1.0: must be 0 or more``)."""

    def __init__(self, template: str, **values: object) -> None:
        self.template = template
        self.values = values
        super().__init__(self.worded({}))

    def __reduce__(self) -> tuple[Any, ...]:
        # rebuilt from the template and values (not from the worded message), across process pools too
        return (_rebuild_identify_error, (self.template, self.values))

    def worded(self, names: Mapping[str, str]) -> str:
        """The message with each parameter called by ``names[parameter]`` (its own name if absent)."""
        return self.template.format(**{p: names.get(p, p) for p in PARAMETERS}, **self.values)


def _rebuild_identify_error(template: str, values: dict[str, object]) -> IdentifyError:
    return IdentifyError(template, **values)


@dataclass(frozen=True, slots=True)
class Positions:
    t_s: np.ndarray
    north_m: np.ndarray
    east_m: np.ndarray
    what: str  # where they came from, for the report


def find_manoeuvre(commands: list[Any]) -> tuple[float, float, float] | None:
    """(start, end, rudder) of the longest run of commands holding one rudder of at least MIN_RUDDER_RAD
    with the thruster on; None if there is none."""
    if len(commands) < 2:
        return None
    t = np.array([c.t_s for c in commands])
    d = np.array([c.rudder_rad for c in commands])
    on = np.array([bool(c.thruster_on) and c.thruster_rpm > 0.0 for c in commands])
    held = on & (np.abs(d) >= MIN_RUDDER_RAD)
    best: tuple[float, float, float] | None = None
    i = 0
    n = t.size
    while i < n:
        if not held[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and held[j + 1] and abs(d[j + 1] - d[i]) <= RUDDER_TOL_RAD:
            j += 1
        if best is None or t[j] - t[i] > best[1] - best[0]:
            best = (float(t[i]), float(t[j]), float(d[i]))
        i = j + 1
    return best


def manoeuvre_window(contents: Any, *, settle_s: float = SETTLE_S, start_s: float | None = None,
                     end_s: float | None = None) -> tuple[float, float, str]:
    """(start, end, description) of the window to identify the current over: ``start_s``/``end_s`` if
    given, else the circle manoeuvre found in the commands less ``settle_s`` at its start."""
    if settle_s < 0.0:
        raise IdentifyError("{settle_s} {v}: must be 0 or more", v=settle_s)
    found = find_manoeuvre(contents.commands)
    if start_s is not None or end_s is not None:
        t0 = start_s if start_s is not None else -math.inf
        t1 = end_s if end_s is not None else math.inf
        if t1 <= t0:
            raise IdentifyError("{end_s} {e} is not after {start_s} {s}", e=end_s, s=start_s)
        return t0, t1, "window given by hand"
    if found is None:
        if not contents.commands:
            return -math.inf, math.inf, "whole log (no actuator commands logged to find the manoeuvre in)"
        raise IdentifyError("{path}: no circle manoeuvre in the commands: no stretch of a constant rudder of "
                            "{deg:.0f} deg or more with the thruster on ({start_s}/{end_s} choose a window by hand)",
                            path=contents.path, deg=math.degrees(MIN_RUDDER_RAD))
    t0, t1, rud = found
    return (t0 + settle_s, t1,
            f"rudder {math.degrees(rud):.1f} deg held {t0:.1f}-{t1:.1f} s, first {settle_s:g} s skipped")


def origin_of(contents: Any) -> Origin:
    """The tlog's mission origin, else its first valid GPS fix."""
    if contents.origin is not None:
        return contents.origin
    first = next((f for f in contents.gps if f.valid), None)
    if first is None:
        raise IdentifyError("{path}: no valid GPS fix (all GPS_RAW_INT have fix_type 1 or less)", path=contents.path)
    return Origin(first.lat_deg, first.lon_deg)


def gps_positions(contents: Any, origin: Origin, t0: float, t1: float) -> Positions:
    fixes = [f for f in contents.gps if f.valid and t0 <= f.t_s <= t1]
    t = np.array([f.t_s for f in fixes])
    ne = np.array([origin.to_ned(f.lat_deg, f.lon_deg) for f in fixes]).reshape(-1, 2)
    # a receiver may repeat a fix time; keep the first
    keep = np.concatenate([[True], np.diff(t) > 0.0]) if t.size else np.zeros(0, bool)
    n_invalid = sum(1 for f in contents.gps if not f.valid and t0 <= f.t_s <= t1)
    what = f"GPS_RAW_INT: {int(keep.sum())} fixes" + (f" ({n_invalid} without a fix left out)" if n_invalid else "")
    return Positions(t[keep], ne[keep, 0], ne[keep, 1], what)


def _gps_velocity(fix: Any, gps: Positions) -> tuple[float, float]:
    """Ground velocity N, E at a fix: the receiver's speed and course, else the positions' slope."""
    if math.isfinite(fix.speed_mps) and math.isfinite(fix.course_deg):
        c = math.radians(fix.course_deg)
        return fix.speed_mps * math.cos(c), fix.speed_mps * math.sin(c)
    k = (gps.t_s >= fix.t_s - 3.0) & (gps.t_s <= fix.t_s + 3.0)
    if k.sum() < 2:
        return 0.0, 0.0
    return (float(np.polyfit(gps.t_s[k], gps.north_m[k], 1)[0]), float(np.polyfit(gps.t_s[k], gps.east_m[k], 1)[0]))


def replay(contents: Any, cfg: Config, origin: Origin, strategy: str, t_start: float, t_end: float,
           init: Any, progress: Callable[[int], None] | None = None) -> Positions:
    """Step one navigation strategy over the logged AHRS samples (and the commands in force) in
    [t_start, t_end]; GPS is not given to it. ``progress(1)`` after each sample."""
    imu = [s for s in contents.imu if t_start <= s.t_s <= t_end]
    if len(imu) < 3:
        raise IdentifyError("{path}: {n} AHRS samples in the window {t0:.1f}-{t1:.1f} s", path=contents.path,
                            n=len(imu), t0=t_start, t1=t_end)
    cmds = contents.commands
    if not cmds:
        cmds = [ActuatorCommand(t_s=imu[0].t_s, thruster_rpm=0.0, rudder_rad=0.0, stern_plane_rad=0.0,
                                thruster_on=False)]
    st = make_strategy(strategy, cfg, origin, init)
    out = np.empty((len(imu), 3))
    ci = 0
    for k, s in enumerate(imu):
        if progress is not None:
            progress(1)
        while ci + 1 < len(cmds) and cmds[ci + 1].t_s <= s.t_s:
            ci += 1
        e = st.step(s, cmds[ci], None)
        out[k] = (e.t_s, e.north_m, e.east_m)
    if not np.isfinite(out).all():
        raise IdentifyError("{path}: the {strategy} replay produced non-finite positions", path=contents.path,
                            strategy=strategy)
    return Positions(out[:, 0], out[:, 1], out[:, 2],
                     f"{strategy} replayed over {len(imu)} AHRS samples {imu[0].t_s:.1f}-{imu[-1].t_s:.1f} s")


def ins_positions(contents: Any, cfg: Config, origin: Origin, gps: Positions, t0: float, t1: float,
                  progress: Callable[[int], None] | None = None) -> Positions:
    logged = contents.nav_by_strategy().get("ins") if contents.nav else None
    if logged:
        est = [e for e in logged if t0 <= e.t_s <= t1]
        t = np.array([e.t_s for e in est])
        return Positions(t, np.array([e.north_m for e in est]), np.array([e.east_m for e in est]),
                         f"logged nav strategy 'ins': {len(est)} estimates")
    if not contents.imu:
        raise IdentifyError("{source} ins: {path}: no AHRS samples (HIGHRES_IMU + ATTITUDE_QUATERNION) and no "
                            "logged 'ins' estimates to take the INS positions from", path=contents.path)
    if gps.t_s.size == 0:
        raise IdentifyError("{source} ins: {path}: no GPS fix in the window to start the INS from", path=contents.path)
    start = max(t0, float(gps.t_s[0]))
    fix = next(f for f in contents.gps if f.valid and f.t_s >= start)
    i0 = next((s for s in contents.imu if s.t_s >= fix.t_s), None)
    if i0 is None:
        raise IdentifyError("{source} ins: {path}: no AHRS sample after the first GPS fix of the window "
                            "(t_s {t:.1f})", path=contents.path, t=fix.t_s)
    vn, ve = _gps_velocity(fix, gps)
    n0, e0 = origin.to_ned(fix.lat_deg, fix.lon_deg)
    psi = i0.heading_rad
    init = StrategyInit(t_s=i0.t_s, north_m=n0, east_m=e0, heading_rad=psi,
                        u_mps=vn * math.cos(psi) + ve * math.sin(psi), v_mps=-vn * math.sin(psi) + ve * math.cos(psi),
                        r_radps=float(i0.gyro_frd_radps[2]), current_speed_mps=0.0, current_dir_rad=0.0)
    return replay(contents, cfg, origin, "ins", i0.t_s, t1, init, progress)


def model_positions(contents: Any, cfg: Config, origin: Origin, t1: float) -> Positions:
    i0 = contents.imu[0]
    c0 = next((c for c in contents.commands if c.t_s >= i0.t_s), contents.commands[0])
    rpm = c0.thruster_rpm if c0.thruster_on else 0.0
    u0 = steady_surge_speed_mps(derive(cfg.vehicle), rpm) if rpm > 0.0 else 0.0
    init = StrategyInit(t_s=i0.t_s, heading_rad=i0.heading_rad, u_mps=u0, r_radps=float(i0.gyro_frd_radps[2]),
                        rpm=rpm, rudder_rad=c0.rudder_rad, current_speed_mps=0.0, current_dir_rad=0.0)
    return replay(contents, cfg, origin, "vdnm-open-loop", i0.t_s, t1, init)


@dataclass(frozen=True, slots=True, eq=False)
class Identified:
    """One source's identification over one window: what ``hrc-auv identify-current`` reports."""

    result: CurrentIdResult
    positions: Positions  # what the fit used (for model-residual: the residual, the centre track)
    measured: Positions | None  # the GPS positions behind a model residual, else None
    window: str  # how the window was chosen


def identify_source(contents: Any, cfg: Config, source: str, *, cid: CurrentIdConfig | None = None,
                    settle_s: float = SETTLE_S, start_s: float | None = None,
                    end_s: float | None = None, progress: Callable[[int], None] | None = None) -> Identified:
    """Identify the current from one ``source`` (``SOURCES``) of a tlog's contents (or of anything with
    the same fields: ``gps``, ``imu``, ``commands``, ``origin``, ``nav``, ``path``), over the window
    ``manoeuvre_window`` chooses. Raises IdentifyError naming what is missing or why the fit failed.
    ``progress(1)``: one more AHRS sample replayed (``ins``, when the log holds no INS estimate)."""
    if source not in SOURCES:
        raise IdentifyError("{source} {name!r}: unknown; known: {known}", name=source, known=", ".join(SOURCES))
    cid = cid or cfg.nav.current_id
    t0, t1, window = manoeuvre_window(contents, settle_s=settle_s, start_s=start_s, end_s=end_s)
    origin = origin_of(contents)
    gps = gps_positions(contents, origin, t0, t1)
    measured: Positions | None = None
    try:
        if source == "gps":
            if gps.t_s.size == 0:
                raise IdentifyError("{source} gps: {path}: no valid GPS fix in the window ({window})",
                                    path=contents.path, window=window)
            pos = gps
            res = identify_current(pos.t_s, pos.north_m, pos.east_m, cid)
        elif source == "ins":
            pos = ins_positions(contents, cfg, origin, gps, t0, t1, progress)
            res = identify_current(pos.t_s, pos.north_m, pos.east_m, cid)
        else:
            if gps.t_s.size == 0:
                raise IdentifyError("{source} model-residual: {path}: no valid GPS fix in the window",
                                    path=contents.path)
            model = model_positions(contents, cfg, origin, t1)
            inside = (gps.t_s >= model.t_s[0]) & (gps.t_s <= model.t_s[-1])
            tg = gps.t_s[inside]
            mn = np.interp(tg, model.t_s, model.north_m)
            me = np.interp(tg, model.t_s, model.east_m)
            rn, re = model_residual_positions(gps.north_m[inside], gps.east_m[inside], mn, me)
            pos = Positions(tg, rn, re, f"{gps.what} minus the {model.what}, no current")
            measured = Positions(tg, gps.north_m[inside], gps.east_m[inside], gps.what)
            res = identify_current_from_residual(pos.t_s, pos.north_m, pos.east_m, cid)
    except CurrentIdError as e:
        hint = ""
        if source == "ins" and gps.t_s.size:
            tl = min(float(pos.t_s[-1]), float(gps.t_s[-1]))
            d = math.hypot(float(np.interp(tl, pos.t_s, pos.north_m) - np.interp(tl, gps.t_s, gps.north_m)),
                           float(np.interp(tl, pos.t_s, pos.east_m) - np.interp(tl, gps.t_s, gps.east_m)))
            hint = f"; the INS positions ended {d:.0f} m from GPS at t_s {tl:.1f}"
        raise IdentifyError("{source} {name} ({window}): {why}{hint}", name=source, window=window, why=e,
                            hint=hint) from None
    return Identified(res, pos, measured, window)


# --------------------------------------------------------------------------------------------------
# Output
# --------------------------------------------------------------------------------------------------


def write_png(path: Path, res: CurrentIdResult, pos: Positions, measured: Positions | None, title: str) -> None:
    import matplotlib  # the analysis extra, loaded only to plot (and its file backend chosen first)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # (the extra, once its backend is chosen)

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 6), gridspec_kw={"width_ratios": [1.2, 1]})
    if measured is not None:
        ax.plot(measured.east_m, measured.north_m, color="0.75", lw=0.8, label="measured positions (GPS)")
    if res.method == "circumcentres":
        ax.plot(pos.east_m, pos.north_m, color="0.6", lw=0.8, label="positions")
        ax.scatter(res.centres_m[:, 1], res.centres_m[:, 0], s=3, color="0.45",
                   label="raw circumcentres (the paper's line is through these)")
        # the paper's line through the raw centres, over their extent along it
        b = math.radians(res.beta_c_line_deg)
        u = np.array([math.cos(b), math.sin(b)])
        mu = res.centres_m.mean(0)
        s = (res.centres_m - mu) @ u
        seg = mu + np.outer([s.min(), s.max()], u)
        ax.plot(seg[:, 1], seg[:, 0], "--", color="0.2", lw=1.2,
                label=f"paper's line, {res.beta_c_line_deg:.1f} deg")
    c = res.fit_centres_m
    used = res.fit_weights >= 1.0
    sc = ax.scatter(c[used, 1], c[used, 0], c=res.fit_centres_t_s[used], s=6, cmap="viridis",
                    label="centres of the drift-corrected circles" if res.method == "circumcentres"
                    else "residual (centre track)")
    if (~used).any():
        ax.scatter(c[~used, 1], c[~used, 0], marker="x", s=14, color="tab:red", lw=0.8,
                   label=f"down-weighted ({int((~used).sum())})")
    tl = np.array([res.fit_centres_t_s[0], res.fit_centres_t_s[-1]])
    line = res.fitted_centre_m(tl)
    ax.plot(line[:, 1], line[:, 0], color="tab:red", lw=2, label=f"c(t) = c0 + v_c t, {res.beta_c_deg:.1f} deg")
    ax.annotate("", xy=(line[1, 1], line[1, 0]), xytext=(line[0, 1], line[0, 0]),
                arrowprops={"arrowstyle": "->", "color": "tab:red", "lw": 2})
    ax.set_xlabel("east, m")
    ax.set_ylabel("north, m")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, lw=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.colorbar(sc, ax=ax, label="t, s", shrink=0.7)
    fit = res.fitted_centre_m(res.fit_centres_t_s)
    for k, (name, col) in enumerate((("north", "tab:blue"), ("east", "tab:orange"))):
        bx.plot(res.fit_centres_t_s, c[:, k], ".", ms=2, color=col, label=f"centre {name}")
        bx.plot(res.fit_centres_t_s, fit[:, k], "-", color=col, lw=1.5, label=f"fit {name}")
    bx.set_xlabel("t, s")
    bx.set_ylabel("m")
    bx.grid(True, lw=0.3)
    bx.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def profile_toml(res: CurrentIdResult, source: str, log: str) -> str:
    beta = (res.beta_c_deg + 180.0) % 360.0 - 180.0  # the config's range is [-360, 360]
    return (f"# hrc-auv identify-current {log} --source {source}\n"
            f"# beta_c {res.beta_c_deg:.2f} +- {res.beta_c_se_deg:.2f} deg, V_c {res.V_c_mps:.4f} +- "
            f"{res.V_c_se_mps:.4f} m/s, {res.n_centres_used} centres\n"
            f"# layer it over the vehicle file: --profile {{this file}}\n"
            "[nav]\n"
            f"current_speed0_mps = {min(res.V_c_mps, 2.0):.4f}\n"
            f"current_direction_deg = {beta:.2f}\n")
