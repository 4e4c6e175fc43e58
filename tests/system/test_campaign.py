"""``hrc-auv campaign`` on a real ``dask.distributed`` LocalCluster of two worker processes (127.0.0.1, no
dashboard): the tiny grid of ``config/campaigns/tiny.toml`` (S3's circle cut to 40 s, 2 cells x 3 seeds) with
one worker SIGKILLed once the first result is in, the table against the same runs flown serially in this
process, ``--resume`` with nothing left to do, a run that raises in its worker, and refused specs."""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from app.config import Config
from tools.analysis.campaign import (
    RESULTS,
    STATUS_ERROR,
    STATUS_OK,
    ResultsTable,
    keep_finished,
    load_spec,
    read_results,
    result_rows,
    run_task,
    run_tasks,
)
from tools.analysis.parallel import dask_client
from tools.cli import main

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "config" / "campaigns" / "tiny.toml"
EXAMPLE = ROOT / "config" / "campaigns" / "example.toml"
NOT_METRICS = ("host", "run_wall_s")  # who ran it and how long it took: the only columns allowed to differ


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.fixture(scope="module")
def cluster() -> Iterator[tuple[Any, set[int]]]:
    """The product's client on a LocalCluster of 2 processes; afterwards, every worker process seen is gone."""
    seen: set[int] = set()
    with dask_client(None, 2) as client:
        client.wait_for_workers(2)
        assert client.cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        seen.update(client.run(os.getpid).values())
        yield client, seen
        seen.update(client.run(os.getpid).values())
    # the workers are the nannies' children: closing the cluster ends them (waited for, not timed)
    deadline = time.monotonic() + 30.0
    while any(_alive(p) for p in seen) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [p for p in seen if _alive(p)], "a worker process outlived the cluster"


