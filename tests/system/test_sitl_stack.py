"""``hrc-auv sitl`` end to end: the SITL and the app as separate processes, flown in lockstep (issue 10's
system tests). GIVEN a short surface plan (two legs, 490 m), WHEN it is flown, THEN every item is reached at
the truth, the same seed gives the same estimates, a ground station in yet another process can fly it and
read the current identified onboard, and Ctrl-C leaves nothing behind.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.config import load_config
from app.geo import Origin
from app.mission_files import read_mission
from drivers.tlog import read_tlog
from sim.world import TC
from tools.sitl import free_udp_port

ROOT = Path(__file__).resolve().parents[2]
PLAN = Path(__file__).resolve().parents[1] / "data" / "short.plan"  # two legs, 490 m: the demo's, shorter
# after a circle manoeuvre the vehicle may point anywhere: one waypoint 400 m from the start leaves it room to
# turn onto the leg (as the demo's first leg does)
ONE_LEG = Path(__file__).resolve().parents[1] / "data" / "one_leg.plan"
CFG = load_config()
ORIGIN = Origin(CFG.sensors.gps.origin_lat_deg, CFG.sensors.gps.origin_lon_deg)
SEED = 3


def hrc(*args: str) -> list[str]:
    return [sys.executable, "-m", "tools.cli", *args]


def sitl_run(out: Path, *args: str, timeout_s: float = 240.0) -> dict[str, Any]:
    """``hrc-auv sitl ... --json`` to its end; its JSON summary."""
    cmd = hrc("sitl", "--speed", "max", "--seed", str(SEED), "--gcs", f"udpout:127.0.0.1:{free_udp_port()}",
              "--out", str(out), "--strategies", "mains,baseline", "--no-plot", "--json", *args)
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=timeout_s)
    assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def truth(out: Path) -> np.ndarray:
    return np.loadtxt(out / "truth.csv", delimiter=",", skiprows=1, ndmin=2)


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("sitl_mission")
    info = sitl_run(out, "--mission", str(PLAN), "--param", "CID_ENABLE=0", "--after-complete-s", "5")
    return out, info


def test_a_short_mission_in_lockstep_reaches_every_item_at_the_truth(flown: tuple[Path, dict[str, Any]]) -> None:
    out, info = flown
    assert info["stopped_by"] == "mission complete" and info["mission"]["final_state"] == "COMPLETE"
    items = read_mission(PLAN).items
    assert [it["outcome"] for it in info["mission"]["items"]] == ["reached"] * len(items)
    sim = info["sim"]
    # every command period answered; the stop at mission complete may cut the wait for the last one
    assert sim["answer_timeouts"] == 0
    assert sim["answers_received"] + int(sim["answer_pending_at_stop"]) == sim["due_samples"], sim
    tr = truth(out)
    for it in items:
        n, e = ORIGIN.to_ned(it.lat_deg, it.lon_deg)
        closest = float(np.min(np.hypot(tr[:, TC["north_m"]] - n, tr[:, TC["east_m"]] - e)))
        # reached on the estimate within the 10 m radius; the truth within that plus the estimate's error
        assert closest < CFG.guidance.acceptance_radius_m + 5.0, (it.seq, closest)
    for name in ("truth.csv", "nav.csv", "summary.json", "app/run.tlog", "sim/sim.tlog"):
        assert (out / name).exists(), name
    mains = info["nav"]["mains"]
    assert mains["rms_error_m"] < 10.0  # GPS at the surface throughout


def test_two_lockstep_runs_with_one_seed_give_identical_estimates(tmp_path: Path,
                                                                  flown: tuple[Path, dict[str, Any]]) -> None:
    """The second run stops after 120 simulated seconds: its estimates are the first run's, row for row."""
    full, _ = flown
    info = sitl_run(tmp_path, "--mission", str(PLAN), "--param", "CID_ENABLE=0", "--duration-s", "120")
    assert info["stopped_by"] == "duration"
    a = read_tlog(full / "app" / "run.tlog", streams=("nav",)).nav
    b = read_tlog(tmp_path / "app" / "run.tlog", streams=("nav",)).nav
    assert len(b) > 2 * 11000  # two strategies, about 119 s at 100 Hz
    rows_a = {(e.strategy, e.t_s): (e.north_m, e.east_m, e.heading_rad, e.current_speed_mps) for e in a}
    rows_b = {(e.strategy, e.t_s): (e.north_m, e.east_m, e.heading_rad, e.current_speed_mps) for e in b}
    common = sorted(set(rows_b) & set(rows_a))
    assert len(common) >= len(rows_b) - 4  # the last few samples may be cut by the stop
    diff = [k for k in common if rows_a[k] != rows_b[k]]
    assert not diff, (len(diff), diff[:3])


