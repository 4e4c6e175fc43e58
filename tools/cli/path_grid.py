"""``hrc-auv path-grid``: the path-following goals over plans x currents x directions x seeds, each case
flown in-process with the app's guidance and with the paper's plain LOS beside it (``tools.analysis.path_grid``;
docs/path-following.md). ``--size small`` a first look (the demo plan, one current, on truth: a minute; make test
flies it on the shorter test plan); ``--size full`` the goal grid
(3 plans x 3 currents x 4 directions x 3 seeds x 2 guidances: 216 runs, hours; ``make path-grid``). Each row is
printed, and appended to ``--jsonl`` when given, as its case ends, so a run cut short keeps what it flew.

Exit status: 0 every app-guidance case met every goal, 1 some did not, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path

from app.config import Config
from tools.analysis.path_grid import (
    FULL,
    GUIDANCES,
    SMALL,
    GridRow,
    PathGridInputError,
    fly_case,
    fly_track,
    format_table,
    grid_cases,
    plot_tracks,
    row_from_json,
    row_json,
    time_ok,
)
from tools.cli import EXIT_FINDING, EXIT_OK, ToolError
from tools.cli.args import config_from_args


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(","))


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("path-grid", help="path-following goals over plans x currents x directions x seeds",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--size", choices=("small", "full"), default="small")
    p.add_argument("--plans", default=None, help="comma-separated: S2, demo, lawnmower or plan files (the size's)")
    p.add_argument("--currents-mps", type=_floats, default=None, help="comma-separated current speeds")
    p.add_argument("--dirs-deg", type=_floats, default=None, help="comma-separated directions the current flows to")
    p.add_argument("--seeds", default=None, help="comma-separated seeds")
    p.add_argument("--guidance", default=",".join(GUIDANCES), help="app, paper or both (default both)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--jsonl", type=Path, default=None, help="append each row to this file as it ends")
    p.add_argument("--from-jsonl", type=Path, action="append", default=[], metavar="FILE",
                   help="fly nothing: the table of the rows in these files (repeatable; a later row of the same "
                        "case replaces an earlier one)")
    p.add_argument("--figure", type=Path, default=None, metavar="PNG",
                   help="fly only the selection's first plan, current, direction and seed, each guidance, and draw "
                        "their tracks side by side into this PNG (the plan, the arcs flown, truth and estimate)")
    p.add_argument("--config", default=None, help="vehicle TOML (default config/hrc_auv.toml)")
    p.add_argument("--profile", action="append", default=[], help="config profile to layer (repeatable)")
    p.set_defaults(func=run)


def _fly(job: tuple[Config, object]) -> GridRow:
    cfg, case = job
    return fly_case(cfg, case)  # type: ignore[arg-type]


def run(args: argparse.Namespace) -> int:
    if args.from_jsonl:
        return _table_from(args.from_jsonl)
    cfg = config_from_args(args)
    size = FULL if args.size == "full" else SMALL
    try:
        if args.plans:
            size = replace(size, plans=tuple(args.plans.split(",")))
        if args.currents_mps:
            size = replace(size, currents_mps=args.currents_mps)
        if args.dirs_deg:
            size = replace(size, dirs_deg=args.dirs_deg)
        if args.seeds:
            size = replace(size, seeds=tuple(int(s) for s in args.seeds.split(",")))
    except ValueError as e:
        raise ToolError(f"--seeds {args.seeds}: {e}") from None
    if not 1 <= args.workers <= 64:
        raise ToolError(f"--workers {args.workers}: allowed 1-64")
    try:
        cases = grid_cases(size, tuple(args.guidance.split(",")))
    except PathGridInputError as e:
        raise ToolError(str(e)) from None
    if args.figure is not None:
        return _figure(cfg, cases, args.figure, args.jsonl)
    print(f"{len(cases)} cases")
    rows: list[GridRow] = []

    def done(r: GridRow) -> None:
        rows.append(r)
        c = r.case
        print(f"{Path(c.plan).stem} {c.guidance} V_c {c.current_mps} dir {c.dir_deg:g} seed {c.seed}: "
              f"complete {r.complete} time {r.mission_s:.0f} s |xt| {r.mean_xt_worst_m:.2f} m path rms "
              f"{r.path_rms_worst_m:.1f} m plan max {r.plan_max_m:.1f} m (allow {r.plan_allow_m:.0f}) "
              f"[{r.wall_s:.0f} s]", flush=True)
        if args.jsonl is not None:
            with args.jsonl.open("a") as f:
                f.write(json.dumps(row_json(r)) + "\n")

    if args.workers == 1:
        for c in cases:
            done(fly_case(cfg, c))
    else:
        with ProcessPoolExecutor(args.workers) as pool:
            for fut in as_completed([pool.submit(_fly, (cfg, c)) for c in cases]):
                done(fut.result())
    order = {c: i for i, c in enumerate(cases)}
    rows.sort(key=lambda r: order[r.case])
    return _verdict(rows)


def _figure(cfg: Config, cases: list, path: Path, jsonl: Path | None = None) -> int:
    """``--figure``: the first case of the selection, each guidance asked for, flown and drawn (its rows
    appended to ``--jsonl`` too, so the figure's flights join a grid run in parts)."""
    first = cases[0]
    same = [c for c in cases if replace(c, guidance=first.guidance) == first]
    print(f"{len(same)} cases for the figure: {Path(first.plan).stem}, V_c {first.current_mps:g} m/s to "
          f"{first.dir_deg:g} deg, seed {first.seed}", flush=True)
    tracks = []
    for c in same:
        tr = fly_track(cfg, c)
        print(f"  {c.guidance}: flown in {tr.row.wall_s:.0f} s", flush=True)
        tracks.append(tr)
        if jsonl is not None:
            with jsonl.open("a") as f:
                f.write(json.dumps(row_json(tr.row)) + "\n")
    print(f"figure: {plot_tracks(tracks, path)}")
    return _verdict([tr.row for tr in tracks])


def _verdict(rows: list[GridRow]) -> int:
    print(format_table(rows))
    tok = time_ok(rows)
    app = [r for r in rows if r.case.guidance == "app"]
    ok = all(r.mean_xt_ok and r.path_rms_ok and r.plan_max_ok and tok.get(r.case, True) for r in app)
    return EXIT_OK if ok else EXIT_FINDING


def _table_from(paths: list[Path]) -> int:
    by_case: dict[object, GridRow] = {}
    for p in paths:
        try:
            lines = p.read_text().splitlines()
        except OSError as e:
            raise ToolError(f"--from-jsonl {p}: {e.strerror}") from None
        for k, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                r = row_from_json(json.loads(line))
            except (ValueError, TypeError, KeyError) as e:
                raise ToolError(f"--from-jsonl {p}:{k}: not a path-grid row ({e})") from None
            by_case[r.case] = r
    rows = sorted(by_case.values(), key=lambda r: (r.case.plan, r.case.current_mps, r.case.dir_deg, r.case.seed,
                                                   GUIDANCES.index(r.case.guidance)))
    return _verdict(rows)
