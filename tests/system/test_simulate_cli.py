"""``hrc-auv simulate`` as a user runs it: outputs, determinism, the tlog read back, refused options."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drivers.tlog import read_tlog
from tools.cli import main

ROOT = Path(__file__).resolve().parents[2]


def simulate(tmp: Path, name: str, *extra: str) -> Path:
    out = tmp / name
    rc = main(["simulate", "S3", "--duration-s", "60", "--seed", "7", "--out", str(out), "--json", *extra])
    assert rc == 0
    return out


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("sim")
    return simulate(tmp, "a"), simulate(tmp, "b")


def test_outputs_exist(two_runs: tuple[Path, Path]) -> None:
    a, _ = two_runs
    for f in ("truth.csv", "track.png", "run.tlog", "summary.json"):
        assert (a / f).stat().st_size > 0, f
    info = json.loads((a / "summary.json").read_text())
    assert info["scenario"] == "S3" and info["seed"] == 7
    assert info["sim_time_s"] == pytest.approx(60.0)
    assert 100.0 < info["distance_m"] < 130.0  # 60 s at about 1.9 m/s


@pytest.mark.portable
def test_one_seed_gives_byte_identical_truth(two_runs: tuple[Path, Path]) -> None:
    """Same machine, same build: byte for byte."""
    a, b = two_runs
    assert (a / "truth.csv").read_bytes() == (b / "truth.csv").read_bytes()
    assert (a / "run.tlog").read_bytes() == (b / "run.tlog").read_bytes()


def test_another_seed_gives_other_sensor_noise(tmp_path: Path, two_runs: tuple[Path, Path]) -> None:
    out = tmp_path / "c"
    assert main(["simulate", "S3", "--duration-s", "60", "--seed", "8", "--out", str(out), "--json"]) == 0
    assert (out / "run.tlog").read_bytes() != (two_runs[0] / "run.tlog").read_bytes()


def test_truth_csv_has_the_documented_columns(two_runs: tuple[Path, Path]) -> None:
    header = (two_runs[0] / "truth.csv").read_text().splitlines()[0].split(",")
    for col in ("t_s", "north_m", "east_m", "down_m", "roll_rad", "pitch_rad", "heading_rad", "u_mps", "v_mps",
                "w_mps", "r_radps", "current_north_mps", "current_east_mps", "rpm", "rudder_rad", "stern_plane_rad"):
        assert col in header


def test_tlog_reads_back_with_pymavlink_to_the_same_samples(two_runs: tuple[Path, Path]) -> None:
    a, _ = two_runs
    contents = read_tlog(a / "run.tlog")
    assert len(contents.imu) == 6000  # 100 Hz for 60 s
    assert 55 <= len(contents.gps) <= 61  # 1 Hz at the surface
    assert len(contents.commands) == 6000
    assert contents.truth, "SIM_STATE truth"
    truth = np.genfromtxt(a / "truth.csv", delimiter=",", names=True)
    # SIM_STATE's position comes back to the centimetre (lat/lon in 1e-7 deg), heading to float32
    t0 = contents.truth[-1]
    row = truth[np.argmin(np.abs(truth["t_s"] - t0.t_s))]
    assert t0.north_m == pytest.approx(row["north_m"], abs=0.02)
    assert t0.east_m == pytest.approx(row["east_m"], abs=0.02)
    assert math.remainder(t0.heading_rad - row["heading_rad"], 2 * math.pi) == pytest.approx(0.0, abs=1e-5)


@pytest.mark.parametrize("args, needle", [
    (["--duration-s", "-5"], "--duration-s"),
    (["--current-speed-mps", "0.5"], "max_speed_mps"),
    (["--rudder-deg", "45"], "--rudder-deg"),
    (["--rpm", "-1"], "--rpm"),
])
def test_bad_options_exit_2_and_leave_nothing(tmp_path: Path, args: list[str], needle: str) -> None:
    out = tmp_path / "bad"
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "simulate", "S3", "--out", str(out), *args],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2
    assert needle in proc.stderr
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".bad")]


def test_unknown_scenario_is_refused(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["simulate", "S9", "--out", str(tmp_path / "x")]) == 2
    assert "unknown scenario" in capsys.readouterr().err
