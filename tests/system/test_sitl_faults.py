"""Faults injected into the SITL (``hrc-auv sitl --fault``, docs/sitl.md), the app flying through them:
real processes, the MTi and the GPS on real pseudo-terminals, the autopilot and the ground station on real UDP
sockets. Each test is one flight with several faults; docs/sitl.md's fault table quotes what they measure.

- sensors: the MTi's cable pulled and back, the MTi rebooted, its bytes and the GPS's corrupted, its clock
  jumped to the edge of its wrap, the GPS lost for 7 s; the mission completes, every sample the app took is
  one the MTi sent, its timeline never jumps;
- the ground station's link cut (the mission goes on), then the app killed with SIGKILL mid-mission and started
  again (its log readable to the kill, the kept mission loaded, disarmed, the thruster never driven);
- the autopilot's link cut (outputs neutral within the override timeout, ABORT, said; back: said, the vehicle
  stays in ABORT), then the MTi unplugged for good: the configured failsafe (ABORT), said.

Each flight's summary holds the fault table (``faults.table``, printed at the end of a run): per fault its
window, what the vehicle said and did, how soon good data came back; the first and the third check it.
"""

from __future__ import annotations

import json
import struct
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.config import load_config
from drivers.tlog import read_tlog
from drivers.vocab.messages import ImuSample
from tests.system.stack import ROOT, hrc
from tools.harness.faults import faults_text

pytestmark = pytest.mark.slow(s=100)  # three flights, mostly paced at real time (sim/faults.py)
PLAN = Path(__file__).resolve().parents[1] / "data" / "fault_leg.plan"  # one 200 m leg at the surface
CFG = load_config()
TRIM = CFG.links.autopilot.thruster.pwm_trim


def _fly(out: Path, *args: str, timeout_s: float = 400.0) -> dict[str, Any]:
    proc = subprocess.run(hrc("sitl", "--mission", str(PLAN), "--speed", "max", "--param", "CID_ENABLE=0",
                              "--strategies", "mains", "--out", str(out), "--no-plot", "--json", "--rerun", "off",
                              *args), cwd=ROOT, capture_output=True, text=True, timeout=timeout_s)
    assert proc.stdout.strip(), proc.stderr[-3000:]
    info: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    print(json.dumps(info.get("faults"), indent=1))
    return info


def _sim_faults(info: dict[str, Any], kind: str, begin: bool = True) -> dict[str, Any]:
    return next(e for e in info["faults"]["sim"] if e["kind"] == kind and e["begin"] is begin)


def _texts(info: dict[str, Any], life: str = "app") -> str:
    return "\n".join(e["text"] for e in info["faults"][life].get("events", []))


def _row(info: dict[str, Any], fault: str) -> dict[str, Any]:
    """The summary's fault table row of one injected fault."""
    return next(r for r in info["faults"]["table"] if r["fault"] == fault)


def _after_s(text: str, what: str) -> float:
    """The seconds in a recovery text's '<what> N.NN s ...'."""
    return float(text.split(what, 1)[1].split()[0])


def _key(s: ImuSample) -> bytes:
    return struct.pack("<6f", *s.gyro_frd_radps, *s.accel_frd_mps2)


