"""``hrc-auv sitl --no-mission`` flown by ``hrc-auv gcs fly`` in another process: the waiting vehicle
takes the plan and the parameters over MAVLink, flies the circle manoeuvre, identifies the current onboard and
reports it in WIND_COV, within 0.07 m/s of the truth's (0.013-0.030 m/s measured); it learns the AHRS deviation
curve on the same circle, within its Monte Carlo spread of the simulator's."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import pytest

from drivers.vocab.truth_columns import TC
from tests.support import on_compass_heading
from tests.system.stack import ROOT, hrc, truth
from tools.harness import free_udp_port

pytestmark = pytest.mark.slow(s=60)
SEED = 3
# The learnt B..E's spread on this seed's 240 s circle (221 one-second bins, 2.3 turns), from a Monte Carlo run
# once: ``python -m tests.system.circle_fit_mc --wait-s 3 --draws 2000`` (the simulator's AHRS and wave errors
# drawn afresh 2000 times on the circle this seed flies; its module docstring says why not the fit's own
# standard errors: on 2.3 turns they are 2-5 times too small, z-scores of sd 5.4, 4.0, 1.9, 2.1). Per term, deg:
DEV_SD_DEG = (0.0749, 0.0685, 0.0307, 0.0335)  # B, C, D, E; kurtosis within 0.1 of a Gaussian's
# the same draws' difference between hrc-auv calibrate-heading's window (the whole held rudder) and the vehicle's
# (from the 20 s settle): overlapping windows, so much smaller than the errors themselves
TOOL_SD_DEG = (0.0089, 0.0188, 0.0068, 0.0138)
# Two-sided 4.5 sd per term: 6.8e-6 for a Gaussian; with the Monte Carlo's sd 5 % low (three of its own standard
# errors, 1.6 % each) 1.8e-5; over the four terms (a union bound) at most 7.2e-5 per check.
K_SD = 4.5
# What the Monte Carlo's means leave once the known bias (on_compass_heading) is taken out: B +0.0028, C +0.0011,
# D +0.0010, E -0.0003 deg, each within 1.7 of its own standard error; this allows for them
RESIDUAL_BIAS_DEG = 0.005
CURRENT_ALLOWED_MPS = 0.07  # the WIND_COV current against the truth (the argument beside its assertion)
# after a circle manoeuvre the vehicle may point anywhere: one waypoint 400 m from the start leaves it room to
# turn onto the leg (as the demo's first leg does)
ONE_LEG = Path(__file__).resolve().parents[1] / "data" / "one_leg.plan"


def test_a_ground_station_flies_a_waiting_vehicle_and_reads_the_current_identified_onboard(tmp_path: Path) -> None:
    port = free_udp_port()
    sitl = subprocess.Popen(hrc("sitl", "--no-mission", "--speed", "max", "--seed", str(SEED), "--gcs",
                                f"udpout:127.0.0.1:{port}", "--out", str(tmp_path / "sitl"), "--strategies", "mains",
                                "--after-complete-s", "2", "--no-plot", "--json", "--rerun", "off"),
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
    # WIND_COV: the water's velocity in NED, from the current the vehicle identified on its circle. Its error
    # depends on the stretch of the seed's errors the flight meets, so on when the ground station connected:
    # the circle began 2.5-5.6 s in on the seven runs seen (lockstep); in-process flights of this seed at 1-9 s give
    # 0.013-0.015 m/s. Over eight stretches 3-1000 s apart the error was 0.014-0.030 m/s, per axis (N, E) mean
    # (+0.013, +0.017), sd (0.007, 0.005); at the 95 % upper bounds of those sd (0.013, 0.010; 7 degrees of
    # freedom) a Gaussian error passes 0.05 m/s with probability 1e-2 and 0.07 m/s with 4e-5 (6e-6 and below
    # 1e-7 at the sd as measured). 0.07 m/s still catches a wrong frame or sign (a 0.2 m/s current: 0.28 m/s).
    assert math.hypot(cur["north_mps"] - cn, cur["east_mps"] - ce) < CURRENT_ALLOWED_MPS, (cur, cn, ce)
    texts = " ".join(t["text"] for t in summary.get("statustexts", []))
    assert "current identified" in texts
    # the same circle gave the AHRS deviation curve (compass against gyro), applied from then on and
    # kept beside the parameters for the next runs; the simulator's drawn curve is the truth to hold it to
    assert "heading deviation learnt" in texts, texts
    from app.nav.calibration_io import read_heading_calibration

    kept = read_heading_calibration(tmp_path / "sitl" / "heading_calibration.toml")
    true = json.loads((tmp_path / "sitl" / "sim" / "summary.json").read_text())["heading_deviation_coeffs_rad"]
    assert kept.identified == (False, True, True, True, True)
    # The ground station connects whenever it does (the vehicle waits at rest until then), so the circle flies
    # a stretch of the seed's error processes that moves from run to run: the allowance is their spread
    # (DEV_SD_DEG, over connection moments as over draws), not this moment's. Before: max(4 of the fit's
    # standard errors, 0.05 deg), which 55 % of the Monte Carlo's draws failed (0.060 and 0.063 deg on B seen).
    # on this seed A is -0.92 deg: D and E move by +0.010 and +0.008 deg, B and C by -0.006 and +0.002, as the
    # Monte Carlo's means (-0.003, +0.003, +0.011, +0.008) say
    want = on_compass_heading(true)
    for i in range(1, 5):
        allowed = math.radians(K_SD * DEV_SD_DEG[i - 1] + RESIDUAL_BIAS_DEG)
        assert abs(kept.coeffs_rad[i] - want[i]) <= allowed, (i, kept, want)
    # the tool computes the same from the log
    out = tmp_path / "cal"
    # (the timeout is the machine's, not the tool's: it took over 120 s with two cores shared eight ways)
    cal = subprocess.run(hrc("calibrate-heading", str(tmp_path / "sitl" / "app" / "run.tlog"), "--out", str(out),
                             "--no-plot"), capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert cal.returncode == 0, cal.stderr[-2000:]
    assert "simulator (deg)" in cal.stdout, cal.stdout
    again = read_heading_calibration(out / "heading_calibration.toml")
    # its window is the whole held rudder, the vehicle's starts after the settle: the two differ by what the
    # first 20 s add (TOOL_SD_DEG). Before: 2 of the fit's standard errors, which 7.3 % of the draws failed.
    for i in range(1, 5):
        allowed = math.radians(K_SD * TOOL_SD_DEG[i - 1])
        assert abs(again.coeffs_rad[i] - kept.coeffs_rad[i]) <= allowed, (i, again, kept)
    # and the replay of the log learns the same curve at the same sample: the estimates after it are the logged
    rep = subprocess.run(hrc("replay", str(tmp_path / "sitl" / "app" / "run.tlog"), "--check", "--json", "--out",
                             str(tmp_path / "replay"), "--no-plot"), capture_output=True, text=True, cwd=ROOT,
                         timeout=300)
    assert rep.returncode == 0, (rep.stdout[-2000:], rep.stderr[-2000:])

