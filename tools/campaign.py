"""``hrc-auv campaign SPEC.toml``: a Monte Carlo grid of ``hrc-auv evaluate`` runs on Dask distributed.

The spec (TOML; ``config/campaigns/example.toml``) names the scenarios, the seeds, the strategies flown, an
optional duration, and a ``[grid]`` of environment and filter settings; every scenario x cell x seed is one
run, and every run is one task on Dask distributed: a ``LocalCluster`` of ``--workers`` processes (one thread
each: a run is one numba-heavy thread) by default, or any running scheduler (``--scheduler
tcp://HOST:8786``: its workers need this package installed; the config, the scenario and the calibration
travel whole with each task, so they need no files). Each run is the per-seed runner of ``hrc-auv evaluate``
(``tools.evaluate.run_seed``), so a campaign cell gives the same figures as ``hrc-auv evaluate`` would.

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
import contextlib
import csv
import hashlib
import itertools
import json
import math
import os
import socket
import sys
import time
import tomllib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from app.config import Config, ConfigError, load_config
from tools.cli import ToolError

if TYPE_CHECKING:
    from distributed import Client, Future

    from app.nav.calibration_data import FilterNoise
    from tools.evaluate import SeedJob, SeedResult

RESULTS = "results.csv"
STATUS_OK, STATUS_ERROR = "ok", "error"
SPEC_KEYS = ("name", "scenarios", "seeds", "strategies", "steer_on", "duration_s", "gap_min_s", "grid")
GRID_KEYS = ("current_speed_mps", "current_dir_deg", "sea_state", "calibration")
SEA_STATES = (0, 4)  # Douglas, environment.waves.sea_state
MAX_RUNS = 100_000
# the run's parameters, then the evaluate metrics (tools.evaluate.CSV_COLUMNS without seed and strategy)
PARAM_COLUMNS = ("run_id", "status", "error", "scenario", "seed", "duration_s", "current_speed_mps",
                 "current_dir_deg", "sea_state", "calibration", "strategy")
EXTRA_COLUMNS = ("ks_reject_ff", "distance_m", "worst_closest_m", "run_wall_s", "host")
STR_COLUMNS = frozenset({"run_id", "status", "error", "scenario", "calibration", "strategy", "final_state",
                         "figure", "host"})
INT_COLUMNS = frozenset({"seed", "sea_state", "items_reached", "items_total"})


def _columns() -> tuple[str, ...]:
    from tools.evaluate import CSV_COLUMNS

    return PARAM_COLUMNS + tuple(c for c in CSV_COLUMNS if c not in ("seed", "strategy")) + EXTRA_COLUMNS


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


# --------------------------------------------------------------------------------------------------
# The spec
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Calibration:
    """A noise calibration file of the grid (``hrc-auv calibrate``), loaded once on the client."""

    label: str  # the path as the spec names it
    digest: str  # sha256 of the file: an edited calibration is a new run, not a resumed one
    noise: FilterNoise


@dataclass(frozen=True)
class Cell:
    """One point of the grid with the scenario's own values filled in (what the table records)."""

    scenario: str
    duration_s: float
    current_speed_mps: float
    current_dir_deg: float
    sea_state: int
    calibration: str  # "none" or the file as the spec names it

    def label(self) -> str:
        return (f"{self.scenario} {self.duration_s:g} s, current {self.current_speed_mps:g} m/s to "
                f"{self.current_dir_deg:g} deg, sea state {self.sea_state}, calibration {self.calibration}")


@dataclass(frozen=True)
class CampaignTask:
    """One run, as it travels to a worker (picklable: the config, scenario and calibration go whole)."""

    run_id: str
    cell: Cell
    job: SeedJob
    noise: FilterNoise | None = None


@dataclass(frozen=True)
class Spec:
    name: str
    tasks: tuple[CampaignTask, ...]
    cells: tuple[Cell, ...]
    strategies: tuple[str, ...]


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _list(raw: dict[str, Any], key: str, where: str) -> list[Any]:
    v = raw[key]
    vals = v if isinstance(v, list) else [v]
    if not vals:
        raise ToolError(f"{where}{key} = []: give at least one value")
    return vals