def test_sensor_faults_are_survived_and_the_mission_completes(tmp_path: Path) -> None:
    out = tmp_path / "sitl"
    # the paced windows (sim/faults.py) overlap where they can: the run's wall time is mostly theirs
    info = _fly(out, "--log-samples", "--fault", "gps-loss@14+7", "--fault", "mti-unplug@15+3",
                "--fault", "mti-reboot@30+2", "--fault", "mti-garbage@40+40:0.001", "--fault", "gps-garbage@5+80:0.002",
                "--fault", "clock-jump@60")
    assert info["stopped_by"] == "mission complete", info
    assert info["mission"]["final_state"] == "COMPLETE"
    # the reconnects and the reboot called no kernel first on the loop (app/kernel_watch.py): a compile there
    # stalls the app for seconds, and its silence timers with it
    kernels = json.loads((out / "app" / "summary.json").read_text())["kernels_on_loop"]
    assert kernels["entries"] == 0, kernels
    f = info["faults"]
    app = f["app"]["counters"]
    # unplugged and back, rebooted: configured again and measuring within 2 s of the device's return
    assert _sim_faults(info, "mti-unplug", begin=False)["app_reconfigured_after_s"] < 2.0
    assert _sim_faults(info, "mti-reboot")["app_reconfigured_after_s"] < 2.0
    assert app["mti"]["reconnects"] == 2 and app["mti"]["device_reboots"] == 1
    assert app["ahrs_failsafes"] == 0  # both gaps shorter than mission.ahrs_timeout_s
    # corrupted bytes: counted, never fatal
    twins = f["twins"]
    assert twins["mti"]["corrupted_frames"] > 100 and twins["gps"]["corrupted_epochs"] > 5
    xb = app["mti"]["xbus"]
    assert xb["bad_checksum"] + xb["truncated"] >= 0.9 * twins["mti"]["corrupted_frames"]
    assert app["gps"]["nmea"]["bad_checksum"] > 0
    # ... and no wrong sample accepted: every sample in the app's log is one the MTi sent (float32, bit for bit)
    took = read_tlog(out / "app" / "run.tlog", streams=("imu",)).imu
    sent = {_key(s) for s in read_tlog(out / "sim" / "sim.tlog", streams=("imu",)).imu}
    assert len(took) > 10_000 and all(_key(s) in sent for s in took)
    # the clock jumped to the edge of its 2^32-tick wrap and wrapped; the device rebooted (clock from 0): the
    # timeline never went back, and its only leap is the cable pull's 3 s
    tl = app["mti"]["timeline"]
    assert (tl["wraps"], tl["jumps"], tl["backward_jumps"]) == (1, 1, 0) and tl["resyncs"] <= 1
    dt = np.diff([s.t_s for s in took])
    assert dt.min() > 0 and dt.max() < 3.2
    assert abs(took[-1].t_s - info["sim"]["sim_time_s"]) < 0.5  # still on the simulator's clock at the end
    # the GPS lost for 7 s (longer than its driver's stale timeout): said, navigation on the MA-INS through it.
    # Each outage of the flight is one loss and one return, said once each, the return with the outage's length
    # (the 7 s window to the 1 Hz epochs); the end of the run (the SITL closes the ptys first) is left out
    assert "GPS lost" in _texts(info)
    flight = [e["text"] for e in f["app"]["events"] if e["t_s"] < info["sim_time_s"] - 0.5]
    gps_lost = [t for t in flight if t.startswith("GPS lost")]
    gps_back = [float(t.split("after ")[1].split(" s")[0]) for t in flight if t.startswith("GPS regained")]
    assert gps_lost == ["GPS lost (no data for 5 s): navigation goes on on the MA-INS"], flight
    assert len(gps_back) == 1 and 6.5 <= gps_back[0] <= 10.0, flight
    # the cable pull and the reboot: two AHRS outages, each one loss and one return
    assert sum(t.startswith("AHRS lost") for t in flight) == 2, flight
    assert sum(t.startswith("AHRS regained: samples after") for t in flight) == 2, flight
    assert not any("reconnected" in t for t in flight)
    assert info["nav"]["mains"]["rms_error_m"] < 15.0
    # the fault table: each fault's window, what was said in it, and the first good data after it
    gps = _row(info, "gps-loss@14+7")
    assert (gps["begin_t_s"], gps["end_t_s"]) == (14.0, 21.0)
    assert any("GPS lost" in x for x in gps["said"]), gps
    assert 0.0 < _after_s(gps["recovered"], "first valid fix") < 2.5, gps  # a fix a second, and the driver's reopen
    unplug = _row(info, "mti-unplug@15+3")
    assert unplug["end_t_s"] == 18.0 and 0.0 < _after_s(unplug["recovered"], "first AHRS sample") < 2.0, unplug
    assert "no outage" in _row(info, "mti-garbage@40+40:0.001")["recovered"]
    assert "backward 0" in _row(info, "clock-jump@60+0")["recovered"]


