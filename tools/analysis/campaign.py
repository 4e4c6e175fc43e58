"""A Monte Carlo grid of evaluations (``hrc-auv campaign``): the spec read and checked (``load_spec``), one
task per scenario x cell x seed run on Dask distributed (``run_task``: the evaluation's per-seed runner, so a
cell gives the figures ``hrc-auv evaluate`` would), the results appended to ``results.csv`` a run at a time
(``ResultsTable``; ``keep_finished`` for a resume), and the summary per cell (``summarize``, ``format_summary``,
``write_plots``).

Why CSV, not Parquet: the table is appended a row group at a time while the campaign runs (a Parquet file
is written whole, so it would have to be rewritten or split into part files), it is read back to resume,
and it opens in anything; its floats are written ``repr``-exact, so nothing is lost.
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import os
import socket
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from app.config import Config
from app.nav.calibration_data import FilterNoise, load_filter_noise
from app.nav.calibration_io import CalibrationError
from sim.scenarios import get_scenario
from tools.analysis.evaluation import (
    CSV_COLUMNS,
    GAP_MIN_S,
    HEADING_CAL_MODES,
    SeedJob,
    aggregate,
    aggregate_rows,
    csv_rows,
    goals,
    offset_summary,
    run_seed,
)
from tools.analysis.parallel import Progress
from tools.analysis.seeds import SeedListError, parse_seed_list
from tools.analysis.tables import fmt, text_table
from tools.errors import InputError
from tools.runs.simulate import MAX_DURATION_S, StrategyError, strategy_names

if TYPE_CHECKING:
    from distributed import Client, Future


class CampaignError(InputError):
    """A campaign spec or results table refused; the message names the file, the key and the value."""


RESULTS = "results.csv"
STATUS_OK, STATUS_ERROR = "ok", "error"
SPEC_KEYS = ("name", "scenarios", "seeds", "strategies", "steer_on", "duration_s", "gap_min_s", "circle_s",
             "heading_cal", "transit_s", "grid")
GRID_KEYS = ("current_speed_mps", "current_dir_deg", "sea_state", "calibration")
SEA_STATES = (0, 4)  # Douglas, environment.waves.sea_state
MAX_RUNS = 100_000
# the run's parameters, then the evaluate metrics (tools.analysis.evaluation.CSV_COLUMNS without seed and strategy)
PARAM_COLUMNS = ("run_id", "status", "error", "scenario", "seed", "duration_s", "current_speed_mps",
                 "current_dir_deg", "sea_state", "calibration", "circle_s", "heading_cal", "transit_s", "strategy")
# the NEES series (the goal on its band needs every seed's) and the heading calibration's record (A learnt at the
# transit's end against the simulator's), each as JSON text
EXTRA_COLUMNS = ("ks_reject_ff", "distance_m", "worst_closest_m", "run_wall_s", "host", "nees_series",
                 "heading_cal_record")
JSON_COLUMNS = frozenset({"nees_series", "heading_cal_record"})
STR_COLUMNS = frozenset({"run_id", "status", "error", "scenario", "calibration", "heading_cal", "strategy",
                         "final_state", "figure", "host"})
INT_COLUMNS = frozenset({"seed", "sea_state", "items_reached", "items_total"})


def _columns() -> tuple[str, ...]:
    return PARAM_COLUMNS + tuple(c for c in CSV_COLUMNS if c not in ("seed", "strategy")) + EXTRA_COLUMNS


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
    # the manoeuvres before the mission (evaluate's --circle-s, --heading-cal, --transit-s)
    circle_s: float | None = None
    heading_cal: str = "paper"
    transit_s: float = 0.0

    def label(self) -> str:
        text = (f"{self.scenario} {self.duration_s:g} s, current {self.current_speed_mps:g} m/s to "
                f"{self.current_dir_deg:g} deg, sea state {self.sea_state}, calibration {self.calibration}")
        if self.circle_s is not None:
            text += f", circle {self.circle_s:g} s"
        if self.heading_cal != "paper":
            text += f", heading curve {self.heading_cal}"
        if self.transit_s:
            text += f", transit {self.transit_s:g} s"
        return text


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
        raise CampaignError(f"{where}{key} = []: give at least one value")
    return vals


def _numbers(raw: dict[str, Any], key: str, lo: float, hi: float, unit: str, why: str) -> list[float]:
    vals = _list(raw, key, "grid.")
    for i, v in enumerate(vals):
        if not _is_num(v) or not (lo <= v <= hi):
            raise CampaignError(f"grid.{key}[{i}] = {v!r}: allowed [{lo:g}, {hi:g}] {unit} ({why})")
    if len(set(vals)) != len(vals):
        raise CampaignError(f"grid.{key} = {vals}: a value is named twice")
    return [float(v) for v in vals]


def _seeds(v: Any) -> list[int]:
    """The spec's ``seeds``: a seed list as the command line writes it (``"1-20"``), or a TOML list of
    integers, read by the same parser (so a list refuses what the string form refuses)."""
    if isinstance(v, int) and not isinstance(v, bool):
        v = [v]
    if isinstance(v, list) and v and all(isinstance(s, int) and not isinstance(s, bool) for s in v):
        v = ",".join(map(str, v))
    if not isinstance(v, str):
        raise CampaignError(f"seeds = {v!r}: a list of seeds or a string of ranges such as \"1-20\" or \"1-5,9\"")
    try:
        return parse_seed_list(v)
    except SeedListError as e:
        raise CampaignError(f"seeds {e}") from None


def _calibration(v: Any, i: int, base: Path) -> Calibration | None:
    if not isinstance(v, str) or not v.strip():
        raise CampaignError(f"grid.calibration[{i}] = {v!r}: a calibration file (hrc-auv calibrate) or \"none\"")
    if v.strip().lower() == "none":
        return None
    path = Path(v) if Path(v).is_absolute() else base / v
    if not path.is_file():
        raise CampaignError(f"grid.calibration[{i}] = {v!r}: no such file ({path})")
    try:
        noise = load_filter_noise(path)
    except (CalibrationError, OSError, ValueError) as e:
        raise CampaignError(f"grid.calibration[{i}] = {v!r}: {e}") from None
    return Calibration(label=v, digest=hashlib.sha256(path.read_bytes()).hexdigest(), noise=noise)


def run_id(cell: Cell, seed: int, strategies: Sequence[str], steer_on: str, gap_min_s: float,
           calibration_digest: str | None) -> str:
    """A stable id of one run: the same parameters and seed give the same id on any machine and day."""
    key = asdict(cell) | {"calibration": calibration_digest, "seed": seed, "strategies": list(strategies),
                          "steer_on": steer_on, "gap_min_s": gap_min_s}
    # the manoeuvres enter the id only when flown: a campaign without them keeps the ids it had (--resume)
    for k, default in (("circle_s", None), ("heading_cal", "paper"), ("transit_s", 0.0)):
        if key[k] == default:
            del key[k]
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def load_spec(path: str | Path, cfg: Config) -> Spec:
    """Read and check a campaign spec; every refused key or value is a ``CampaignError`` naming it."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except OSError as e:
        raise CampaignError(f"{path}: {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise CampaignError(f"{path}: not TOML: {e}") from None
    unknown = sorted(set(raw) - set(SPEC_KEYS))
    if unknown:
        raise CampaignError(f"{path}: unknown key {unknown[0]!r}; known: {', '.join(SPEC_KEYS)}")
    for key in ("scenarios", "seeds"):
        if key not in raw:
            raise CampaignError(f"{path}: {key!r} is missing (scenarios = [\"S2\"], seeds = \"1-20\")")
    grid = raw.get("grid", {})
    if not isinstance(grid, dict):
        raise CampaignError(f"{path}: grid must be a table ([grid]), not {grid!r}")
    unknown = sorted(set(grid) - set(GRID_KEYS))
    if unknown:
        raise CampaignError(f"{path}: unknown key grid.{unknown[0]}; known: {', '.join(GRID_KEYS)}")
    where = f"{path}: "
    try:
        name = raw.get("name", path.stem)
        if not isinstance(name, str) or not name:
            raise CampaignError(f"name = {name!r}: a non-empty string")
        seeds = _seeds(raw["seeds"])
        strategies = raw.get("strategies", ["mains", "baseline"])
        if not isinstance(strategies, list) or not all(isinstance(s, str) for s in strategies):
            raise CampaignError(f"strategies = {strategies!r}: a list of strategy names")
        try:
            names = tuple(strategy_names(",".join(strategies)))
        except StrategyError as e:
            raise CampaignError(f"strategies = {strategies!r}: {e}") from None
        if not names:
            raise CampaignError("strategies = []: name at least one strategy")
        steer_on = raw.get("steer_on", "truth")
        if steer_on != "truth" and steer_on not in names:
            raise CampaignError(f"steer_on = {steer_on!r}: 'truth' or one of strategies {list(names)}")
        duration = raw.get("duration_s")
        if duration is not None and (not _is_num(duration) or not 0.0 < duration <= MAX_DURATION_S):
            raise CampaignError(f"duration_s = {duration!r}: allowed (0, {MAX_DURATION_S:g}] s")
        gap_min_s = raw.get("gap_min_s", GAP_MIN_S)
        if not _is_num(gap_min_s) or not gap_min_s > 0.0:
            raise CampaignError(f"gap_min_s = {gap_min_s!r}: more than 0 s")
        circle_s = raw.get("circle_s")
        if circle_s is not None and (not _is_num(circle_s) or not 60.0 <= circle_s <= 3600.0):
            raise CampaignError(f"circle_s = {circle_s!r}: allowed [60, 3600] s (evaluate --circle-s)")
        heading_cal = raw.get("heading_cal", "paper")
        if heading_cal not in HEADING_CAL_MODES:
            raise CampaignError(f"heading_cal = {heading_cal!r}: one of {', '.join(HEADING_CAL_MODES)}")
        if heading_cal == "learn" and circle_s is None:
            raise CampaignError("heading_cal = \"learn\": the curve is learnt in the circle manoeuvre: give circle_s")
        transit_s = raw.get("transit_s", 0.0)
        if not _is_num(transit_s) or not 0.0 <= transit_s <= 3600.0:
            raise CampaignError(f"transit_s = {transit_s!r}: allowed [0, 3600] s (mission.transit_s)")
        scenarios = []
        for i, s in enumerate(_list(raw, "scenarios", "")):
            try:
                sc = get_scenario(s, cfg) if isinstance(s, str) else None
            except KeyError as e:
                raise CampaignError(f"scenarios[{i}] = {s!r}: {e.args[0]}") from None
            if sc is None:
                raise CampaignError(f"scenarios[{i}] = {s!r}: a scenario name")
            if steer_on != "truth" and sc.schedule is not None:
                raise CampaignError(f"steer_on = {steer_on!r}: scenario {sc.name} is open loop, nothing steers")
            if (circle_s is not None or transit_s) and sc.schedule is not None:
                raise CampaignError(f"circle_s, transit_s: scenario {sc.name} is open loop (no mission to fly them in)")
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
                    raise CampaignError(f"grid.sea_state[{i}] = {v!r}: allowed {SEA_STATES[0]}-{SEA_STATES[1]} "
                                    "(Douglas, environment.waves.sea_state)")
            seas = [*vals]
        cals = [_calibration(v, i, path.parent) for i, v in enumerate(_list(grid, "calibration", "grid."))] \
            if "calibration" in grid else [None]
        if len({c.label if c else "none" for c in cals}) != len(cals):
            raise CampaignError(f"grid.calibration = {grid['calibration']}: a file is named twice")
        if cals != [None] and "mains" not in names:
            raise CampaignError("grid.calibration: a calibration is for the MA-INS; add \"mains\" to strategies")
        n_runs = len(scenarios) * len(speeds) * len(dirs) * len(seas) * len(cals) * len(seeds)
        if n_runs > MAX_RUNS:
            raise CampaignError(f"the grid is {n_runs} runs: more than {MAX_RUNS}; split the campaign")
    except CampaignError as e:
        raise CampaignError(where + str(e)) from None

    tasks: list[CampaignTask] = []
    cells: list[Cell] = []
    for sc0, v, d, ss, cal in itertools.product(scenarios, speeds, dirs, seas, cals):
        sc = sc0.with_overrides(current_speed_mps=v, current_dir_deg=d)
        if ss is not None:
            sc = replace(sc, sea_state=ss)
        cell = Cell(scenario=sc.name, duration_s=sc.duration_s, current_speed_mps=sc.current_speed_mps,
                    current_dir_deg=sc.current_dir_deg, sea_state=sc.sea_state,
                    calibration=cal.label if cal else "none",
                    circle_s=None if circle_s is None else float(circle_s), heading_cal=str(heading_cal),
                    transit_s=float(transit_s))
        if cell in cells:  # e.g. "S2" and "a-to-e": the same scenario named twice
            raise CampaignError(f"{where}the grid holds {cell.label()} twice (a scenario named twice?)")
        cells.append(cell)
        for seed in seeds:
            job = SeedJob(cfg=cfg, scenario=sc, seed=seed, nav=names, steer_on=steer_on, gap_min_s=float(gap_min_s),
                          circle_s=cell.circle_s, heading_cal=cell.heading_cal, transit_s=cell.transit_s)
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
    t0 = time.perf_counter()
    res = run_seed(task.job if task.noise is None else replace(task.job, nav_noise=task.noise))
    return {"run_id": task.run_id, "summary": res.summary, "run_wall_s": time.perf_counter() - t0,
            "host": f"{socket.gethostname()}:{os.getpid()}"}


# --------------------------------------------------------------------------------------------------
# The table
# --------------------------------------------------------------------------------------------------


def _cell_values(task: CampaignTask) -> dict[str, Any]:
    return {"run_id": task.run_id, "seed": task.job.seed, **asdict(task.cell)}


def result_rows(task: CampaignTask, result: dict[str, Any]) -> list[dict[str, Any]]:
    """A finished run as table rows: one per strategy (and evaluate's truth KS reference row)."""
    s = result["summary"]
    worst = (s["mission"] or {}).get("worst_closest_m")
    rows = []
    for cells in csv_rows({"per_seed": [s]}):
        # evaluate's cells are text (repr-exact): typed here as the table reads them back
        ev = {c: _parse(c, t) for c, t in zip(CSV_COLUMNS, cells, strict=True)}
        strat = ev.pop("strategy")
        ev.pop("seed")
        ks = (s["strategies"].get(strat) or {}).get("ks") if strat != "truth" else s.get("ks_truth")
        nees = (s["strategies"].get(strat) or {}).get("nees_series") if strat != "truth" else None
        rows.append(_cell_values(task) | {"status": STATUS_OK, "error": None, "strategy": strat} | ev | {
            "ks_reject_ff": ks.get("reject_ff") if ks else None, "distance_m": s["distance_m"],
            "worst_closest_m": worst, "run_wall_s": result["run_wall_s"], "host": result["host"],
            "nees_series": nees, "heading_cal_record": s.get("heading_cal") if strat == "mains" else None})
    return rows


def error_row(task: CampaignTask, exc: BaseException) -> dict[str, Any]:
    msg = f"{type(exc).__name__}: {exc}".replace("\n", " | ")
    return _cell_values(task) | {"status": STATUS_ERROR, "error": msg}


def _cell_text(v: Any) -> str:
    if isinstance(v, list | dict):  # the JSON columns (floats repr-exact there too)
        return json.dumps(v)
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
    if col in JSON_COLUMNS:
        return json.loads(text)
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
            raise CampaignError(f"{path}: not a campaign table (no run_id and status columns)")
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


def run_tasks(client: Client, tasks: Sequence[CampaignTask], table: ResultsTable, *,
              progress: Progress | None = None,
              on_error: Callable[[CampaignTask, BaseException], None] | None = None,
              on_done: Callable[[Future, CampaignTask], None] | None = None) -> dict[str, int]:
    """Submit every task, append each run's rows as it completes; a failed run is an error row (and
    ``on_error`` is told). ``progress(n)``: ``n`` more runs done (0 once submitted). Counts."""
    from distributed import as_completed  # distributed is an analysis extra, loaded when used

    counts = {"submitted": len(tasks), STATUS_OK: 0, STATUS_ERROR: 0}
    if not tasks:
        return counts
    # pure=False: a run is not cached by key across submissions; the key names the run in the scheduler's logs
    futures = {client.submit(run_task, t, key=f"campaign-run-{t.run_id}", pure=False): t for t in tasks}
    if progress is not None:
        progress(0)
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
            if on_error is not None:
                on_error(task, exc)
        fut.release()
        if progress is not None:
            progress(1)
        if on_done is not None:
            on_done(fut, task)
    return counts


# --------------------------------------------------------------------------------------------------
# The summary
# --------------------------------------------------------------------------------------------------


def per_seed_records(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The table's rows of one cell back into ``tools.analysis.evaluation.aggregate``'s per-seed records."""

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
            "ks": ks(r), "nees_series": r.get("nees_series")}
        if r.get("heading_cal_record"):
            s["heading_cal"] = r["heading_cal_record"]
        if r["strategy"] == "mains":
            s["mains_beats_baseline"], s["ins_over_mains"] = r["mains_beats_baseline"], r["ins_over_mains"]
        if r["final_state"] is not None:
            s["mission"] = {"final_state": r["final_state"], "completed": r["completed"],
                            "items_reached": r["items_reached"], "items_total": r["items_total"],
                            "worst_closest_m": r["worst_closest_m"]}
    return sorted(by_run.values(), key=lambda s: s["seed"])


CELL_FIELDS = ("scenario", "duration_s", "current_speed_mps", "current_dir_deg", "sea_state", "calibration",
               "circle_s", "heading_cal", "transit_s")


def summarize(rows: Sequence[dict[str, Any]], strategies: Sequence[str]) -> list[dict[str, Any]]:
    """Per cell of the table: its parameters, run and error counts, ``tools.analysis.evaluation.aggregate``."""
    cells: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        # a table written before the manoeuvres were columns: their defaults
        vals = r | {k: v for k, v in (("heading_cal", "paper"), ("transit_s", 0.0)) if r.get(k) is None}
        cells.setdefault(tuple(vals.get(c) for c in CELL_FIELDS), []).append(r)
    out = []
    for key, rs in cells.items():
        per_seed = per_seed_records(rs)
        names = [n for n in strategies if any(n in s["strategies"] for s in per_seed)]
        errors = sorted({r["run_id"]: r["error"] for r in rs if r["status"] == STATUS_ERROR}.items())
        out.append({"cell": dict(zip(CELL_FIELDS, key, strict=True)), "runs": len(per_seed),
                    "errors": [{"run_id": i, "seed": next(r["seed"] for r in rs if r["run_id"] == i), "error": e}
                               for i, e in errors],
                    "figures": sorted({r["figure"] for r in rs if r.get("figure")}),
                    "aggregate": aggregate(per_seed, names),
                    "heading_offset": offset_summary({"per_seed": per_seed})})
    return out


def overview_rows(cells: Sequence[dict[str, Any]]) -> list[list[str]]:
    rows = [["scenario", "current m/s", "to deg", "sea", "calibration", "strategy", "runs", "errors", "median m",
             "worst m", "median %", "worst %", "MA<BL"]]
    for c in cells:
        p, agg = c["cell"], c["aggregate"]
        b = agg["mains_beats_baseline"]
        for n, a in agg["strategies"].items():
            rows.append([p["scenario"], f"{p['current_speed_mps']:g}", f"{p['current_dir_deg']:g}",
                         str(p["sea_state"]), p["calibration"], n, str(a["seeds"]), str(len(c["errors"])),
                         fmt(a["figure_median_m"], "{:.1f}"), fmt(a["figure_worst_m"], "{:.1f}"),
                         fmt(a["figure_pct_median"], "{:.3f}"), fmt(a["figure_pct_worst"], "{:.3f}"),
                         f"{b['wins']}/{b['seeds']}" if n == "mains" and b else "-"])
        if not agg["strategies"] or not c["runs"]:
            rows.append([p["scenario"], f"{p['current_speed_mps']:g}", f"{p['current_dir_deg']:g}",
                         str(p["sea_state"]), p["calibration"], "-", "0", str(len(c["errors"])), *["-"] * 5])
    return rows


def format_summary(name: str, cells: Sequence[dict[str, Any]]) -> str:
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
            has_gap = any("surfacing" in f or "gap" in f for f in c["figures"])
            for g in goals(c["aggregate"], has_gap):
                extra = "".join(f", {k} {fmt(v, '{:.4g}')}" for k, v in g.items()
                                if k not in ("goal", "measured", "met"))
                lines.append(f"  [{'met' if g['met'] else 'NOT met'}] {g['goal']}: measured "
                             f"{fmt(g['measured'], '{:.4g}')}{extra}")
            r = c["aggregate"]["ins_over_mains"]
            if r is not None:
                lines.append(f"  INS alone / MA-INS: median {r['median']:.0f}x, smallest {r['min']:.0f}x")
        off = c.get("heading_offset")
        if off is not None:
            lines.append(f"  heading offset A learnt at the transit's end on {off['learnt']}/{off['seeds']} seeds: "
                         f"error RMS {off['err_rms_deg']:.3f} deg, worst {off['err_worst_deg']:.3f} deg, the fit's "
                         f"std error median {off['se_median_deg']:.3f} deg, |z| <= 2 on {off['z_within_2']}, "
                         f"RMS z {off['z_rms']:.2f}")
        for e in c["errors"]:
            lines.append(f"  seed {e['seed']} failed (run {e['run_id']}): {e['error']}")
    return "\n".join(lines)


def write_plots(out: Path, rows: Sequence[dict[str, Any]], strategies: Sequence[str]) -> list[str]:
    """The figure against the distance travelled, the current speed and the sea state, per strategy."""
    import matplotlib  # the analysis extra, loaded only to plot (and its file backend chosen first)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # (the extra, once its backend is chosen)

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
