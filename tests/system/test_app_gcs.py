"""The app in its own process, flying the SITL's vehicle, seen by a ground station (a pymavlink client in
this process): identity, parameters, missions, commands, the overrides reaching the autopilot, and what a
SIGTERM and a kill -9 leave behind. Real ptys, real UDP on 127.0.0.1.
"""

from __future__ import annotations

import math
import re
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from app.config import load_config
from app.mission import MissionState
from app.mission_files import loiter_time, waypoint
from drivers.tlog import read_tlog
from drivers.vocab.geo import Origin
from tests.system.stack import Stack
from tools.gcs import GcsClient, MissionUploadError, ParamRefusedError

CFG = load_config(profiles=["sitl"])
ORIGIN = Origin(CFG.sensors.gps.origin_lat_deg, CFG.sensors.gps.origin_lon_deg)
REQUIRED_PARAMS = ("HDG_KP", "HDG_KI", "HDG_KD", "HDG_RATE_DPS", "LOS_LOOK_M", "WP_RADIUS_M", "CID_ENABLE",
                   "CID_DURATION_S", "CID_RUDDER_DEG", "DEPTH_MAX_M", "FS_GCS_TIMEOUT_S", "FS_GCS_ACTION")



def unit_stop_timeout_s() -> float:
    """``TimeoutStopSec`` of config/deploy/hrc-auv.service: how long systemd waits after SIGTERM."""
    unit = Path(__file__).resolve().parents[2] / "config" / "deploy" / "hrc-auv.service"
    m = re.search(r"^TimeoutStopSec=(\d+(?:\.\d+)?)\s*$", unit.read_text(), flags=re.M)
    assert m is not None, f"{unit}: no TimeoutStopSec"
    return float(m.group(1))

def plan() -> list:
    pts = [(0.0, 0.0), (300.0, 0.0), (300.0, 300.0)]
    items = [waypoint(i, *ORIGIN.to_geodetic(n, e)) for i, (n, e) in enumerate(pts)]
    return [*items, loiter_time(3, 0.0, 0.0, 30.0)]


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    tmp = tmp_path_factory.mktemp("app_gcs")
    with Stack(tmp, sim_args=["--no-mission", "--speed", "1", "--duration-s", "900"]) as s:
        s.start_sitl()
        s.start_app()
        yield s


@pytest.fixture(scope="module")
def gcs(stack: Stack) -> Iterator[GcsClient]:
    with GcsClient(f"udpin:127.0.0.1:{stack.gcs_port}", timeout_s=1.0) as c:
        c.connect(timeout_s=90.0)
        yield c