def test_the_logged_inputs_replayed_through_the_tick_give_the_logged_estimates(
        flown: tuple[Path, dict[str, Any]]) -> None:
    """The recorder logs the tick's inputs without loss: the same tick, fed the logged samples, fixes, depths
    and commands (the pilot's commands, as the app gave them), gives the app's estimates to 1e-9 m (the
    estimates are logged to about 1e-11 m)."""
    from app.config import config_from_dict
    from app.vehicle import VehicleTick

    out, _ = flown
    cfg = config_from_dict(json.loads((out / "app" / "config.json").read_text()))
    c = read_tlog(out / "app" / "run.tlog", steps=True)
    assert c.steps and all(s.command is not None for s in c.steps[:-1])
    logged = {(e.strategy, round(e.t_s, 4)): e for e in c.nav}
    tick = VehicleTick(cfg, strategies=("mains", "baseline"), steer_on="mains", pilot=False)
    worst, compared = 0.0, 0
    for s in c.steps:
        if s.command is None:
            continue
        res = tick.step(s.imu, s.gps, s.depth, command=s.command)
        for name, est in res.nav.items():
            e = logged.get((name, round(s.imu.t_s, 4)))
            if e is not None:
                worst = max(worst, abs(e.north_m - est.north_m), abs(e.east_m - est.east_m))
                compared += 1
    assert compared > 2 * 0.9 * len(c.steps)
    assert worst <= 1e-9, worst


def test_a_ground_station_flies_a_waiting_vehicle_and_reads_the_current_identified_onboard(tmp_path: Path) -> None:
    port = free_udp_port()
    sitl = subprocess.Popen(hrc("sitl", "--no-mission", "--speed", "max", "--seed", str(SEED), "--gcs",
                                f"udpout:127.0.0.1:{port}", "--out", str(tmp_path / "sitl"), "--strategies", "mains",
                                "--after-complete-s", "2", "--no-plot", "--json"),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        fly = subprocess.run(hrc("gcs", "fly", str(ONE_LEG), "--link", f"udpin:127.0.0.1:{port}", "--param",
                                 "CID_ENABLE=1", "--param", "CID_DURATION_S=240", "--timeout-s", "600",
                                 "--connect-timeout-s", "120", "--json"),
                             capture_output=True, text=True, cwd=ROOT, timeout=300)
        _, err = sitl.communicate(timeout=120)
    finally:
        if sitl.poll() is None:
            sitl.kill()
            sitl.wait()
    assert fly.returncode == 0, fly.stderr[-3000:]
    assert sitl.returncode == 0, err[-3000:]
    summary = json.loads(fly.stdout.strip().splitlines()[-1])
    cur = summary["current"]
    tr = truth(tmp_path / "sitl")
    cn, ce = float(tr[-1, TC["current_north_mps"]]), float(tr[-1, TC["current_east_mps"]])
    # WIND_COV: the water's velocity in NED, from the current the vehicle identified on its circle
    assert math.hypot(cur["north_mps"] - cn, cur["east_mps"] - ce) < 0.05, (cur, cn, ce)
    texts = " ".join(t["text"] for t in summary.get("statustexts", []))
    assert "current identified" in texts


def _descendants(pid: int) -> list[int]:
    kids: list[int] = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid:
            kids.append(int(d.name))
    return kids + [g for k in kids for g in _descendants(k)]


def test_ctrl_c_of_sitl_leaves_no_process_and_no_pty(tmp_path: Path) -> None:
    proc = subprocess.Popen(hrc("sitl", "--no-mission", "--speed", "1", "--gcs", f"udpout:127.0.0.1:{free_udp_port()}",
                                "--out", str(tmp_path), "--no-plot"), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 90.0
        kids: list[int] = []
        while time.monotonic() < deadline:  # the SITL and the app are up once the app has a run folder
            kids = _descendants(proc.pid)
            up = (tmp_path / "app" / "run.tlog").exists() and (tmp_path / "sim" / "truth.csv").exists()
            if len(kids) >= 2 and up:
                break
            time.sleep(0.5)
        assert len(kids) >= 2, kids
        links = [Path(p) for p in Path("/tmp").glob("hrc-auv-sitl-*") if p.is_dir()]
        time.sleep(3.0)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode in (0, 1)
    time.sleep(0.5)
    alive = [k for k in kids if os.path.exists(f"/proc/{k}") and "zombie" not in Path(f"/proc/{k}/status").read_text()]
    assert not alive, alive
    mine = [p for p in links if p.exists() and any(p.iterdir())]
    assert not [p for p in mine if (p / "mti").is_symlink() or (p / "gps").is_symlink()], mine
    assert read_tlog(tmp_path / "app" / "run.tlog").imu  # what the app logged reads back
