"""The autopilot's step response on the NLDM (``hrc-auv step-response``): a heading step with the loop closed on
the truth in still water (``heading_step``), and a dive to a depth held in the harness with waves, current and
sensor noise (``depth_hold``); each with its figures (rise, settling, overshoot; worst and RMS error).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.config import Config
from app.config import replace as cfg_replace
from app.control.autopilot import Autopilot, ControlMeasurement
from app.guidance.rate_limiter import DepthReference
from app.vehicle_model import steady_surge_speed_mps
from drivers.vocab.messages import ActuatorCommand, GuidanceReference, ssa
from sim.harness import Harness, StepContext
from sim.nldm import Nldm, X
from sim.scenarios import InitialState, Scenario


@dataclass(frozen=True)
class StepFigures:
    step_deg: float
    rise_s: float  # 10 % to 90 % of the step
    settling_s: float  # last time outside +-band
    overshoot_pct: float
    band_deg: float
    peak_rudder_deg: float
    final_error_deg: float


def step_figures(t_s: np.ndarray, y: np.ndarray, step: float, band: float) -> tuple[float, float, float]:
    """(rise 10-90 %, settling into +-band, overshoot %) of a response ``y`` from 0 toward ``step``."""
    sgn = 1.0 if step >= 0 else -1.0
    yn = sgn * y
    s = abs(step)
    i10 = int(np.argmax(yn >= 0.1 * s)) if np.any(yn >= 0.1 * s) else -1
    i90 = int(np.argmax(yn >= 0.9 * s)) if np.any(yn >= 0.9 * s) else -1
    rise = float(t_s[i90] - t_s[i10]) if i10 >= 0 and i90 >= 0 else math.inf
    outside = np.nonzero(np.abs(y - step) > band)[0]
    if len(outside) == 0:
        settling = 0.0
    elif outside[-1] == len(y) - 1:
        settling = math.inf
    else:
        settling = float(t_s[outside[-1] + 1])
    overshoot = max(0.0, float(yn.max()) - s) / s * 100.0
    return rise, settling, overshoot


def heading_step(cfg: Config, step_deg: float = 30.0, duration_s: float = 120.0, rpm: float | None = None,
                 band_deg: float = 2.0, progress: Callable[[int], None] | None = None
                 ) -> tuple[StepFigures, dict[str, np.ndarray]]:
    """Close the heading loop on the NLDM (truth feedback, still water) and step the reference;
    ``progress(1)`` after each of the ``round(duration_s / cfg.sim.dt_s)`` steps."""
    plant = Nldm.from_config(cfg.vehicle)
    rpm = cfg.control.thruster_rpm if rpm is None else rpm

    x = plant.initial_state(u_mps=steady_surge_speed_mps(plant.hydro, rpm), rpm=rpm)
    ap = Autopilot(cfg_replace(cfg, {"control": {"thruster_mode": "rpm_setpoint"}}).control)
    dt = cfg.sim.dt_s
    n = round(duration_s / dt)
    zero = np.zeros(3)
    ref = GuidanceReference(t_s=0.0, heading_ref_rad=math.radians(step_deg), depth_ref_m=0.0, thruster_on=True,
                            thruster_rpm_setpoint=rpm)
    t = np.empty(n)
    psi = np.empty(n)
    rud = np.empty(n)
    cmd = np.zeros(3)
    for k in range(n):
        if progress is not None:
            progress(1)
        tk = k * dt
        meas = ControlMeasurement(heading_rad=x[X.PSI], yaw_rate_radps=x[X.R], depth_m=x[X.D],
                                  pitch_rad=x[X.THETA], pitch_rate_radps=x[X.Q], u_mps=x[X.UR])
        c = ap.step(ref, meas, tk)
        cmd[0], cmd[1], cmd[2] = c.rudder_rad, c.stern_plane_rad, c.thruster_rpm
        x = plant.step(x, cmd, zero, zero, dt)
        t[k] = tk + dt
        psi[k] = math.degrees(ssa(x[X.PSI]))
        rud[k] = math.degrees(x[X.DELTA_R])
    rise, settle, over = step_figures(t, psi, step_deg, band_deg)
    figs = StepFigures(step_deg=step_deg, rise_s=rise, settling_s=settle, overshoot_pct=over, band_deg=band_deg,
                       peak_rudder_deg=float(np.abs(rud).max()), final_error_deg=float(step_deg - psi[-1]))
    return figs, {"t_s": t, "heading_deg": psi, "rudder_deg": rud}


@dataclass(frozen=True)
class DepthFigures:
    depth_m: float
    sea_state: int
    hold_after_s: float
    max_error_m: float  # worst |true depth - reference| after hold_after_s
    rms_error_m: float
    overshoot_m: float
    peak_stern_plane_deg: float


def depth_hold(cfg: Config, depth_m: float = 5.0, sea_state: int = 2, duration_s: float = 300.0,
               hold_after_s: float = 90.0, seed: int = 1, progress: Callable[[float], None] | None = None
               ) -> tuple[DepthFigures, dict[str, np.ndarray]]:
    """Dive to ``depth_m`` and hold it in the harness (waves, current, sensor noise); sensors only.
    ``progress(dt_s)``: the simulated seconds flown since the last call (``duration_s`` in all)."""
    sc = Scenario(name="depth-hold", description=f"dive to {depth_m} m and hold, sea state {sea_state}",
                  duration_s=duration_s, initial=InitialState(rpm=cfg.control.thruster_rpm), sea_state=sea_state)
    ap = Autopilot(cfg.control)
    zref = DepthReference.from_config(cfg.guidance)
    zref.reset(0.0, 0.0)

    def controller(ctx: StepContext) -> ActuatorCommand:
        imu = ctx.imu
        depth = ctx.last_depth.depth_m if ctx.last_depth is not None else 0.0
        z, _ = zref.update(depth_m, ctx.t_s)
        ref = GuidanceReference(t_s=ctx.t_s, heading_ref_rad=0.0, depth_ref_m=z, thruster_on=True)
        meas = ControlMeasurement(heading_rad=imu.heading_rad, yaw_rate_radps=imu.gyro_frd_radps[2], depth_m=depth,
                                  pitch_rad=imu.pitch_rad, pitch_rate_radps=imu.gyro_frd_radps[1])
        return ap.step(ref, meas, ctx.t_s)

    h = Harness(cfg, sc, seed=seed, controller=controller)
    last = [0.0]

    def flown(t: float) -> None:
        if progress is not None:
            progress(t - last[0])
        last[0] = t

    res = h.run(progress=flown)
    t = res.column("t_s")
    d = res.column("down_m")
    stern = np.degrees(res.column("stern_plane_rad"))
    hold = t >= hold_after_s
    err = d[hold] - depth_m
    figs = DepthFigures(depth_m=depth_m, sea_state=sea_state, hold_after_s=hold_after_s,
                        max_error_m=float(np.abs(err).max()), rms_error_m=float(np.sqrt(np.mean(err**2))),
                        overshoot_m=float(max(0.0, d.max() - depth_m)), peak_stern_plane_deg=float(np.abs(stern).max()))
    return figs, {"t_s": t, "depth_m": d, "stern_plane_deg": stern, "pitch_deg": np.degrees(res.column("pitch_rad"))}


def write_png(path: Path, hd: dict[str, np.ndarray], hf: StepFigures, dd: dict[str, np.ndarray] | None,
          df: DepthFigures | None) -> None:
    import matplotlib  # the analysis extra, loaded only to plot (and its file backend chosen first)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # (the extra, once its backend is chosen)

    rows = 2 if dd is not None else 1
    fig, axes = plt.subplots(rows, 1, figsize=(9, 4.2 * rows), squeeze=False)
    ax = axes[0, 0]
    ax.plot(hd["t_s"], hd["heading_deg"], label="heading")
    ax.axhline(hf.step_deg, color="k", lw=0.8, ls="--", label="reference")
    ax.axhspan(hf.step_deg - hf.band_deg, hf.step_deg + hf.band_deg, color="g", alpha=0.15,
               label=f"+-{hf.band_deg:g} deg")
    ax.axvline(hf.settling_s, color="g", lw=0.8)
    ax.plot(hd["t_s"], hd["rudder_deg"], color="tab:orange", label="rudder, deg")
    ax.set_title(f"{hf.step_deg:g} deg heading step: rise {hf.rise_s:.1f} s, settling {hf.settling_s:.1f} s, "
                 f"overshoot {hf.overshoot_pct:.1f} %")
    ax.set_xlabel("t, s")
    ax.set_ylabel("deg")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="right")
    if dd is not None and df is not None:
        ax = axes[1, 0]
        ax.plot(dd["t_s"], dd["depth_m"], label="depth, m")
        ax.axhspan(df.depth_m - 0.2, df.depth_m + 0.2, color="g", alpha=0.15, label="+-0.2 m")
        ax.invert_yaxis()
        ax.set_ylabel("depth, m")
        ax2 = ax.twinx()
        ax2.plot(dd["t_s"], dd["stern_plane_deg"], color="tab:orange", lw=0.7, label="stern plane, deg")
        ax2.set_ylabel("stern plane, deg")
        ax.set_title(f"depth hold {df.depth_m:g} m, sea state {df.sea_state}: worst error {df.max_error_m:.3f} m "
                     f"after {df.hold_after_s:g} s")
        ax.set_xlabel("t, s")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