def test_ground_station_lost_then_the_app_killed_mid_mission(tmp_path: Path) -> None:
    out = tmp_path / "sitl"
    # the cut lasts 7 s against FS_GCS_TIMEOUT_S 5 s: the silence the app hears is the cut plus up to a heartbeat
    # period, less the watcher's latency reading the window's two ends (a 5 s cut sometimes went unnoticed)
    info = _fly(out, "--duration-s", "38", "--fault", "gcs-loss@8+7", "--fault", "app-kill@18+16")
    watch = {e["fault"].split("@")[0]: e for e in info["faults"]["watch"]}
    texts = _texts(info)
    # the ground station's link cut for 7 s: the vehicle carries on (FS_GCS_ACTION 0), heartbeats and
    # telemetry are back within a second of the link
    g = watch["gcs-loss"]
    assert g["state_after"] == "RUNNING"
    assert not any("-> ABORT" in t for t in info["mission"]["transitions"])  # nothing aborted it
    assert g["heartbeat_back_after_s"] < 1.5 and g["telemetry_back_after_s"] < 1.5
    assert "failsafe gcs" in texts and "carrying on" in texts
    # killed with SIGKILL mid-mission, the thruster driven: the log readable up to within a second of the kill
    k = watch["app-kill"]
    assert k["state_before"] == "RUNNING" and k["thruster_pwm_before"] != TRIM
    assert k["tlog_readable"] and k["tlog_samples"] > 1500 and k["tlog_lost_s"] < 1.0
    # started again: disarmed, the kept mission loaded, the autopilot disarmed, the thruster never driven
    assert k["armed_when_up"] is False and k["state_when_up"] == "IDLE" and k["mission_items_when_up"] == 1
    assert k["thruster_pwm_after_up"] == [TRIM, TRIM] and k["autopilot_armed_at_end"] is False
    assert k["progress_lines_after_up"] >= 1
    assert "restored" in _texts(info, "app-2")
    assert info["app_lives"] == 2


def test_autopilot_link_lost_then_a_sensor_that_stays_away(tmp_path: Path) -> None:
    info = _fly(tmp_path / "sitl", "--duration-s", "22", "--fault", "autopilot-link-loss@6+4",
                "--fault", "mti-unplug@14")
    texts = _texts(info)
    # the autopilot's link cut: no one commands its outputs, the thruster at trim within the override timeout;
    # the app aborts and says so; back: said, and the vehicle stays in ABORT until commanded
    cut = _sim_faults(info, "autopilot-link-loss")
    assert cut["thruster_neutral_after_s"] <= CFG.links.autopilot.emulator.override_timeout_s + 0.1
    assert "autopilot link lost" in texts and "ABORT" in texts
    assert "autopilot link regained" in texts and "stays in ABORT until commanded" in texts
    # the MTi unplugged for good: the configured failsafe (mission.ahrs_timeout_s, ABORT), said
    assert "AHRS lost" in texts and "ABORT" in texts
    # the vehicle's state (its HEARTBEAT's custom_mode) is ABORT at once; the transition's own line reaches the
    # log with the next sample, which never comes here
    counters = info["faults"]["app"]["counters"]
    assert counters["ahrs_failsafes"] == 1 and counters["state"] == "ABORT"
    # the fault table says the same per fault, with times, as the printed summary shows it
    cut = _row(info, "autopilot-link-loss@6+4")
    assert (cut["begin_t_s"], cut["end_t_s"]) == (6.0, 10.0)
    assert any("autopilot link lost" in x for x in cut["said"]) and any("-> ABORT" in x for x in cut["did"]), cut
    assert _after_s(cut["recovered"], "thruster at trim") <= CFG.links.autopilot.emulator.override_timeout_s + 0.1
    gone = _row(info, "mti-unplug@14")
    assert gone["end_t_s"] is None and gone["recovered"] == "never (for good)"
    assert any("AHRS lost" in x for x in gone["said"]), gone
    text = faults_text(info["faults"]["table"])
    assert "autopilot-link-loss@6+4: t=6.0 s until t=10.0 s" in text and "mti-unplug@14: t=14.0 s for good" in text
    print(text)
