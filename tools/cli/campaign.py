"""``hrc-auv campaign SPEC.toml``: a Monte Carlo grid of ``hrc-auv evaluate`` runs on Dask distributed.

The spec (TOML; ``config/campaigns/example.toml``) names the scenarios, the seeds, the strategies flown, an
optional duration, and a ``[grid]`` of environment and filter settings; every scenario x cell x seed is one
run, and every run is one task on Dask distributed: a ``LocalCluster`` of ``--workers`` processes (one thread
each: a run is one numba-heavy thread) by default, or any running scheduler (``--scheduler
tcp://HOST:8786``: its workers need this package installed; the config, the scenario and the calibration
travel whole with each task, so they need no files). Each run is the per-seed runner of ``hrc-auv evaluate``
(``tools.analysis.evaluation.run_seed``), so a campaign cell gives the same figures as ``hrc-auv evaluate`` would.

Results are gathered as they complete into ``results.csv`` in ``--out`` (default ``out/campaign/SPEC``):
one row per run and strategy, the evaluate metrics beside the run's parameters and a ``run_id`` (a hash of
the cell's parameters, the calibration file's content and the seed). A row is appended and flushed the
moment its run completes, so an interrupted campaign keeps every finished run, and ``--resume`` submits only
the runs whose id the table does not hold with status ``ok``. A run that raises (or whose worker is lost
more often than the scheduler allows) is recorded as a row with status ``error`` and the message, and the
campaign goes on; ``--resume`` tries those again.

At the end, from the whole table: ``summary.txt`` (an overview row per cell and strategy, then
``hrc-auv evaluate``'s aggregate table per cell), ``summary.json`` and three plots: the figure against the
distance travelled, against the current speed and against the sea state.

Why CSV, not Parquet: the table is appended a row group at a time while the campaign runs (a Parquet file
is written whole, so it would have to be rewritten or split into part files), it is read back by
``--resume``, and it opens in anything; its floats are written ``repr``-exact, so nothing is lost.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from tools.analysis.campaign import (
    RESULTS,
    STATUS_ERROR,
    STATUS_OK,
    CampaignTask,
    ResultsTable,
    format_summary,
    keep_finished,
    load_spec,
    read_results,
    run_tasks,
    summarize,
    write_plots,
)
from tools.analysis.parallel import dask_client
from tools.cli import ToolError
from tools.cli.args import config_from_args
from tools.cli.progress import Bar
from tools.runs.jsonable import jsonable


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("campaign", help="a grid of evaluate runs (scenarios x seeds x cells) on Dask distributed",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", metavar="SPEC.toml", help="the campaign: scenarios, seeds, strategies and [grid]")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                       help="a running Dask scheduler (default: a LocalCluster on this machine)")
    where.add_argument("--workers", type=int, default=2,
                       help="LocalCluster worker processes, one thread each (default 2: one per core here)")
    p.add_argument("--out", default=None, help="output folder (default out/campaign/SPEC)")
    p.add_argument("--resume", action="store_true",
                   help="continue the campaign in --out: skip the runs its results.csv holds, retry the errors")
    p.add_argument("--config", default=None, help="vehicle TOML (default config/hrc_auv.toml)")
    p.add_argument("--profile", action="append", default=[], help="config profile to layer (repeatable)")
    p.add_argument("--no-plot", action="store_true", help="skip the plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    if args.scheduler is None and args.workers < 1:
        raise ToolError(f"--workers {args.workers}: at least 1")
    spec = load_spec(args.spec, cfg)
    out = Path(args.out) if args.out is not None else Path("out") / "campaign" / Path(args.spec).stem
    if out.exists() and not out.is_dir():
        raise ToolError(f"--out {out}: exists and is not a folder")
    table_path = out / RESULTS
    if table_path.exists() and not args.resume:
        raise ToolError(f"--out {out} holds a campaign's {RESULTS}: --resume to continue it, or another --out")
    out.mkdir(parents=True, exist_ok=True)  # (an --out made here and left empty by a refused scheduler is harmless)
    done = keep_finished(table_path) if args.resume and table_path.exists() else set()
    todo = [t for t in spec.tasks if t.run_id not in done]
    held = len(spec.tasks) - len(todo)
    print(f"campaign {spec.name}: {len(spec.cells)} cells x {len(spec.tasks) // max(1, len(spec.cells))} seeds = "
          f"{len(spec.tasks)} runs; {held} already in {table_path}, submitting {len(todo)}", file=sys.stderr)
    t0 = time.perf_counter()
    counts = {"submitted": 0, STATUS_OK: 0, STATUS_ERROR: 0}
    if todo:
        # connected first: a scheduler that cannot be reached leaves no table behind to be --resumed
        with dask_client(args.scheduler, args.workers, warn=_warn) as client, ResultsTable(table_path) as table, \
                Bar(total=len(todo), unit="run", desc=f"campaign x {len(todo)} runs", quiet=args.quiet) as bar:
            errors = [0]

            def step(n: int) -> None:
                bar(n)
                bar.postfix(errors=errors[0])

            def failed(task: CampaignTask, exc: BaseException) -> None:
                errors[0] += 1
                bar.write(f"campaign: run {task.run_id} ({task.cell.label()}, seed {task.job.seed}) failed: "
                          f"{type(exc).__name__}: {exc}")

            counts = run_tasks(client, todo, table, progress=step, on_error=failed)
    elif not table_path.exists():
        ResultsTable(table_path).close()  # an empty grid: the header alone
    wall = time.perf_counter() - t0
    ids = {t.run_id for t in spec.tasks}
    rows = [r for r in read_results(table_path) if r["run_id"] in ids]  # this spec's runs (the table may hold more)
    cells = summarize(rows, spec.strategies)
    (out / "summary.json").write_text(json.dumps(jsonable({
        "name": spec.name, "spec": str(args.spec), "runs": len(spec.tasks), "held": held, **counts,
        "wall_time_s": round(wall, 2), "cells": cells}), indent=2) + "\n")
    text = format_summary(spec.name, cells)
    (out / "summary.txt").write_text(text + "\n")
    plots = [] if args.no_plot else write_plots(out, rows, spec.strategies)
    print(text)
    print(f"\nsubmitted {counts['submitted']} runs ({counts[STATUS_OK]} ok, {counts[STATUS_ERROR]} failed) in "
          f"{wall:.0f} s; {held} already done")
    print(f"output: {out}/ ({', '.join([RESULTS, 'summary.txt', 'summary.json', *plots])})")
    return 0


def _warn(text: str) -> None:
    print(f"campaign: {text}", file=sys.stderr)