def _numbers(raw: dict[str, Any], key: str, lo: float, hi: float, unit: str, why: str) -> list[float]:
    vals = _list(raw, key, "grid.")
    for i, v in enumerate(vals):
        if not _is_num(v) or not (lo <= v <= hi):
            raise ToolError(f"grid.{key}[{i}] = {v!r}: allowed [{lo:g}, {hi:g}] {unit} ({why})")
    if len(set(vals)) != len(vals):
        raise ToolError(f"grid.{key} = {vals}: a value is named twice")
    return [float(v) for v in vals]


def _seeds(v: Any) -> list[int]:
    """The spec's ``seeds``: a seed list as the command line writes it (``"1-20"``), or a TOML list of
    integers, read by the same parser (so a list refuses what the string form refuses)."""
    from tools.cli.args import SeedListError, parse_seed_list

    if isinstance(v, int) and not isinstance(v, bool):
        v = [v]
    if isinstance(v, list) and v and all(isinstance(s, int) and not isinstance(s, bool) for s in v):
        v = ",".join(map(str, v))
    if not isinstance(v, str):
        raise ToolError(f"seeds = {v!r}: a list of seeds or a string of ranges such as \"1-20\" or \"1-5,9\"")
    try:
        return parse_seed_list(v)
    except SeedListError as e:
        raise ToolError(f"seeds {e}") from None


def _calibration(v: Any, i: int, base: Path) -> Calibration | None:
    from app.nav.calibration_data import load_filter_noise
    from app.nav.calibration_io import CalibrationError

    if not isinstance(v, str) or not v.strip():
        raise ToolError(f"grid.calibration[{i}] = {v!r}: a calibration file (hrc-auv calibrate) or \"none\"")
    if v.strip().lower() == "none":
        return None
    path = Path(v) if Path(v).is_absolute() else base / v
    if not path.is_file():
        raise ToolError(f"grid.calibration[{i}] = {v!r}: no such file ({path})")
    try:
        noise = load_filter_noise(path)
    except (CalibrationError, OSError, ValueError) as e:
        raise ToolError(f"grid.calibration[{i}] = {v!r}: {e}") from None
    return Calibration(label=v, digest=hashlib.sha256(path.read_bytes()).hexdigest(), noise=noise)