def test_vehicle_identity_and_autopilot_version(gcs: GcsClient) -> None:
    hb = gcs.wait_message("HEARTBEAT", 5.0)
    assert hb is not None and hb.get_srcComponent() == mav2.MAV_COMP_ID_AUTOPILOT1
    assert hb.type == mav2.MAV_TYPE_SUBMARINE and hb.autopilot == mav2.MAV_AUTOPILOT_GENERIC
    assert not hb.base_mode & mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.custom_mode == MissionState.IDLE and not hb.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED
    for cmd, params in ((mav2.MAV_CMD_REQUEST_MESSAGE, (mav2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)),
                        (mav2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,))):
        assert gcs.command_long(cmd, params) == mav2.MAV_RESULT_ACCEPTED
        av = gcs.wait_message("AUTOPILOT_VERSION", 5.0)
        assert av is not None
        caps = av.capabilities
        for bit in (mav2.MAV_PROTOCOL_CAPABILITY_MISSION_INT, mav2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                    mav2.MAV_PROTOCOL_CAPABILITY_MAVLINK2):
            assert caps & bit
        encodings = caps & (mav2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                            | mav2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
        assert encodings in (mav2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
                             mav2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)


def test_parameters_listed_set_and_refused(gcs: GcsClient) -> None:
    params = gcs.params_list()
    assert set(REQUIRED_PARAMS) <= set(params)
    assert all(len(p) <= 16 for p in params)
    assert params["HDG_RATE_DPS"] == pytest.approx(0.8)
    assert gcs.param_set("HDG_KP", 0.7) == pytest.approx(0.7)
    with pytest.raises(ParamRefusedError) as e:
        gcs.param_set("HDG_RATE_DPS", 9.0)
    assert "4" in str(e.value)  # the allowed range is said
    assert gcs.param_get("HDG_RATE_DPS") == pytest.approx(0.8)


def test_mission_round_trip_and_a_refused_one_keeps_the_good(gcs: GcsClient) -> None:
    items = plan()
    gcs.upload_mission(items)
    got = gcs.download_mission()
    assert [(i.command, round(i.lat_deg, 7), round(i.lon_deg, 7)) for i in got] == \
        [(i.command, round(i.lat_deg, 7), round(i.lon_deg, 7)) for i in items]
    bad = [*items[:2], waypoint(2, 91.0, ORIGIN.lon_deg), items[3]]
    with pytest.raises(MissionUploadError) as e:
        gcs.upload_mission(bad)
    assert "INVALID_PARAM5_X" in str(e.value)
    again = gcs.download_mission()
    assert round(again[2].lat_deg, 7) == round(items[2].lat_deg, 7)


def test_arm_and_start_drive_the_autopilot(stack: Stack, gcs: GcsClient) -> None:
    gcs.arm()
    gcs.arm()  # idempotent, as MAVSDK's resend needs
    gcs.start_mission()
    t0 = time.monotonic()
    seen_running = False
    while time.monotonic() - t0 < 30.0:
        gcs.poll(0.2)
        if gcs.state.mission_state in (MissionState.RUNNING, MissionState.CURRENT_ID):
            seen_running = True
        prog = stack.last_progress()
        if seen_running and prog is not None and prog.get("armed") and prog.get("ground_speed_mps", 0) > 0.5:
            break
    assert seen_running, [str(t) for t in gcs.state.texts]
    prog = stack.last_progress()
    assert prog is not None and prog.get("armed"), prog  # the autopilot emulator reports armed
    assert prog["ground_speed_mps"] > 0.5  # the thruster drives the plant
    assert any("autopilot armed" in t.text for t in gcs.state.texts)
    # the overrides come at the configured rate (20 Hz, from the sample timeline)
    a = stack.last_progress()
    time.sleep(3.0)
    b = stack.last_progress()
    assert a is not None and b is not None
    rate = (b["overrides"] - a["overrides"]) / (b["t_s"] - a["t_s"])
    assert rate == pytest.approx(CFG.links.autopilot.command_rate_hz, rel=0.1)


def test_sigterm_neutralises_then_restart_keeps_parameters_then_kill9_leaves_a_readable_log(
        stack: Stack, gcs: GcsClient) -> None:
    run1 = stack.tmp / f"app{stack.app_runs}"
    rc, took = stack.stop_app(signal.SIGTERM)
    print(f"SIGTERM to exit: {took:.3f} s")
    # exit 0 within the stop timeout the vehicle's systemd unit gives the app (after it, systemd SIGKILLs and
    # the tlog is cut); 1.8 s on a quiet machine, 3-5 s with the machine's 2 cores several times oversubscribed
    assert rc == 0 and took < unit_stop_timeout_s(), stack.app_log()[-2000:]
    # the SITL's progress line comes once a wall second: the first one after the exit (not the last one before
    # it, when the app stops in under a second) shows the outputs the app left; well inside the autopilot's
    # override timeout, so a trim here is the app's neutral command, not the timeout's
    stack.poll_sim()  # what it printed up to the exit
    seen = len(stack.sim_events)
    prog = None
    deadline = time.monotonic() + 5.0
    while prog is None and time.monotonic() < deadline:
        time.sleep(0.1)
        stack.poll_sim()
        prog = next((e for e in stack.sim_events[seen:] if e.get("event") == "progress"), None)
    assert prog is not None and prog["pwm"]["thruster"] == CFG.links.autopilot.thruster.pwm_trim
    c = read_tlog(run1 / "run.tlog", allow_truncated=False)  # pymavlink reads it to the end
    assert c.imu and c.commands and c.nav and not c.truncated
    # the restarted app keeps the parameter set over MAVLink, and comes up disarmed
    run2 = stack.start_app()
    stack.wait_app_up()
    gcs.poll(0.5)  # what the last run said is read and gone
    gcs.connect(timeout_s=60.0)
    assert gcs.param_get("HDG_KP") == pytest.approx(0.7)
    hb = gcs.wait_message("HEARTBEAT", 5.0)
    assert hb is not None and hb.custom_mode == MissionState.IDLE
    # and with the mission it held (kept beside the parameters), not flying it
    assert len(gcs.download_mission()) == 4 and not hb.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED
    time.sleep(3.0)
    killed_at = time.monotonic()
    stack.stop_app(signal.SIGKILL)
    c = read_tlog(run2 / "run.tlog")  # cut anywhere: read up to the cut
    assert c.imu, c.warnings
    last_t = c.imu[-1].t_s
    prog = stack.last_progress()
    assert prog is not None
    # the log holds the samples up to within about a second of the kill (flushed every second)
    lag = prog["t_s"] - (time.monotonic() - killed_at) - last_t
    assert lag < 1.6, (prog["t_s"], last_t)
    assert math.isfinite(last_t)


def test_the_run_folder_holds_config_params_and_log(stack: Stack) -> None:
    run = stack.tmp / "app1"
    for name in ("run.tlog", "config.json", "params.toml", "app.log"):
        assert (run / name).exists(), name
    assert Path(stack.param_file).exists()
