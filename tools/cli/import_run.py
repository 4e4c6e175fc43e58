"""``hrc-auv import --mti FILE --gps FILE [--autopilot FILE] [--pwm-map FILE] [--offset-s S|auto] [--config FILE]
-o RUN_DIR``: recordings made without the app (a raw Xbus capture of the MTi or MT Manager's ASCII export of
it, told apart by their content, an NMEA 0183 log, a
ground-station tlog of the autopilot or a CSV of its commands) turned into a run folder that ``hrc-auv
replay``, ``report``, ``calibrate`` and ``identify-current`` take as they take the app's (``tools.trials``;
docs: "Your own sea-trial data").

The MTi's clock is the timeline. The GPS and the autopilot are put on it by UTC when the MTi sent UtcTime,
else by ``--offset-s``: the UTC time of day, in seconds, at which the MTi's SampleTimeFine read zero, or
``auto``: estimated by matching the MTi's heading turns with the autopilot's ATTITUDE yaw (when its tlog
has it) or the GPS course (printed with its standard error; refused when the match is not clear). When the
autopilot log keeps a clock of its own (a ground station's computer, an autopilot's), ``--autopilot-offset-s``
gives its time of day at the MTi's clock zero, or ``auto``: estimated from its logged yaw (ATTITUDE, ATT)
against the MTi's heading; ``--offset-s auto`` then takes the GPS course alone.
Prints what was written and what was skipped (also in RUN_DIR/summary.json). Exit status 2: a file refused.
"""

from __future__ import annotations

import argparse
import json
import math

from tools.trials.importer import import_run


def _offset(text: str) -> float | str:
    if text == "auto":
        return text
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r}: seconds (a finite number) or 'auto' expected")
    return v


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("import", help="sea-trial recordings (MTi Xbus, NMEA, autopilot tlog) to a run folder",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mti", required=True, metavar="FILE",
                   help="the MTi's raw Xbus capture, or MT Manager's ASCII export (.txt): told apart by content")
    p.add_argument("--gps", required=True, metavar="FILE", help="the GPS's NMEA 0183 log")
    p.add_argument("--autopilot", default=None, metavar="FILE",
                   help="the commands: a ground-station tlog (SERVO_OUTPUT_RAW or ACTUATOR_OUTPUT_STATUS), an "
                        "ArduPilot DataFlash .bin (RCOU) or a CSV of time, rpm and angles: told apart by content")
    p.add_argument("--pwm-map", default=None, metavar="FILE",
                   help="vehicle TOML whose links.autopilot PWM maps read the tlog's PWM (default: --config's)")
    p.add_argument("--offset-s", type=_offset, default=None, metavar="S|auto",
                   help="UTC time of day (s) at the MTi's clock zero (needed when the capture has no UtcTime), "
                        "or auto: estimated from the heading turns")
    p.add_argument("--autopilot-offset-s", type=_offset, default=None, metavar="S|auto",
                   help="the autopilot log's time of day (s) at the MTi's clock zero, when its clock is not the "
                        "GPS's; or auto: estimated from its ATTITUDE/ATT yaw (default: --offset-s serves both)")
    p.add_argument("--config", default=None, help="vehicle TOML: the rate, the PWM maps (default config/hrc_auv.toml)")
    p.add_argument("-o", "--out", required=True, metavar="RUN_DIR", help="the run folder to write")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    res = import_run(args.mti, args.gps, args.out, autopilot_path=args.autopilot, offset_s=args.offset_s,
                     autopilot_offset_s=args.autopilot_offset_s, config=args.config, pwm_map=args.pwm_map)
    if args.json:
        print(json.dumps(res.summary))
        return 0
    print(f"wrote {res.log_path}: {res.samples} MTi samples, {res.fixes} fixes, {res.commands} commands "
          f"(aligned by {res.alignment}, offset {res.offset_s:.3f} s)")
    if (e := res.estimate) is not None:
        print(f"  offset estimated from {e.source}: +/- {e.std_error_s * 1e3:.1f} ms (standard error), "
              f"correlation {e.correlation:.3f} over {e.intervals} intervals, next best peak {e.runner_up:.2f}")
    if res.autopilot_alignment in ("offset", "auto"):
        print(f"  the autopilot log on its own clock: offset {res.autopilot_offset_s:.3f} s "
              f"({res.autopilot_offset_s - res.offset_s:+.3f} s from the GPS's, {res.autopilot_alignment})")
    if (e := res.autopilot_estimate) is not None:
        print(f"  its offset estimated from {e.source}: +/- {e.std_error_s * 1e3:.1f} ms (standard error), "
              f"correlation {e.correlation:.3f} over {e.intervals} intervals, next best peak {e.runner_up:.2f}")
    for reason, n in sorted(res.skipped.items()):
        print(f"  skipped {n}: {reason}")
    gps_steps = res.summary["gps"]["clock_steps"]
    ap_steps = (res.summary["autopilot"] or {}).get("clock_steps", [])
    for where, step in gps_steps:
        print(f"  GPS clock step at {where}: {step:+.2f} s (placed as it reads)")
    for where, step in ap_steps:
        print(f"  autopilot log clock step at {res.summary['autopilot']['where_unit']} {where}: {step:+.3f} s "
              "(a gap, or its clock set ahead: placed as it reads)")
    for note in res.notes:
        print(f"  note: {note}")
    print(f"next: hrc-auv replay {res.log_path} --strategy {','.join(res.summary['strategies'])}")
    return 0
