"""``hrc-auv sitl --no-mission`` flown by ``hrc-auv gcs fly`` in another process (issue 10): the waiting vehicle
takes the plan and the parameters over MAVLink, flies the circle manoeuvre, identifies the current onboard and
reports it in WIND_COV, within 0.05 m/s of the truth's."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import pytest

from sim.world import TC
from tests.system.stack import ROOT, hrc, truth
from tools.sitl import free_udp_port

pytestmark = pytest.mark.slow(s=60)
SEED = 3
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
    # WIND_COV: the water's velocity in NED, from the current the vehicle identified on its circle
    assert math.hypot(cur["north_mps"] - cn, cur["east_mps"] - ce) < 0.05, (cur, cn, ce)
    texts = " ".join(t["text"] for t in summary.get("statustexts", []))
    assert "current identified" in texts
    # issue 13: the same circle gave the AHRS deviation curve (compass against gyro), applied from then on and
    # kept beside the parameters for the next runs; the simulator's drawn curve is the truth to hold it to
    assert "heading deviation learnt" in texts, texts
    from app.nav.calibration_io import read_heading_calibration

    kept = read_heading_calibration(tmp_path / "sitl" / "heading_calibration.toml")
    true = json.loads((tmp_path / "sitl" / "sim" / "summary.json").read_text())["heading_deviation_coeffs_rad"]
    assert kept.identified == (False, True, True, True, True)
    for i in range(1, 5):
        assert abs(kept.coeffs_rad[i] - true[i]) <= max(4.0 * kept.se_rad[i], math.radians(0.05)), (i, kept, true)
    # the tool computes the same from the log
    out = tmp_path / "cal"
    cal = subprocess.run(hrc("calibrate-heading", str(tmp_path / "sitl" / "app" / "run.tlog"), "--out", str(out),
                             "--no-plot"), capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert cal.returncode == 0, cal.stderr[-2000:]
    assert "simulator (deg)" in cal.stdout, cal.stdout
    again = read_heading_calibration(out / "heading_calibration.toml")
    for i in range(1, 5):
        assert abs(again.coeffs_rad[i] - kept.coeffs_rad[i]) <= 2.0 * kept.se_rad[i], (i, again, kept)
    # and the replay of the log learns the same curve at the same sample: the estimates after it are the logged
    rep = subprocess.run(hrc("replay", str(tmp_path / "sitl" / "app" / "run.tlog"), "--check", "--json", "--out",
                             str(tmp_path / "replay"), "--no-plot"), capture_output=True, text=True, cwd=ROOT,
                         timeout=300)
    assert rep.returncode == 0, (rep.stdout[-2000:], rep.stderr[-2000:])
