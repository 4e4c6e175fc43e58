"""Campaign throughput on Dask (tasks per minute with 1 and 2 workers) and the
per-task overhead against the run itself, beside the same runs flown serially in this process.

A small grid of short runs (``--scenario``, ``--duration-s``, ``--tasks`` seeds, MA-INS and baseline) goes
through the campaign's task function (``tools.analysis.campaign.run_task``) three ways, in the same process and run:
serially here (the reference), then on a LocalCluster of each ``--workers`` count. Every worker first flies
one short warm-up run (numba loads its cached kernels once per process), and the cluster's start is
reported apart, so the figures are the steady state. The overhead of a task: the worker time it took (the
wall time x workers / tasks) minus the run's own wall time measured inside the task, as a fraction of the
latter. This machine is shared and noisy: compare the ratios of one invocation, not times across runs.
"""

from __future__ import annotations

import pickle
import statistics
import time
from dataclasses import dataclass, replace
from typing import Any

from distributed import as_completed

from app.config import load_config
from sim.scenarios import get_scenario
from tools.analysis.campaign import CampaignTask, Cell, run_task
from tools.analysis.evaluation import SeedJob
from tools.analysis.parallel import dask_client
from tools.analysis.tables import text_table
from tools.bench import BenchError, Say, option


@dataclass
class Options:
    """The bench's parameters (``hrc-auv bench campaign``'s options, by the same names)."""

    scenario: str = option('straight', 'scenario of every run (default %(default)s)')
    duration_s: float = option(30.0, 'simulated time per run, s (default 30)')
    tasks: int = option(12, 'runs per measurement (seeds 1..N; default 12)')
    workers: str = option('1,2', 'LocalCluster sizes to measure, comma-separated (default 1,2)')


def _tasks(scenario: str, duration_s: float, n: int, seed0: int = 1) -> list[Any]:
    cfg = load_config()
    try:
        sc = get_scenario(scenario, cfg).with_overrides(duration_s=duration_s)
    except KeyError as e:
        raise BenchError(f"scenario {scenario!r}: {e.args[0]}") from None
    cell = Cell(scenario=sc.name, duration_s=sc.duration_s, current_speed_mps=sc.current_speed_mps,
                current_dir_deg=sc.current_dir_deg, sea_state=sc.sea_state, calibration="none")
    return [CampaignTask(run_id=f"bench-{s}", cell=cell, job=SeedJob(cfg=cfg, scenario=sc, seed=s,
                                                                      nav=("mains", "baseline")))
            for s in range(seed0, seed0 + n)]


def _on_cluster(tasks: list[Any], workers: int) -> dict[str, float]:
    t0 = time.perf_counter()
    with dask_client(None, workers) as client:
        client.wait_for_workers(workers)
        start_s = time.perf_counter() - t0
        warm = replace(tasks[0], run_id="bench-warm", job=replace(tasks[0].job, scenario=tasks[0].job.scenario
                                                                   .with_overrides(duration_s=5.0)))
        client.gather([client.submit(run_task, warm, workers=[addr], pure=False, allow_other_workers=False)
                       for addr in client.scheduler_info()["workers"]])
        t1 = time.perf_counter()
        futures = [client.submit(run_task, t, pure=False) for t in tasks]
        runs = [f.result()["run_wall_s"] for f in as_completed(futures)]
        wall = time.perf_counter() - t1
    return {"start_s": start_s, "wall_s": wall, "run_s": statistics.mean(runs)}


def run(opts: Options, say: Say, note: Say) -> int:
    if opts.tasks < 1:
        raise BenchError(f"tasks {opts.tasks}: at least 1")
    if not 0.0 < opts.duration_s <= 3600.0:
        raise BenchError(f"duration_s {opts.duration_s}: allowed (0, 3600] s")
    try:
        sizes = [int(w) for w in opts.workers.split(",")]
    except ValueError:
        raise BenchError(f"workers {opts.workers!r}: worker counts such as 1,2") from None
    if not sizes or min(sizes) < 1:
        raise BenchError(f"workers {opts.workers!r}: each at least 1")
    tasks = _tasks(opts.scenario, opts.duration_s, opts.tasks)
    note(f"{opts.tasks} runs of {tasks[0].cell.scenario} {opts.duration_s:g} s (mains, baseline); a task "
         f"travels as {len(pickle.dumps(tasks[0])) / 1024:.0f} KiB (config and scenario whole)")

    run_task(replace(tasks[0], job=replace(tasks[0].job, scenario=tasks[0].job.scenario.with_overrides(
        duration_s=5.0))))  # warm-up here too: numba's cached kernels load once per process
    t0 = time.perf_counter()
    serial_runs = [run_task(t)["run_wall_s"] for t in tasks]
    serial = {"wall_s": time.perf_counter() - t0, "run_s": statistics.mean(serial_runs), "start_s": 0.0}
    rows = [("serial, this process", 1, serial)]
    for w in sizes:
        note(f"LocalCluster of {w} worker(s)...")
        rows.append((f"LocalCluster, {w} worker(s)", w, _on_cluster(tasks, w)))

    table = [["executor", "workers", "start s", "wall s", "tasks/min", "run s (in task)", "overhead/task",
              "speed-up vs serial"]]
    for name, w, m in rows:
        per_task = m["wall_s"] * w / len(tasks)  # the worker time one task took
        table.append([name, str(w), f"{m['start_s']:.1f}", f"{m['wall_s']:.1f}",
                      f"{60.0 * len(tasks) / m['wall_s']:.1f}", f"{m['run_s']:.2f}",
                      f"{(per_task - m['run_s']) / m['run_s']:+.1%}", f"{serial['wall_s'] / m['wall_s']:.2f}x"])
    say(text_table(table))
    say("overhead/task: (wall x workers / tasks - the run's own wall time inside the task) / that run time; "
          "'start s' (the cluster up, not in the figures) is paid once per campaign")
    return 0
