"""``hrc-auv replay LOG.tlog``: a run's log fed through the vehicle tick the app runs, on its logged timeline.

Reads a tlog from ``hrc-auv run``, ``hrc-auv sitl`` (RUN/app/run.tlog) or ``hrc-auv simulate`` with what sits
beside it (its config.json, calibration.toml, nav_start.json; ``app.replay``), replays the strategies asked
for (default: the ones logged), and writes nav.csv (every strategy's estimate at the AHRS rate, the columns
``simulate`` writes), nav.png and summary.json. It prints how far the replayed estimate is from the logged
one (with the run's own config the goal is bit-identical, at most 1e-9 m; otherwise the first sample that
moved and by how much) and the navigation metrics: against the truth when the log holds SIM_STATE or sits
in a SITL run folder, against the GPS fixes otherwise. A log cut short or corrupted replays up to the damage
and says where it stopped. ``--rerun save=FILE`` (or spawn, connect[=URL], serve) turns the replay into a
rerun recording (``app.viz``): the replayed estimates, the GPS fixes, the logged commands and AHRS heading,
the truth when known, the logged notices and mission transitions.

Exit status: 0 replayed (also when a what-if config moves the estimate); 2 a log or option refused; 1 with
``--check`` when a logged strategy moved by more than ``--tol-m``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from app.nav.metrics import metrics_table
from app.nav.strategy import STRATEGIES
from app.params import ParamError, parse_param_args
from app.replay import ReplayError, load_run, metrics_against_gps, metrics_against_truth, replay
from app.viz import VizError, add_rerun_argument
from tools.cli import ToolError
from tools.cli.live import hold_if_serving
from tools.runs.jsonable import jsonable
from tools.runs.replay import rerun_recording, write_nav_csv, write_nav_png


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="a run's tlog through the vehicle tick: estimates, metrics, nav.png",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", help="the run's tlog (hrc-auv run / sitl / simulate)")
    p.add_argument("--strategy", default=None,
                   help="strategies to replay, comma-separated (mains, baseline, ins, vdnm-open-loop; default: "
                        "the logged ones, the run's steering strategy first)")
    p.add_argument("--calibration", default=None, help="EM calibration for the MA-INS (default: the run's own)")
    p.add_argument("--config", default=None, help="vehicle TOML instead of the run's config.json")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a parameter over the run's config (ids as on the ground-station link), repeatable")
    p.add_argument("--out", default=None, help="output folder (default: replay/ beside the log)")
    p.add_argument("--tol-m", type=float, default=1e-9,
                   help="a replayed estimate further than this from the logged one has moved (default 1e-9 m)")
    p.add_argument("--check", action="store_true", help="exit 1 when a logged strategy moved by more than --tol-m")
    p.add_argument("--no-plot", action="store_true", help="skip nav.png")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    add_rerun_argument(p)
    p.set_defaults(func=run)


def _params(items: list[str]) -> dict[str, float]:
    try:
        return parse_param_args(items)
    except ParamError as e:
        raise ToolError(str(e)) from None


def _strategies(text: str | None) -> list[str] | None:
    if text is None:
        return None
    names = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in names if s not in STRATEGIES]
    if not names or bad or len(set(names)) != len(names):
        raise ToolError(f"--strategy {text}: give distinct names among {', '.join(STRATEGIES)}")
    return names


def run(args: argparse.Namespace) -> int:
    if not (args.tol_m >= 0.0 and math.isfinite(args.tol_m)):
        raise ToolError(f"--tol-m {args.tol_m}: a distance of at least 0 m")
    names = _strategies(args.strategy)
    params = _params(args.param)
    log = Path(args.log)
    t0 = time.perf_counter()
    try:
        inp = load_run(log, config=args.config, calibration=args.calibration, params=params)
    except ReplayError as e:
        raise ToolError(str(e)) from None
    t_read = time.perf_counter() - t0
    out = Path(args.out) if args.out else log.parent / "replay"
    if out.exists() and not out.is_dir():
        raise ToolError(f"--out {out}: exists and is not a folder")
    n = len(inp.contents.steps)
    bar = tqdm(total=n, desc="replay", unit="sample", disable=True if args.json else None, leave=False)

    def progress(done: int, _total: int) -> None:
        bar.update(done - bar.n)

    t1 = time.perf_counter()
    try:
        res = replay(inp, names, tol_m=args.tol_m, progress=progress)
    except ReplayError as e:
        raise ToolError(str(e)) from None
    finally:
        bar.close()
    t_replay = time.perf_counter() - t1
    if inp.truth is not None:
        metrics, against = metrics_against_truth(inp.truth, res), f"truth ({inp.truth_source})"
    else:
        metrics, against = metrics_against_gps(inp, res), "the GPS fixes (no truth in or beside the log)"
    out.mkdir(parents=True, exist_ok=True)
    write_nav_csv(out / "nav.csv", res)
    if not args.no_plot:
        write_nav_png(out / "nav.png", inp, res, f"replay of {log}")
    sim_s = float(res.t_s[-1] - res.t_s[0]) if res.steps > 1 else 0.0
    info: dict[str, Any] = {
        "log": str(log), "out": str(out), "config": inp.config_source, "calibration": inp.calibration_source,
        "params": inp.params, "strategies": list(res.strategies), "logged_strategies": list(inp.logged_strategies),
        "steps": res.steps, "skipped_no_command": res.skipped_no_command, "sim_time_s": round(sim_s, 3),
        "damage": inp.damage, "warnings": inp.contents.warnings[:5],
        "read_s": round(t_read, 3), "replay_s": round(t_replay, 3),
        "replay_s_per_hour_per_strategy": round(t_replay / max(sim_s, 1e-9) * 3600.0 / len(res.strategies), 3),
        "param_changes": [{"t_s": t, "overrides": ev.overrides, "source": ev.source} for t, ev in inp.param_changes],
        "current_ids": [c.to_dict() if hasattr(c, "to_dict") else repr(c) for c in res.current_ids],
        "against": against,
        "diff": {k: jsonable(d.to_dict()) for k, d in res.diffs.items()},
        "nav": {k: m.to_dict() for k, m in metrics.items()},
    }
    if args.rerun.on:
        info["rerun"] = _rerun(args.rerun, inp, res, f"replay of {log}")
    (out / "summary.json").write_text(json.dumps(jsonable(info), indent=2) + "\n")
    moved = [d for d in res.diffs.values() if not d.identical]
    if args.json:
        print(json.dumps(jsonable(info)))
    else:
        _print(info, res, list(metrics.values()))
    return 1 if args.check and moved else 0


def _rerun(target: Any, inp: Any, res: Any, name: str) -> str:
    """The replay recorded to rerun; what became of it, for the summary (a viewer out of reach is a warning)."""
    try:
        logger = rerun_recording(target, inp, res, name)
    except VizError as e:
        print(f"hrc-auv replay: warning: no rerun recording: {e}", file=sys.stderr)
        return f"failed: {e}"
    hold_if_serving(target, logger)
    return str(target)


def _print(info: dict[str, Any], res: Any, metrics: list[Any]) -> None:
    print(f"replayed {info['steps']} AHRS samples ({info['sim_time_s']:.1f} s) of {info['log']}")
    print(f"  config {info['config']}; calibration {info['calibration'] or 'none (data-sheet Q and R)'}")
    print(f"  read {info['read_s']:.2f} s, replay {info['replay_s']:.2f} s "
          f"({info['replay_s_per_hour_per_strategy']:.2f} s per hour of data per strategy)")
    if info["damage"]:
        print(f"  the log is damaged: {info['damage']}")
    for ch in info["param_changes"]:
        print(f"  parameter change applied again after t = {ch['t_s']:.2f} s ({ch['source']}): {ch['overrides']}")
    for c in res.current_ids:
        print(f"  current identified from the circle manoeuvre: {c.V_c_mps:.4f} m/s to {c.beta_c_deg:.2f} deg")
    if res.diffs:
        print("\nagainst the logged estimate:")
        for d in res.diffs.values():
            if d.identical:
                print(f"  {d.strategy:<15} same to {d.tol_m:g} m on {d.compared} samples "
                      f"(largest difference {d.worst_m:.2e} m)")
            else:
                print(f"  {d.strategy:<15} MOVED from sample {d.first_over_index} (t = {d.first_over_t_s:.2f} s, "
                      f"{d.first_over_m:.3e} m) on; largest {d.worst_m:.3e} m at t = {d.worst_t_s:.2f} s")
    not_logged = [s for s in res.strategies if s not in res.diffs]
    if not_logged:
        print(f"  not in the log (nothing to compare): {', '.join(not_logged)}")
    if metrics:
        print(f"\nnavigation against {info['against']}:")
        print(metrics_table(metrics))
    print(f"\noutputs: {info['out']}/ (nav.csv, nav.png, summary.json)", file=sys.stdout)
    if info.get("rerun"):
        print(f"rerun: {info['rerun']}")
