"""The cap on the run folders (``log.max_total_mib``, app/log_cap.py): oldest deleted first, only run folders,
said in the log; the config key's bounds."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import pytest

from app.config import ConfigError, load_config, replace
from app.log_cap import MIB, prune_runs, run_folders
from app.main import run_folder


def make_run(runs: Path, name: str, mib: float, mtime: float, marker: str = "run.tlog") -> Path:
    d = runs / name
    d.mkdir(parents=True)
    (d / marker).write_bytes(b"\0" * int(mib * MIB))
    os.utime(d, (mtime, mtime))  # the folder's last change: when the run ended
    return d


def test_the_oldest_runs_go_first_until_the_rest_fit(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    runs = tmp_path / "runs"
    # names out of time order: the age is the folder's last change, not its name
    a = make_run(runs, "20250101T000000Z", 1.0, 1000.0)
    b = make_run(runs, "zz-bench", 1.0, 500.0, marker="app.log")
    c = make_run(runs, "20250103T000000Z", 1.0, 3000.0, marker="config.json")
    new = runs / "20250104T000000Z"
    new.mkdir()
    stray = runs / "notes"  # no file the app writes: never a run folder, never deleted
    stray.mkdir()
    (stray / "big.bin").write_bytes(b"\0" * (3 * MIB))
    (runs / "readme.txt").write_text("kept")
    with caplog.at_level(logging.INFO, logger="app.log_cap"):
        r = prune_runs(runs, 1.5, exclude=new)
    assert [x.path for x in r.deleted] == [b, a]
    assert [x.path for x in r.kept] == [c]
    assert r.kept_bytes == MIB
    assert not a.exists() and not b.exists() and c.exists() and new.exists() and stray.exists()
    assert (runs / "readme.txt").exists()
    text = caplog.text
    assert "deleted the 2 oldest run folder(s)" in text and "zz-bench" in text and "1.5 MiB" in text


def test_within_the_cap_nothing_goes_and_it_is_said(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    runs = tmp_path / "runs"
    a = make_run(runs, "r1", 0.5, 1000.0)
    with caplog.at_level(logging.INFO, logger="app.log_cap"):
        r = prune_runs(runs, 1.0)
    assert not r.deleted and a.exists()
    assert "none deleted" in caplog.text


def test_no_cap_deletes_nothing(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    a = make_run(runs, "r1", 2.0, 1000.0)
    assert not prune_runs(runs, 0.0).deleted and a.exists()
    assert prune_runs(tmp_path / "absent", 1.0).kept == ()  # no folder yet (first start): nothing to do


def test_a_symlinked_folder_is_not_followed(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    target = make_run(tmp_path, "elsewhere", 1.0, 100.0)
    runs.mkdir()
    (runs / "link").symlink_to(target)
    assert run_folders(runs) == []
    prune_runs(runs, 0.1)
    assert target.exists()


def test_the_default_run_folder_is_under_log_runs_dir(tmp_path: Path) -> None:
    assert run_folder("given") == Path("given")
    p = run_folder(None, str(tmp_path / "r"))
    assert p.parent == tmp_path / "r" and p.name.endswith("Z")


def test_the_config_key_is_bounded_and_the_vehicle_profile_caps() -> None:
    cfg = load_config()
    assert cfg.log.max_total_mib == 0.0 and cfg.log.runs_dir == "out/runs"
    assert load_config(profiles=["vehicle"]).log.max_total_mib > 0
    with pytest.raises(ConfigError, match=r"log.max_total_mib.*-1.*allowed \[0.0, 100000000.0\] MiB"):
        replace(cfg, {"log": {"max_total_mib": -1}})


def test_the_app_applies_the_cap_at_start(tmp_path: Path) -> None:
    """``python -m app`` without --out (a real process, stopped early by a missing --calibration, exit 2, once its
    run folder is set up): the oldest run folder goes and the new run's app.log says so."""
    import subprocess
    import sys

    runs = tmp_path / "runs"
    old = make_run(runs, "old", 2.0, 1000.0)
    newer = make_run(runs, "newer", 2.0, 2000.0)
    prof = tmp_path / "cap.toml"
    prof.write_text(f'[log]\nruns_dir = "{runs}"\nmax_total_mib = 2.5\n')
    argv = [sys.executable, "-m", "app", "--profile", "sitl", "--profile", str(prof), "--param-file",
            str(tmp_path / "params.toml"), "--calibration", str(tmp_path / "absent.toml")]
    root = Path(__file__).resolve().parents[2]
    r = subprocess.run(argv, cwd=root, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "absent.toml" in r.stderr, r.stderr
    assert not old.exists() and newer.exists()
    (started,) = [d for d in runs.iterdir() if d.name.endswith("Z")]
    assert "log cap: deleted the 1 oldest run folder(s) in " in (started / "app.log").read_text()  # old, 2.0 MiB
