"""``hrc-auv sitl`` end to end: the SITL and the app as separate processes, flown in lockstep
(docs/sitl.md). GIVEN a short surface plan (two legs, 490 m), WHEN it is flown, THEN every item is reached at
the truth, the same seed gives the same estimates, the log replays to the same estimates, and Ctrl-C leaves
nothing behind. A ground station flying a waiting vehicle: test_sitl_gcs_fly.py.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.config import load_config
from app.guidance.fillet import make_fillet, turn_radius_m
from app.mission_files import read_mission
from drivers.tlog import read_tlog
from drivers.vocab.geo import Origin
from drivers.vocab.truth_columns import TC
from tests.system.stack import ROOT, hrc, truth
from tools.harness import free_udp_port

PLAN = Path(__file__).resolve().parents[1] / "data" / "short.plan"  # two legs, 490 m: the demo's, shorter
CFG = load_config()
pytestmark = pytest.mark.slow(s=80)  # the SITL and the app flown in lockstep, three times
ORIGIN = Origin(CFG.sensors.gps.origin_lat_deg, CFG.sensors.gps.origin_lon_deg)
SEED = 3


def sitl_run(out: Path, *args: str, timeout_s: float = 240.0) -> dict[str, Any]:
    """``hrc-auv sitl ... --json`` to its end; its JSON summary."""
    cmd = hrc("sitl", "--speed", "max", "--seed", str(SEED), "--gcs", f"udpout:127.0.0.1:{free_udp_port()}",
              "--out", str(out), "--strategies", "mains,baseline", "--no-plot", "--json", *args)
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=timeout_s)
    assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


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
    plan = read_mission(PLAN)
    pts = [ORIGIN.to_ned(plan.home_lat_deg, plan.home_lon_deg)] + [ORIGIN.to_ned(it.lat_deg, it.lon_deg)
                                                                     for it in items]
    g = CFG.guidance
    # the app's guidance flies the corner (item 0, 45 deg) as a fillet, reached at the arc's midpoint: that lies
    # R (1 / cos(delta / 2) - 1) from the point, at most 15.1 m for the largest radius it may choose (the planned
    # current in any direction, 183 m); the last item is an end point, reached at the point itself
    r_max = turn_radius_m(g.turn_speed_mps, g.heading_rate_limit_degps, current_north_mps=g.plan_current_mps,
                          margin=g.turn_radius_margin)
    for k, it in enumerate(items):
        n, e = pts[k + 1]
        arc = make_fillet(pts[k], pts[k + 1], pts[k + 2], r_max) if k + 2 < len(pts) else None
        aim_m = arc.radius_m * (1.0 / math.cos(0.5 * arc.turn_rad) - 1.0) if arc is not None else 0.0
        closest = float(np.min(np.hypot(tr[:, TC["north_m"]] - n, tr[:, TC["east_m"]] - e)))
        # reached on the estimate within the 10 m radius; the truth within that plus the estimate's error
        assert closest < g.acceptance_radius_m + 5.0 + aim_m, (it.seq, closest, aim_m)
    # the arc flown at item 0's corner is in the log (app.guidance.fillet.arc_text), so the per-leg figures are
    # against the vehicle's own path, as in-process: within the path goal (10 m RMS) on every leg, on the truth
    arc = info["mission"]["items"][0]["arc"]
    assert 0.0 < arc["radius_m"] <= r_max + 0.01, arc
    rms = [row["rms_from_path_m"] for row in info["legs"]["truth"] if row["rms_from_path_m"] is not None]
    assert rms and max(rms) < 10.0, info["legs"]["truth"]
    for name in ("truth.csv", "nav.csv", "summary.json", "app/run.tlog", "sim/sim.tlog", "app/run.rrd"):
        assert (out / name).exists(), name
    mains = info["nav"]["mains"]
    assert mains["rms_error_m"] < 10.0  # GPS at the surface throughout
    # no numba kernel loaded or compiled on the app's loop: all warmed before it served (app/kernel_watch.py; a
    # recorder kernel compiled at its first batch on a fresh clone stalled the app 3.9 s, and the lockstep with it)
    app = json.loads((out / "app" / "summary.json").read_text())
    assert app["kernels_on_loop"] == {"entries": 0, "seconds": 0.0, "compiled": []}, app["kernels_on_loop"]


def test_two_lockstep_runs_with_one_seed_give_identical_estimates(tmp_path: Path,
                                                                  flown: tuple[Path, dict[str, Any]]) -> None:
    """The second run stops after 120 simulated seconds: its estimates are the first run's, row for row (same
    machine, same build: bit for bit)."""
    full, _ = flown
    info = sitl_run(tmp_path, "--mission", str(PLAN), "--param", "CID_ENABLE=0", "--duration-s", "120",
                    "--rerun", "off")  # the live view is checked on the first run; it costs CPU in lockstep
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


def test_the_app_log_replays_to_the_logged_estimates_and_is_judged_against_the_truth(
        flown: tuple[Path, dict[str, Any]]) -> None:
    """``hrc-auv replay`` of the app's log: the recorder logs the tick's inputs without loss, so the same tick,
    fed the logged samples, fixes, depths and commands, gives the app's estimates to 1e-9 m (they are logged to
    about 1e-11 m: the same machine and build replays the run it recorded bit for bit); the SITL folder's
    truth.csv beside app/ gives the metrics against the truth."""
    out, info = flown
    proc = subprocess.run(hrc("replay", str(out / "app" / "run.tlog"), "--check", "--json", "--out",
                              str(out / "replay"), "--no-plot"), capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-2000:]
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert r["strategies"] == ["mains", "baseline"] and r["damage"] is None
    for name in ("mains", "baseline"):
        d = r["diff"][name]
        assert d["first_over_index"] is None and d["worst_m"] <= 1e-9, d
        assert d["compared"] > 0.9 * r["steps"]
    assert r["against"].startswith("truth")
    # the replay's figures are the SITL run's own (same estimates, same truth rows)
    assert r["nav"]["mains"]["rms_error_m"] == pytest.approx(info["nav"]["mains"]["rms_error_m"], rel=1e-6)
    rows = (out / "replay" / "nav.csv").read_text().splitlines()
    assert rows[0].startswith("t_s,strategy,north_m") and len(rows) > 2 * 0.9 * r["steps"]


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


def _links_dirs(pids: list[int]) -> list[Path]:
    """The folders of the ptys the SITL among ``pids`` was told to make (its ``--mti-link``)."""
    out = []
    for pid in pids:
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        for i, a in enumerate(argv[:-1]):
            if a == b"--mti-link":
                out.append(Path(argv[i + 1].decode()).parent)
    return out


def test_ctrl_c_of_sitl_leaves_no_process_and_no_pty(tmp_path: Path) -> None:
    # Ctrl-C as a terminal sends it: SIGINT at its default (a test run started in the background, nohup make
    # test &, hands its children SIGINT ignored, and a Python started so keeps ignoring it)
    proc = subprocess.Popen(hrc("sitl", "--no-mission", "--speed", "1", "--gcs", f"udpout:127.0.0.1:{free_udp_port()}",
                                "--out", str(tmp_path), "--no-plot"), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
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
        links = _links_dirs(kids)  # this run's pty folder (other tests' SITLs may run beside it)
        assert links, "no --mti-link in the children's command lines"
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