@pytest.fixture(scope="module")
def killed_campaign(cluster, cfg: Config, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    # GIVEN the tiny grid on two workers, one of them SIGKILLed the moment the first run reports
    client, seen = cluster
    spec = load_spec(TINY, cfg)
    out = tmp_path_factory.mktemp("campaign")
    killed: dict[str, Any] = {}

    def kill_one(_fut: Any, _task: Any) -> None:
        if killed:
            return
        processing = client.processing()  # worker address -> the keys it holds (running or next)
        pids = client.run(os.getpid)
        seen.update(pids.values())
        addr = next(a for a, keys in processing.items() if keys)
        killed.update(pid=pids[addr], keys=set(processing[addr]))
        os.kill(pids[addr], signal.SIGKILL)

    with ResultsTable(out / RESULTS) as table:
        counts = run_tasks(client, spec.tasks, table, on_done=kill_one)
    return {"spec": spec, "out": out, "counts": counts, "killed": killed, "rows": read_results(out / RESULTS)}


@pytest.mark.slow(s=45)
def test_a_killed_worker_is_survived_and_no_run_is_recorded_twice(killed_campaign, cluster) -> None:
    spec, rows, killed = killed_campaign["spec"], killed_campaign["rows"], killed_campaign["killed"]
    client, _ = cluster
    assert len(spec.tasks) == 6 and len(spec.cells) == 2
    # THEN a worker holding runs was killed, and the cluster has two workers again, the killed one not among them
    assert killed and killed["keys"]
    # the nanny restarts the killed worker; bounded, so that a restart that never comes fails here instead of
    # holding the suite (it hung a CI run for 20 min with the machine 7 times oversubscribed)
    client.wait_for_workers(2, timeout=300)
    assert killed["pid"] not in client.run(os.getpid).values()
    # and every run completed once: three rows each (mains, baseline and the truth's KS reference)
    assert killed_campaign["counts"] == {"submitted": 6, STATUS_OK: 6, STATUS_ERROR: 0}
    ids = [r["run_id"] for r in rows]
    assert set(ids) == {t.run_id for t in spec.tasks}
    assert all(ids.count(i) == 3 for i in set(ids))
    assert {r["status"] for r in rows} == {STATUS_OK}
    assert sorted((r["run_id"], r["strategy"]) for r in rows) == sorted(
        {(r["run_id"], r["strategy"]) for r in rows})
    # and the runs the killed worker held were rescheduled and finished on another process
    lost = {k.removeprefix("campaign-run-") for k in killed["keys"]}
    hosts = {r["run_id"]: r["host"] for r in rows if r["run_id"] in lost}
    assert hosts and all(not h.endswith(f":{killed['pid']}") for h in hosts.values())


@pytest.mark.slow(s=45)
def test_the_table_equals_the_same_grid_flown_serially(killed_campaign) -> None:
    spec, rows = killed_campaign["spec"], killed_campaign["rows"]
    # WHEN the same runs are flown one after the other in this process (seeded, so they must agree)
    serial = [r for t in spec.tasks for r in result_rows(t, run_task(t))]
    # THEN every metric of every run and strategy is the same, to the last bit (the table is repr-exact)
    by_key = {(r["run_id"], r["strategy"]): r for r in rows}
    assert len(serial) == len(by_key) == 18
    for s in serial:
        d = by_key[(s["run_id"], s["strategy"])]
        for col, v in s.items():
            if col not in NOT_METRICS:
                assert d[col] == v, (s["run_id"], s["strategy"], col)
    # and the cells differ where the grid does: the current speed reaches the plant
    fig = {(r["current_speed_mps"], r["seed"]): r["figure_distance_m"] for r in rows if r["strategy"] == "mains"}
    assert fig[(0.1, 1)] != fig[(0.3, 1)]


@pytest.mark.slow(s=45)
def test_resume_submits_nothing_when_every_run_is_held(killed_campaign, cluster, capsys) -> None:
    client, _ = cluster
    out = killed_campaign["out"]
    before = (out / RESULTS).read_bytes()
    # WHEN the same spec is resumed into that folder, through the command line on that scheduler
    rc = main(["campaign", str(TINY), "--scheduler", client.scheduler.address, "--out", str(out), "--resume",
               "--quiet"])
    captured = capsys.readouterr()
    # THEN nothing is submitted, the table is untouched and the summary covers both cells from it
    assert rc == 0
    assert "6 already in" in captured.err and "submitting 0" in captured.err
    assert "submitted 0 runs (0 ok, 0 failed)" in captured.out
    assert (out / RESULTS).read_bytes() == before
    summary = (out / "summary.txt").read_text()
    assert "current 0.1 m/s" in summary and "current 0.3 m/s" in summary and "median %" in summary
    for png in ("error_vs_distance.png", "error_vs_current.png", "error_vs_sea_state.png"):
        assert (out / png).stat().st_size > 1000
    # and without --resume the folder is refused rather than overwritten
    assert main(["campaign", str(TINY), "--out", str(out), "--quiet"]) == 2
    assert "--resume" in capsys.readouterr().err


@pytest.mark.slow(s=45)
def test_a_failed_run_is_recorded_and_the_others_complete(cluster, cfg: Config, tmp_path: Path) -> None:
    client, _ = cluster
    good = load_spec(TINY, cfg).tasks[0]
    # GIVEN a run whose sea state the spec check would refuse (sea state 7), slipped past it: it raises in the worker
    bad = replace(good, run_id="bad-sea-state-7", cell=replace(good.cell, sea_state=7),
                  job=replace(good.job, scenario=replace(good.job.scenario, sea_state=7)))
    with ResultsTable(tmp_path / RESULTS) as table:
        counts = run_tasks(client, [bad, good], table)
    rows = read_results(tmp_path / RESULTS)
    # THEN the campaign finishes: the good run's rows and one error row with the worker's message
    assert counts == {"submitted": 2, STATUS_OK: 1, STATUS_ERROR: 1}
    errors = [r for r in rows if r["status"] == STATUS_ERROR]
    assert len(errors) == 1 and errors[0]["run_id"] == "bad-sea-state-7" and errors[0]["sea_state"] == 7
    assert "sea_state" in errors[0]["error"] and errors[0]["strategy"] is None
    assert {r["run_id"] for r in rows if r["status"] == STATUS_OK} == {good.run_id}
    # and --resume keeps the finished run and drops the error, so that run is tried again
    assert keep_finished(tmp_path / RESULTS) == {good.run_id}
    assert {r["run_id"] for r in read_results(tmp_path / RESULTS)} == {good.run_id}


def test_the_example_spec_loads(cfg: Config) -> None:
    spec = load_spec(EXAMPLE, cfg)
    # THEN 3 currents x 3 sea states x 10 seeds of S5, each run with its own stable id
    assert len(spec.cells) == 9 and len(spec.tasks) == 90
    assert len({t.run_id for t in spec.tasks}) == 90
    assert {t.run_id for t in load_spec(EXAMPLE, cfg).tasks} == {t.run_id for t in spec.tasks}


@pytest.mark.parametrize(("text", "message"), [
    ('scenarios = ["S3"]\nseeds = "1-2"\nseed = 3\n', "unknown key 'seed'; known: name, scenarios, seeds"),
    ('scenarios = ["S3"]\nseeds = "1-2"\n[grid]\nsea_states = [1]\n', "unknown key grid.sea_states; known:"),
    ('scenarios = ["S3"]\nseeds = "1-2"\n[grid]\nsea_state = [1, 9]\n', "grid.sea_state[1] = 9: allowed 0-4"),
    ('scenarios = ["S3"]\nseeds = "1-2"\n[grid]\ncurrent_speed_mps = [0.2, 7.0]\n',
     "grid.current_speed_mps[1] = 7.0: allowed [0, "),
    ('scenarios = ["S9"]\nseeds = "1-2"\n', "scenarios[0] = 'S9': unknown scenario"),
    ('scenarios = ["S3"]\nseeds = "2-1"\n', "seeds '2-1'"),
    # a TOML list goes through the command line's seed-list parser: the same refusals
    ('scenarios = ["S3"]\nseeds = [1, 2, 2]\n', "seeds '1,2,2': seed 2 is named twice"),
    ('scenarios = ["S3"]\nseeds = [3, -1]\n', "seeds '3,-1': '-1': seeds are 0 or more"),
    ('scenarios = ["S3"]\nseeds = []\n', "seeds = []: a list of seeds or a string of ranges"),
    ('scenarios = ["S3"]\nseeds = ""\n', "seeds '': no seed given"),
    ('scenarios = ["S3"]\nseeds = "1"\nstrategies = ["mains", "kalman"]\n', "kalman: unknown strategy"),
    ('scenarios = ["S3"]\nseeds = "1"\nduration_s = -5\n', "duration_s = -5: allowed (0, "),
    ('scenarios = ["S3"]\nseeds = "1"\n[grid]\ncalibration = ["none", "missing.toml"]\n',
     "grid.calibration[1] = 'missing.toml': no such file"),
    ('scenarios = ["S3"\n', "not TOML"),
    ('seeds = "1"\n', "'scenarios' is missing"),
])
def test_a_bad_spec_is_refused_naming_the_key(tmp_path: Path, capsys, text: str, message: str) -> None:
    spec = tmp_path / "bad.toml"
    spec.write_text(text)
    # THEN exit status 2, one line naming the key, value and what is allowed; no traceback, nothing written
    assert main(["campaign", str(spec), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


@pytest.mark.slow(s=45)
def test_evaluate_on_the_dask_scheduler_writes_what_its_own_executor_does(cluster, tmp_path: Path) -> None:
    client, _ = cluster
    common = ["evaluate", "straight", "--seeds", "1-2", "--duration-s", "20", "--nav", "mains,baseline",
              "--no-plot", "--quiet", "--json"]
    # WHEN evaluate runs its seeds on the cluster, and again in this process (its --jobs 1 path)
    assert main([*common, "--scheduler", client.scheduler.address, "--out", str(tmp_path / "dask")]) == 0
    assert main([*common, "--jobs", "1", "--out", str(tmp_path / "local")]) == 0
    # THEN the per-seed tables are the same, byte for byte
    dask_csv = (tmp_path / "dask" / "evaluate.csv").read_text()
    assert dask_csv == (tmp_path / "local" / "evaluate.csv").read_text()
    assert dask_csv.count("\n") == 1 + 2 * 2 + 2  # header, 2 seeds x 2 strategies, the truth's KS rows