def run_id(cell: Cell, seed: int, strategies: Sequence[str], steer_on: str, gap_min_s: float,
           calibration_digest: str | None) -> str:
    """A stable id of one run: the same parameters and seed give the same id on any machine and day."""
    key = asdict(cell) | {"calibration": calibration_digest, "seed": seed, "strategies": list(strategies),
                          "steer_on": steer_on, "gap_min_s": gap_min_s}
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def load_spec(path: str | Path, cfg: Config) -> Spec:
    """Read and check a campaign spec; every refused key or value is a ``ToolError`` naming it."""
    from sim.scenarios import get_scenario
    from tools.evaluate import GAP_MIN_S, SeedJob
    from tools.simulate import MAX_DURATION_S, nav_names

    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except OSError as e:
        raise ToolError(f"{path}: {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ToolError(f"{path}: not TOML: {e}") from None
    unknown = sorted(set(raw) - set(SPEC_KEYS))
    if unknown:
        raise ToolError(f"{path}: unknown key {unknown[0]!r}; known: {', '.join(SPEC_KEYS)}")
    for key in ("scenarios", "seeds"):
        if key not in raw:
            raise ToolError(f"{path}: {key!r} is missing (scenarios = [\"S2\"], seeds = \"1-20\")")
    grid = raw.get("grid", {})
    if not isinstance(grid, dict):
        raise ToolError(f"{path}: grid must be a table ([grid]), not {grid!r}")
    unknown = sorted(set(grid) - set(GRID_KEYS))
    if unknown:
        raise ToolError(f"{path}: unknown key grid.{unknown[0]}; known: {', '.join(GRID_KEYS)}")
    where = f"{path}: "
    try:
        name = raw.get("name", path.stem)
        if not isinstance(name, str) or not name:
            raise ToolError(f"name = {name!r}: a non-empty string")
        seeds = _seeds(raw["seeds"])
        strategies = raw.get("strategies", ["mains", "baseline"])
        if not isinstance(strategies, list) or not all(isinstance(s, str) for s in strategies):
            raise ToolError(f"strategies = {strategies!r}: a list of strategy names")
        names = tuple(nav_names(argparse.Namespace(nav=",".join(strategies), nav_vc0_mps=None, nav_beta_c_deg=None)))
        if not names:
            raise ToolError("strategies = []: name at least one strategy")
        steer_on = raw.get("steer_on", "truth")
        if steer_on != "truth" and steer_on not in names:
            raise ToolError(f"steer_on = {steer_on!r}: 'truth' or one of strategies {list(names)}")
        duration = raw.get("duration_s")
        if duration is not None and (not _is_num(duration) or not 0.0 < duration <= MAX_DURATION_S):
            raise ToolError(f"duration_s = {duration!r}: allowed (0, {MAX_DURATION_S:g}] s")
        gap_min_s = raw.get("gap_min_s", GAP_MIN_S)
        if not _is_num(gap_min_s) or not gap_min_s > 0.0:
            raise ToolError(f"gap_min_s = {gap_min_s!r}: more than 0 s")
        scenarios = []
        for i, s in enumerate(_list(raw, "scenarios", "")):
            try:
                sc = get_scenario(s, cfg) if isinstance(s, str) else None
            except KeyError as e:
                raise ToolError(f"scenarios[{i}] = {s!r}: {e.args[0]}") from None
            if sc is None:
                raise ToolError(f"scenarios[{i}] = {s!r}: a scenario name")
            if steer_on != "truth" and sc.schedule is not None:
                raise ToolError(f"steer_on = {steer_on!r}: scenario {sc.name} is open loop, nothing steers")
            scenarios.append(sc.with_overrides(duration_s=float(duration) if duration is not None else None))
        vmax = cfg.environment.current.max_speed_mps
        speeds: list[float | None] = [None]
        dirs: list[float | None] = [None]
        seas: list[int | None] = [None]
        if "current_speed_mps" in grid:
            speeds = [*_numbers(grid, "current_speed_mps", 0.0, vmax, "m/s",
                                "environment.current.max_speed_mps, the vehicle's design limit")]
        if "current_dir_deg" in grid:
            dirs = [*_numbers(grid, "current_dir_deg", -360.0, 360.0, "deg", "the direction it flows to")]
        if "sea_state" in grid:
            vals = _list(grid, "sea_state", "grid.")
            for i, v in enumerate(vals):
                if not isinstance(v, int) or isinstance(v, bool) or not SEA_STATES[0] <= v <= SEA_STATES[1]:
                    raise ToolError(f"grid.sea_state[{i}] = {v!r}: allowed {SEA_STATES[0]}-{SEA_STATES[1]} "
                                    "(Douglas, environment.waves.sea_state)")
            seas = [*vals]
        cals = [_calibration(v, i, path.parent) for i, v in enumerate(_list(grid, "calibration", "grid."))] \
            if "calibration" in grid else [None]
        if len({c.label if c else "none" for c in cals}) != len(cals):
            raise ToolError(f"grid.calibration = {grid['calibration']}: a file is named twice")
        if cals != [None] and "mains" not in names:
            raise ToolError("grid.calibration: a calibration is for the MA-INS; add \"mains\" to strategies")
        n_runs = len(scenarios) * len(speeds) * len(dirs) * len(seas) * len(cals) * len(seeds)
        if n_runs > MAX_RUNS:
            raise ToolError(f"the grid is {n_runs} runs: more than {MAX_RUNS}; split the campaign")
    except ToolError as e:
        raise ToolError(where + str(e)) from None

    tasks: list[CampaignTask] = []
    cells: list[Cell] = []
    for sc0, v, d, ss, cal in itertools.product(scenarios, speeds, dirs, seas, cals):
        sc = sc0.with_overrides(current_speed_mps=v, current_dir_deg=d)
        if ss is not None:
            sc = replace(sc, sea_state=ss)
        cell = Cell(scenario=sc.name, duration_s=sc.duration_s, current_speed_mps=sc.current_speed_mps,
                    current_dir_deg=sc.current_dir_deg, sea_state=sc.sea_state,
                    calibration=cal.label if cal else "none")
        if cell in cells:  # e.g. "S2" and "a-to-e": the same scenario named twice
            raise ToolError(f"{where}the grid holds {cell.label()} twice (a scenario named twice?)")
        cells.append(cell)
        for seed in seeds:
            job = SeedJob(cfg=cfg, scenario=sc, seed=seed, nav=names, steer_on=steer_on, gap_min_s=float(gap_min_s))
            tasks.append(CampaignTask(run_id=run_id(cell, seed, names, steer_on, float(gap_min_s),
                                                    cal.digest if cal else None),
                                      cell=cell, job=job, noise=cal.noise if cal else None))
    return Spec(name=name, tasks=tuple(tasks), cells=tuple(cells), strategies=names)


# --------------------------------------------------------------------------------------------------
# One run (the worker's side)
# --------------------------------------------------------------------------------------------------


def run_task(task: CampaignTask) -> dict[str, Any]:
    """Fly one run (module level, so it pickles by reference): its per-seed summary, who ran it, how long the
    run itself took (the bench subtracts it from the task's wall time). Exceptions go back to the client."""
    from dataclasses import replace as dc_replace

    from tools.evaluate import run_seed

    t0 = time.perf_counter()
    res = run_seed(task.job if task.noise is None else dc_replace(task.job, nav_noise=task.noise))
    return {"run_id": task.run_id, "summary": res.summary, "run_wall_s": time.perf_counter() - t0,
            "host": f"{socket.gethostname()}:{os.getpid()}"}


# --------------------------------------------------------------------------------------------------
# The table
# --------------------------------------------------------------------------------------------------


def _cell_values(task: CampaignTask) -> dict[str, Any]:
    return {"run_id": task.run_id, "seed": task.job.seed, **asdict(task.cell)}


def result_rows(task: CampaignTask, result: dict[str, Any]) -> list[dict[str, Any]]:
    """A finished run as table rows: one per strategy (and evaluate's truth KS reference row)."""
    from tools.evaluate import CSV_COLUMNS, csv_rows

    s = result["summary"]
    worst = (s["mission"] or {}).get("worst_closest_m")
    rows = []
    for cells in csv_rows({"per_seed": [s]}):
        # evaluate's cells are text (repr-exact): typed here as the table reads them back
        ev = {c: _parse(c, t) for c, t in zip(CSV_COLUMNS, cells, strict=True)}
        strat = ev.pop("strategy")
        ev.pop("seed")
        ks = (s["strategies"].get(strat) or {}).get("ks") if strat != "truth" else s.get("ks_truth")
        rows.append(_cell_values(task) | {"status": STATUS_OK, "error": None, "strategy": strat} | ev | {
            "ks_reject_ff": ks.get("reject_ff") if ks else None, "distance_m": s["distance_m"],
            "worst_closest_m": worst, "run_wall_s": result["run_wall_s"], "host": result["host"]})
    return rows


def error_row(task: CampaignTask, exc: BaseException) -> dict[str, Any]:
    msg = f"{type(exc).__name__}: {exc}".replace("\n", " | ")
    return _cell_values(task) | {"status": STATUS_ERROR, "error": msg}


def _cell_text(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return repr(v) if isinstance(v, float) else str(v)


class ResultsTable:
    """``results.csv``, appended and flushed a run at a time (what ``--resume`` reads back)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.columns = _columns()
        new = not path.exists() or path.stat().st_size == 0
        # open for the whole campaign (closed by close() / the with block), not per row
        self._f = open(path, "a", newline="")  # noqa: SIM115
        self._w = csv.writer(self._f, lineterminator="\n")
        if new:
            self._w.writerow(self.columns)
            self._f.flush()

    def append(self, rows: Sequence[dict[str, Any]]) -> None:
        self._w.writerows([_cell_text(r.get(c)) for c in self.columns] for r in rows)
        self._f.flush()  # a run's rows are on disk once it is reported done

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> ResultsTable:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _parse(col: str, text: str) -> Any:
    if text == "":
        return None
    if col in STR_COLUMNS:
        return text
    if text in ("True", "False"):
        return text == "True"
    if col in INT_COLUMNS:
        return int(text)
    return float(text)


def read_results(path: Path) -> list[dict[str, Any]]:
    """The table's rows with their types back (floats exact: they were written with repr)."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        head = next(reader, None)
        if head is None:
            return []
        if "run_id" not in head or "status" not in head:
            raise ToolError(f"{path}: not a campaign table (no run_id and status columns)")
        rows = []
        for line in reader:
            if len(line) != len(head):  # a row cut short by a crash mid-write: that run is not done
                continue
            rows.append({c: _parse(c, t) for c, t in zip(head, line, strict=True)})
        return rows


def keep_finished(path: Path) -> set[str]:
    """Rewrite the table with only its finished runs (errors and cut rows dropped, to be run again); their ids."""
    rows = read_results(path)
    done = {r["run_id"] for r in rows if r["status"] == STATUS_OK}
    columns = _columns()
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(columns)
        w.writerows([_cell_text(r.get(c)) for c in columns] for r in rows if r["run_id"] in done)
    tmp.replace(path)
    return done


# --------------------------------------------------------------------------------------------------
# The engine
# --------------------------------------------------------------------------------------------------


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int) -> Iterator[Client]:
    """A Dask client on ``scheduler``, or on a LocalCluster of ``workers`` processes on 127.0.0.1 (no
    dashboard: nothing listens beyond this machine), closed on the way out whatever happens."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError, ValueError) as e:
            raise ToolError(f"--scheduler {scheduler}: cannot connect: {e}") from None
        with client:
            if not client.scheduler_info().get("workers"):
                print(f"campaign: scheduler {scheduler} has no workers yet; the tasks wait for one", file=sys.stderr)
            yield client
        return
    if workers < 1:
        raise ToolError(f"--workers {workers}: at least 1")
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster) as client:
        yield client


def run_tasks(client: Client, tasks: Sequence[CampaignTask], table: ResultsTable, *, progress: bool = True,
              on_done: Callable[[Future, CampaignTask], None] | None = None) -> dict[str, int]:
    """Submit every task, append each run's rows as it completes; a failed run is an error row. Counts."""
    from distributed import as_completed
    from tqdm import tqdm

    counts = {"submitted": len(tasks), STATUS_OK: 0, STATUS_ERROR: 0}
    if not tasks:
        return counts
    # pure=False: a run is not cached by key across submissions; the key names the run in the scheduler's logs
    futures = {client.submit(run_task, t, key=f"campaign-run-{t.run_id}", pure=False): t for t in tasks}
    with tqdm(total=len(tasks), unit="run", file=sys.stderr, disable=None if progress else True,
              desc=f"campaign x {len(tasks)} runs") as bar:
        for fut in as_completed(futures):
            task = futures.pop(fut)
            if fut.status == "finished":
                table.append(result_rows(task, fut.result()))
                counts[STATUS_OK] += 1
            else:  # raised in the worker, KilledWorker (its worker lost too often), or cancelled
                try:
                    exc: BaseException = fut.exception()
                except BaseException as e:  # a cancelled future has no exception: its cancellation is the error
                    exc = e
                table.append([error_row(task, exc)])
                counts[STATUS_ERROR] += 1
                bar.write(f"campaign: run {task.run_id} ({task.cell.label()}, seed {task.job.seed}) failed: "
                          f"{type(exc).__name__}: {exc}", file=sys.stderr)
            fut.release()
            bar.update(1)
            bar.set_postfix(errors=counts[STATUS_ERROR])
            if on_done is not None:
                on_done(fut, task)
    return counts


# --------------------------------------------------------------------------------------------------
# The summary
# --------------------------------------------------------------------------------------------------


def per_seed_records(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The table's rows of one cell back into ``tools.evaluate.aggregate``'s per-seed records."""

    def ks(r: dict[str, Any]) -> dict[str, Any] | None:
        if r.get("ks_p_matlab") is None:
            return None
        return {"D": r["ks_D"], "p_ff": r["ks_p_ff"], "p_matlab": r["ks_p_matlab"], "reject": r["ks_reject"],
                "reject_ff": r["ks_reject_ff"]}

    by_run: dict[str, dict[str, Any]] = {}
    for r in rows:
        if r["status"] != STATUS_OK:
            continue
        s = by_run.setdefault(r["run_id"], {"seed": r["seed"], "strategies": {}, "ks_truth": None, "mission": None,
                                            "mains_beats_baseline": None, "ins_over_mains": None})
        if r["strategy"] == "truth":
            s["ks_truth"] = ks(r)
            continue
        s["strategies"][r["strategy"]] = {c: r[c] for c in ("figure_m", "figure_pct_distance", "figure_distance_m",
                                                            "final_error_m", "rms_error_m", "max_error_m")} | {
            "ks": ks(r)}
        if r["strategy"] == "mains":
            s["mains_beats_baseline"], s["ins_over_mains"] = r["mains_beats_baseline"], r["ins_over_mains"]
        if r["final_state"] is not None:
            s["mission"] = {"final_state": r["final_state"], "completed": r["completed"],
                            "items_reached": r["items_reached"], "items_total": r["items_total"],
                            "worst_closest_m": r["worst_closest_m"]}
    return sorted(by_run.values(), key=lambda s: s["seed"])


CELL_FIELDS = ("scenario", "duration_s", "current_speed_mps", "current_dir_deg", "sea_state", "calibration")


def summarize(rows: Sequence[dict[str, Any]], strategies: Sequence[str]) -> list[dict[str, Any]]:
    """Per cell of the table: its parameters, run and error counts, ``tools.evaluate.aggregate``."""
    from tools.evaluate import aggregate

    cells: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        cells.setdefault(tuple(r[c] for c in CELL_FIELDS), []).append(r)
    out = []
    for key, rs in cells.items():
        per_seed = per_seed_records(rs)
        names = [n for n in strategies if any(n in s["strategies"] for s in per_seed)]
        errors = sorted({r["run_id"]: r["error"] for r in rs if r["status"] == STATUS_ERROR}.items())
        out.append({"cell": dict(zip(CELL_FIELDS, key, strict=True)), "runs": len(per_seed),
                    "errors": [{"run_id": i, "seed": next(r["seed"] for r in rs if r["run_id"] == i), "error": e}
                               for i, e in errors],
                    "figures": sorted({r["figure"] for r in rs if r.get("figure")}),
                    "aggregate": aggregate(per_seed, names)})
    return out


def overview_rows(cells: Sequence[dict[str, Any]]) -> list[list[str]]:
    from tools.evaluate import _fmt

    rows = [["scenario", "current m/s", "to deg", "sea", "calibration", "strategy", "runs", "errors", "median m",
             "worst m", "median %", "worst %", "MA<BL"]]
    for c in cells:
        p, agg = c["cell"], c["aggregate"]
        b = agg["mains_beats_baseline"]
        for n, a in agg["strategies"].items():
            rows.append([p["scenario"], f"{p['current_speed_mps']:g}", f"{p['current_dir_deg']:g}",
                         str(p["sea_state"]), p["calibration"], n, str(a["seeds"]), str(len(c["errors"])),
                         _fmt(a["figure_median_m"], "{:.1f}"), _fmt(a["figure_worst_m"], "{:.1f}"),
                         _fmt(a["figure_pct_median"], "{:.3f}"), _fmt(a["figure_pct_worst"], "{:.3f}"),
                         f"{b['wins']}/{b['seeds']}" if n == "mains" and b else "-"])
        if not agg["strategies"] or not c["runs"]:
            rows.append([p["scenario"], f"{p['current_speed_mps']:g}", f"{p['current_dir_deg']:g}",
                         str(p["sea_state"]), p["calibration"], "-", "0", str(len(c["errors"])), *["-"] * 5])
    return rows


def format_summary(name: str, cells: Sequence[dict[str, Any]]) -> str:
    from tools.evaluate import aggregate_rows, text_table

    figures = sorted({f for c in cells for f in c["figures"]})
    lines = [f"campaign {name}: {len(cells)} cells, {sum(c['runs'] for c in cells)} runs done, "
             f"{sum(len(c['errors']) for c in cells)} failed",
             f"figure: {' / '.join(figures) or '-'} (m, and per cent of the distance travelled up to it)", "",
             text_table(overview_rows(cells))]
    for c in cells:
        p = c["cell"]
        lines += ["", Cell(**p).label() + f": {c['runs']} runs"]
        if c["aggregate"]["strategies"]:
            lines.append(text_table(aggregate_rows({"aggregate": c["aggregate"]})))
        for e in c["errors"]:
            lines.append(f"  seed {e['seed']} failed (run {e['run_id']}): {e['error']}")
    return "\n".join(lines)


def write_plots(out: Path, rows: Sequence[dict[str, Any]], strategies: Sequence[str]) -> list[str]:
    """The figure against the distance travelled, the current speed and the sea state, per strategy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if r["status"] == STATUS_OK and r["strategy"] in strategies and r["figure_m"] is not None]
    colors = {n: f"C{i}" for i, n in enumerate(strategies)}
    written = []
    fig, ax = plt.subplots(figsize=(7, 5))
    for n in strategies:
        pts = [(r["figure_distance_m"], r["figure_m"]) for r in ok if r["strategy"] == n]
        if pts:
            ax.plot(*zip(*pts, strict=True), "o", ms=4, alpha=0.7, color=colors[n], label=n)
    ax.set_xlabel("distance travelled up to the figure [m]")
    ax.set_ylabel("horizontal error [m]")
    ax.set_yscale("log")
    ax.set_title("error against distance, every run")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "error_vs_distance.png", dpi=100)
    plt.close(fig)
    written.append("error_vs_distance.png")
    for col, xlabel, fname in (("current_speed_mps", "current speed [m/s]", "error_vs_current.png"),
                               ("sea_state", "sea state (Douglas)", "error_vs_sea_state.png")):
        fig, ax = plt.subplots(figsize=(7, 5))
        xs = sorted({r[col] for r in ok})
        span = (max(xs) - min(xs)) if len(xs) > 1 else 1.0
        for j, n in enumerate(strategies):
            mine = [r for r in ok if r["strategy"] == n]
            if not mine:
                continue
            off = 0.02 * span * (j - (len(strategies) - 1) / 2)  # strategies side by side at each x
            ax.plot([r[col] + off for r in mine], [r["figure_pct_distance"] for r in mine], "o", ms=4, alpha=0.4,
                    color=colors[n])
            med = [(x, float(np.median([r["figure_pct_distance"] for r in mine if r[col] == x]))) for x in xs
                   if any(r[col] == x for r in mine)]
            ax.plot([x + off for x, _ in med], [m for _, m in med], "-s", color=colors[n], label=f"{n} (median)")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("error [% of distance travelled]")
        ax.set_yscale("log")
        ax.set_title(f"error against {xlabel.split(' [')[0].split(' (')[0]}, every run and the median")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / fname, dpi=100)
        plt.close(fig)
        written.append(fname)
    return written


