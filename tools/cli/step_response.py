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
from pathlib import Path

from app.config import ConfigError, load_config
from tools.analysis.step_response import depth_hold, heading_step, write_png
from tools.cli import ToolError
from tools.cli.progress import Bar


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

    with Bar(total=round(args.duration_s / cfg.sim.dt_s), desc="heading step", unit="step", disable=args.json,
             mininterval=0.5) as bar:
        hf, hd = heading_step(cfg, args.step_deg, args.duration_s, args.rpm, args.band_deg, progress=bar)
    df = dd = None
    if not args.no_depth:
        with Bar(total=300.0, desc="depth hold", unit="sim s", disable=args.json, mininterval=0.5) as bar:
            df, dd = depth_hold(cfg, args.depth_m, args.sea_state, seed=args.seed, progress=bar)
    png = out / "step_response.png"
    write_png(png, hd, hf, dd, df)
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
