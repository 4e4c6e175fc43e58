"""``hrc-auv step-response``: the autopilot's heading step and depth hold on the NLDM, as numbers and a plot.

Heading: a raw step of ``--step-deg`` (no reference rate limiter) at the cruise rpm in still water, the
loop closed on the plant's true heading and yaw rate; reports the 10-90 % rise time, the settling time
into +-``--band-deg``, the overshoot and the peak rudder. Depth: the in-process harness (plant,
environment at ``--sea-state``, the AHRS and depth-sensor models) dives to ``--depth-m`` through the
depth reference generator and holds it; the controller sees only the sensors. Reports the worst
depth error after ``--hold-after-s``. Writes ``step_response.png`` in ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from app.config import Config, ConfigError, load_config
from app.config import replace as cfg_replace
from app.control.autopilot import Autopilot, ControlMeasurement
from app.guidance.rate_limiter import DepthReference
from drivers.vocab.messages import ActuatorCommand, GuidanceReference, ssa
from sim.nldm import Nldm, X
from tools.cli import ToolError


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
                 band_deg: float = 2.0, show_progress: bool = False
                 ) -> tuple[StepFigures, dict[str, np.ndarray]]:
    """Close the heading loop on the NLDM (truth feedback, still water) and step the reference."""
    plant = Nldm.from_config(cfg.vehicle)
    rpm = cfg.control.thruster_rpm if rpm is None else rpm
    from app.vehicle_model import steady_surge_speed_mps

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
    for k in tqdm(range(n), desc="heading step", unit="step", disable=not show_progress, mininterval=0.5):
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
               hold_after_s: float = 90.0, seed: int = 1, show_progress: bool = False
               ) -> tuple[DepthFigures, dict[str, np.ndarray]]:
    """Dive to ``depth_m`` and hold it in the harness (waves, current, sensor noise); sensors only."""
    from sim.harness import Harness, StepContext
    from sim.scenarios import InitialState, Scenario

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
    bar = tqdm(total=duration_s, desc="depth hold", unit="sim s", disable=not show_progress, mininterval=0.5)
    last = [0.0]

    def progress(t: float) -> None:
        bar.update(t - last[0])
        last[0] = t

    res = h.run(progress=progress)
    bar.close()
    t = res.column("t_s")
    d = res.column("down_m")
    stern = np.degrees(res.column("stern_plane_rad"))
    hold = t >= hold_after_s
    err = d[hold] - depth_m
    figs = DepthFigures(depth_m=depth_m, sea_state=sea_state, hold_after_s=hold_after_s,
                        max_error_m=float(np.abs(err).max()), rms_error_m=float(np.sqrt(np.mean(err**2))),
                        overshoot_m=float(max(0.0, d.max() - depth_m)), peak_stern_plane_deg=float(np.abs(stern).max()))
    return figs, {"t_s": t, "depth_m": d, "stern_plane_deg": stern, "pitch_deg": np.degrees(res.column("pitch_rad"))}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("step-response", help="heading step and depth hold of the autopilot on the NLDM",
                       description=__doc__)
    p.add_argument("--out", default="out/step_response", help="folder for step_response.png")
    p.add_argument("--step-deg", type=float, default=30.0, help="heading step, deg (default 30)")
    p.add_argument("--band-deg", type=float, default=2.0, help="settling band, deg (default 2)")
    p.add_argument("--rpm", type=float, default=None, help="shaft speed (default control.thruster_rpm)")
    p.add_argument("--duration-s", type=float, default=120.0, help="heading step length, s")
    p.add_argument("--depth-m", type=float, default=5.0, help="depth to hold, m (default 5)")
    p.add_argument("--sea-state", type=int, default=2, help="sea state of the depth hold (default 2)")
    p.add_argument("--seed", type=int, default=1, help="seed of the depth-hold run")
    p.add_argument("--no-depth", action="store_true", help="heading step only")
    p.add_argument("--config", default=None, help="vehicle TOML (default config/hrc_auv.toml)")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON line")
    p.set_defaults(func=run)


def _plot(path: Path, hd: dict[str, np.ndarray], hf: StepFigures, dd: dict[str, np.ndarray] | None,
          df: DepthFigures | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config)
    except ConfigError as e:
        raise ToolError(str(e)) from None
    if not (0.0 < abs(args.step_deg) <= 180.0):
        raise ToolError(f"--step-deg {args.step_deg}: allowed (0, 180] deg in magnitude")
    if not (0.0 < args.band_deg < abs(args.step_deg)):
        raise ToolError(f"--band-deg {args.band_deg}: allowed (0, |step|) deg")
    if not (5.0 <= args.duration_s <= 3600.0):
        raise ToolError(f"--duration-s {args.duration_s}: allowed [5, 3600] s")
    rpm_max = cfg.vehicle.propeller.rpm_max
    if args.rpm is not None and not (50.0 <= args.rpm <= rpm_max):
        raise ToolError(f"--rpm {args.rpm}: allowed [50, {rpm_max:g}] rpm (vehicle.propeller.rpm_max)")
    if not (0.0 < args.depth_m <= cfg.guidance.max_depth_m):
        raise ToolError(f"--depth-m {args.depth_m}: allowed (0, {cfg.guidance.max_depth_m:g}] m (guidance.max_depth_m)")
    if not (0 <= args.sea_state <= 4):
        raise ToolError(f"--sea-state {args.sea_state}: allowed 0-4")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    hf, hd = heading_step(cfg, args.step_deg, args.duration_s, args.rpm, args.band_deg, show_progress=not args.json)
    df = dd = None
    if not args.no_depth:
        df, dd = depth_hold(cfg, args.depth_m, args.sea_state, seed=args.seed, show_progress=not args.json)
    png = out / "step_response.png"
    _plot(png, hd, hf, dd, df)
    h = cfg.control.heading
    if args.json:
        doc = {"heading": hf.__dict__, "depth": None if df is None else df.__dict__, "plot": str(png),
               "gains": {"heading": h.model_dump(), "depth": cfg.control.depth.model_dump(),
                         "pitch": cfg.control.pitch.model_dump()}}
        print(json.dumps(doc))
        return 0
    print(f"heading step {hf.step_deg:g} deg (no rate limiter), kp {h.kp:g} ki {h.ki:g} kd {h.kd:g}:")
    print(f"  rise 10-90 %   {hf.rise_s:6.1f} s")
    print(f"  settling +-{hf.band_deg:g}  {hf.settling_s:6.1f} s")
    print(f"  overshoot      {hf.overshoot_pct:6.1f} %")
    print(f"  peak rudder    {hf.peak_rudder_deg:6.1f} deg")
    print(f"  final error    {hf.final_error_deg:6.2f} deg")
    if df is not None:
        print(f"depth hold {df.depth_m:g} m, sea state {df.sea_state} (sensors, waves, current):")
        print(f"  worst error after {df.hold_after_s:g} s  {df.max_error_m:.3f} m (RMS {df.rms_error_m:.3f} m)")
        print(f"  overshoot of the dive      {df.overshoot_m:.3f} m")
        print(f"  peak stern plane           {df.peak_stern_plane_deg:.1f} deg")
    print(f"plot: {png}")
    return 0