# --------------------------------------------------------------------------------------------------
# The command
# --------------------------------------------------------------------------------------------------


def run(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config, profiles=args.profile)
    except ConfigError as e:
        raise ToolError(str(e)) from None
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
        with dask_client(args.scheduler, args.workers) as client, ResultsTable(table_path) as table:
            counts = run_tasks(client, todo, table, progress=not args.quiet)
    elif not table_path.exists():
        ResultsTable(table_path).close()  # an empty grid: the header alone
    wall = time.perf_counter() - t0
    ids = {t.run_id for t in spec.tasks}
    rows = [r for r in read_results(table_path) if r["run_id"] in ids]  # this spec's runs (the table may hold more)
    cells = summarize(rows, spec.strategies)
    from tools.jsonable import jsonable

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


def run_seeds_on_dask(jobs: Sequence[SeedJob], scheduler: str, workers: int,
                      bar_kw: dict[str, Any]) -> list[SeedResult]:
    """``hrc-auv evaluate --scheduler``: ``tools.evaluate.run_seed`` of every job on Dask (a running scheduler,
    or ``local``: a LocalCluster of ``workers``), results in job order; the first failure ends it, as with
    evaluate's process pool (an evaluation is all or nothing)."""
    from distributed import as_completed
    from tqdm import tqdm

    from tools.evaluate import run_seed

    results: dict[int, SeedResult] = {}
    with dask_client(None if scheduler == "local" else scheduler, workers) as client, tqdm(**bar_kw) as bar:
        futures = {client.submit(run_seed, job, pure=False): i for i, job in enumerate(jobs)}
        for fut in as_completed(futures):
            i = futures[fut]
            if fut.status != "finished":
                exc = fut.exception()
                client.cancel(list(futures))
                exc.add_note(f"evaluate: seed {jobs[i].seed} of {jobs[i].scenario.name}")
                raise exc
            results[i] = fut.result()
            bar.update(1)
    return [results[i] for i in range(len(jobs))]
