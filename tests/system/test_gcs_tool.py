"""``hrc-auv gcs`` (and its GcsClient) against a scripted fake vehicle over real UDP on 127.0.0.1.

The fake vehicle (tests/system/fake_vehicle.py) runs in its own process and sends to udpout:127.0.0.1:PORT
as the app does; the tool listens on udpin:127.0.0.1:PORT, its default form. The tool runs as a user runs
it once (a subprocess of ``python -m tools.cli``) and in-process (``tools.cli.main``) elsewhere, to keep the
file to a few seconds. The lead's end-to-end tests fly the same tool against the real app.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from app.mission_files import MissionPlan, item_to_params, read_mission, waypoint, write_mission
from drivers.vocab.messages import MissionItem
from tools.cli import main
from tools.gcs import CommandRefusedError, GcsClient, MissionUploadError, ParamRefusedError
from tools.gcs.client import mav
from tools.harness import free_udp_port

ROOT = Path(__file__).resolve().parents[2]
FAKE_VEHICLE = Path(__file__).with_name("fake_vehicle.py")
WAIT_S = 20.0  # upper bound for any one process on a loaded machine
FAST_HEARTBEAT = ("--heartbeat-hz", "4")  # the tool's first wait is for a heartbeat: keep it short here


class FakeVehicle:
    """The fake vehicle process, sending to a free port; ``link`` is the tool's side of it."""

    def __init__(self, *options: str) -> None:
        self.port = free_udp_port()
        self.link = f"udpin:127.0.0.1:{self.port}"
        self.proc = subprocess.Popen([sys.executable, str(FAKE_VEHICLE), "--link", f"udpout:127.0.0.1:{self.port}",
                                      *options], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()  # '' if it died: the assertion shows its stderr
        if "sending to" not in line:
            self.close()
            pytest.fail(f"fake vehicle did not start: {line!r} {self.proc.stderr.read() if self.proc.stderr else ''}")

    def close(self) -> dict[str, Any]:
        """Stop it (SIGTERM, then SIGKILL) and return the JSON summary of what it saw."""
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            out, _ = self.proc.communicate(timeout=5.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        lines = [ln for ln in (out or "").splitlines() if ln.startswith("{")]
        return json.loads(lines[-1]) if lines else {}


@pytest.fixture
def vehicle() -> Iterator[Callable[..., FakeVehicle]]:
    """Start fake vehicles with options; every one is stopped when the test ends, passed or failed."""
    started: list[FakeVehicle] = []

    def start(*options: str) -> FakeVehicle:
        v = FakeVehicle(*options)
        started.append(v)
        return v

    yield start
    for v in started:
        v.close()


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three waypoints, one of them 2 m deep, as QGC writes a .plan (null yaw included)."""
    path = tmp_path_factory.mktemp("gcs") / "three.plan"
    items = (waypoint(0, 23.1500, -82.3600), waypoint(1, 23.1510, -82.3600, 2.0), waypoint(2, 23.1510, -82.3590))
    write_mission(path, MissionPlan(items=tuple(dataclasses.replace(it, params=(0.0, 0.0, 0.0, math.nan))
                                                for it in items)))
    return path


def run_cli(*argv: str) -> subprocess.CompletedProcess[str]:
    """``hrc-auv`` as a user runs it, in its own process."""
    return subprocess.run([sys.executable, "-m", "tools.cli", *argv], cwd=ROOT, capture_output=True, text=True,
                          timeout=WAIT_S)


def same_items(a: list[MissionItem] | tuple[MissionItem, ...], b: list[MissionItem] | tuple[MissionItem, ...]) -> bool:
    """Items equal as MAVLink carries them, NaN (an unset yaw) equal to NaN."""
    def wire(it: MissionItem) -> tuple[Any, ...]:
        frame, p = item_to_params(it)
        return (it.command, frame, *("nan" if math.isnan(v) else round(v, 7) for v in p))

    return [wire(x) for x in a] == [wire(x) for x in b]


# --------------------------------------------------------------------------------------------------
# gcs fly
# --------------------------------------------------------------------------------------------------


def test_fly_reaches_every_item_and_prints_the_current(vehicle: Callable[..., FakeVehicle], plan_file: Path) -> None:
    # GIVEN a vehicle at its real 1 Hz heartbeat, the circle manoeuvre shortened by parameter
    v = vehicle()
    # WHEN the tool flies a three-item plan
    res = run_cli("gcs", "fly", str(plan_file), "--link", v.link, "--param", "CID_ENABLE=1",
                  "--param", "CID_DURATION_S=0.5")
    # THEN it exits 0 having printed the echoes, each item reached, the transitions and the current
    assert res.returncode == 0, res.stdout + res.stderr
    out = res.stdout
    assert "param CID_ENABLE = 1 (echoed)" in out and "param CID_DURATION_S = 0.5 (echoed)" in out
    for seq in range(3):
        assert f"item {seq} reached ({seq + 1}/3)" in out
    assert "ARMED -> CURRENT_ID: mission start: circle manoeuvre" in out  # a long STATUSTEXT, in chunks
    assert "RUNNING -> COMPLETE" in out
    assert "current 0.20 m/s towards 060 deg" in out
    assert out.splitlines()[-1].startswith("OK: mission COMPLETE, all 3 items reached")
    seen = v.close()
    assert seen["rerequests"] == 1  # item 1 was asked for twice and answered twice
    assert seen["mission_lat_deg"] == pytest.approx([23.15, 23.151, 23.151])
    assert seen["gcs_heartbeats"] >= 1  # the tool shows itself as a ground station (GCS failsafe)


def test_fly_json_summary(vehicle: Callable[..., FakeVehicle], plan_file: Path,
                          capsys: pytest.CaptureFixture[str]) -> None:
    v = vehicle(*FAST_HEARTBEAT)
    rc = main(["gcs", "fly", str(plan_file), "--link", v.link, "--json"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    summary = json.loads(cap.out)  # stdout holds the JSON alone; progress went to stderr
    assert "item 2 reached (3/3)" in cap.err
    assert summary["ok"] is True and summary["final_state"] == "COMPLETE"
    assert [r["seq"] for r in summary["items_reached"]] == [0, 1, 2] and summary["not_reached"] == []
    times = [r["t_s"] for r in summary["items_reached"]]
    assert times == sorted(times) and times[0] >= 0.0
    assert summary["current"]["speed_mps"] == pytest.approx(0.2, abs=1e-3)
    assert summary["current"]["north_mps"] == pytest.approx(0.1, abs=1e-3)
    assert summary["current"]["dir_deg"] == pytest.approx(60.0, abs=0.5)
    assert any("COMPLETE" in t["text"] for t in summary["statustexts"])


def test_fly_exits_1_when_the_vehicle_aborts(vehicle: Callable[..., FakeVehicle], plan_file: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    v = vehicle(*FAST_HEARTBEAT, "--abort-at-item", "1")
    rc = main(["gcs", "fly", str(plan_file), "--link", v.link])
    cap = capsys.readouterr()
    assert rc == 1
    assert "item 0 reached (1/3)" in cap.out and "item 1 reached" not in cap.out
    assert "FAILED: the vehicle aborted the mission: RUNNING -> ABORT: depth 12 m beyond DEPTH_MAX_M 10" in cap.err


def test_fly_exits_1_when_an_item_is_missed(vehicle: Callable[..., FakeVehicle], plan_file: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    """GIVEN a vehicle that passes item 1 outside its radius (the text, then its MISSION_ITEM_REACHED, as
    ArduPilot does) WHEN flown THEN the mission completes but the tool exits 1 naming the missed item."""
    v = vehicle(*FAST_HEARTBEAT, "--missed-at-item", "1")
    rc = main(["gcs", "fly", str(plan_file), "--link", v.link, "--json"])
    cap = capsys.readouterr()
    assert rc == 1
    summary = json.loads(cap.out)
    assert summary["ok"] is False and summary["final_state"] == "COMPLETE" and summary["not_reached"] == [1]
    assert "items [1] were missed" in summary["reason"]


def test_fly_exits_1_when_the_link_is_lost(vehicle: Callable[..., FakeVehicle], plan_file: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    v = vehicle(*FAST_HEARTBEAT, "--silent-at-item", "1")
    rc = main(["gcs", "fly", str(plan_file), "--link", v.link, "--link-timeout-s", "1"])
    cap = capsys.readouterr()
    assert rc == 1
    assert "FAILED: link lost: no HEARTBEAT for" in cap.err
    assert "items reached: 1/3" in cap.out


def test_fly_exits_1_on_timeout(vehicle: Callable[..., FakeVehicle], plan_file: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:
    v = vehicle(*FAST_HEARTBEAT)
    rc = main(["gcs", "fly", str(plan_file), "--link", v.link, "--param", "CID_ENABLE=1", "--timeout-s", "1.5"])
    cap = capsys.readouterr()
    assert rc == 1
    assert "FAILED: timeout: 1.5 s after the start, 0 of 3 items reached, the vehicle CURRENT_ID" in cap.err


def test_fly_refuses_a_plan_with_latitude_91_naming_the_result_code(tmp_path: Path, plan_file: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "lat91.plan"
    bad.write_text(plan_file.read_text().replace("23.151", "91.0", 1))
    rc = main(["gcs", "fly", str(bad), "--link", "udpin:127.0.0.1:9"])
    err = capsys.readouterr().err
    assert rc == 2  # refused before anything was sent
    assert "lat91.plan" in err and "MAV_MISSION_INVALID_PARAM5_X" in err and "latitude 91" in err


@pytest.mark.parametrize("content, words", [
    (None, "mission file not found"),
    ('{"fileType": "Plan", "mission": {"items": [', "not valid JSON"),
    ("QGC WPL 110\n0\t1\t0\t16\n", "12 are expected"),
])
def test_fly_refuses_a_bad_plan_file_naming_it(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                               content: str | None, words: str) -> None:
    path = tmp_path / "broken.plan"
    if content is not None:
        path.write_text(content)
    assert main(["gcs", "fly", str(path)]) == 2
    err = capsys.readouterr().err
    assert "broken.plan" in err and words in err


@pytest.mark.parametrize("option, words", [
    ("HDG_KP", "expected NAME=VALUE"), ("HDG_KP=fast", "is not a number"), ("HDG_KP=nan", "finite"),
    ("A_NAME_LONGER_THAN_16=1", "at most 16"),
])
def test_fly_refuses_a_bad_param_option(plan_file: Path, capsys: pytest.CaptureFixture[str], option: str,
                                        words: str) -> None:
    assert main(["gcs", "fly", str(plan_file), "--param", option]) == 2
    assert words in capsys.readouterr().err


def test_a_bad_link_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["gcs", "params", "--link", "udpin:127.0.0.1"]) == 2
    assert "--link" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------------
# gcs params
# --------------------------------------------------------------------------------------------------


def test_params_lists_sets_and_reports_a_refusal(vehicle: Callable[..., FakeVehicle],
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    v = vehicle(*FAST_HEARTBEAT)
    # the whole table, id and value
    assert main(["gcs", "params", "--link", v.link]) == 0
    table = dict(ln.split() for ln in capsys.readouterr().out.splitlines())
    assert len(table) == 12 and table["HDG_RATE_DPS"] == "0.8" and table["CID_DURATION_S"] == "1800"
    # an in-range value: echoed
    assert main(["gcs", "params", "--link", v.link, "--set", "HDG_KP=0.6"]) == 0
    assert capsys.readouterr().out.strip() == "HDG_KP = 0.6 (echoed)"
    # out of range: exit 1 with the vehicle's reason, the old value kept
    assert main(["gcs", "params", "--link", v.link, "--set", "HDG_RATE_DPS=9", "--json"]) == 1
    cap = capsys.readouterr()
    assert "HDG_RATE_DPS = 9 refused by the vehicle (it kept 0.8)" in cap.err
    assert "HDG_RATE_DPS 9 refused: allowed [0.05, 4]" in cap.err
    result = json.loads(cap.out)["set"][0]
    assert result["ok"] is False and result["value"] == pytest.approx(0.8)
    assert v.close()["params"]["HDG_RATE_DPS"] == pytest.approx(0.8)


# --------------------------------------------------------------------------------------------------
# gcs watch
# --------------------------------------------------------------------------------------------------


def test_watch_prints_a_status_line_per_second(vehicle: Callable[..., FakeVehicle], plan_file: Path,
                                               capsys: pytest.CaptureFixture[str],
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    v = vehicle(*FAST_HEARTBEAT)
    with GcsClient(v.link) as c:  # give it a mission, so there is an item and a position to show
        c.connect(WAIT_S)
        c.upload_mission(read_mission(plan_file).items)
    res = run_cli("gcs", "watch", "--link", v.link, "--duration-s", "2")
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert 2 <= len(lines) <= 4 and "\r" not in res.stdout  # not a terminal: whole lines
    assert all("IDLE" in ln and "disarmed" in ln and "STANDBY" in ln for ln in lines)
    assert "item 0/3" in lines[-1] and "23.150000 -82.360000" in lines[-1] and "depth  0.0 m" in lines[-1]
    assert "current not estimated yet" in lines[-1]
    # on a terminal: one line rewritten in place
    monkeypatch.setattr(sys.stdout, "isatty", lambda: True)
    assert main(["gcs", "watch", "--link", v.link, "--duration-s", "1"]) == 0
    out = capsys.readouterr().out
    assert out.count("\r") >= 3 and out.count("\n") == 1 and out.endswith("\n")


# --------------------------------------------------------------------------------------------------
# GcsClient, the library the tool is made of
# --------------------------------------------------------------------------------------------------


def test_a_client_that_polls_before_it_connects_still_learns_the_vehicle(
        vehicle: Callable[..., FakeVehicle]) -> None:
    """A watcher polls and tries ``connect`` in turn (tools/harness/sitl.py, tools/harness/soak.py): the vehicle's first
    HEARTBEAT may come in during a poll. It used to be read and dropped there, unobserved; at 1 Hz a watcher's
    loop could miss every one of a run's heartbeats (seen: a SITL fault test under load, state ``?``)."""
    v = vehicle(*FAST_HEARTBEAT)
    with GcsClient(v.link) as c:
        assert c.state.sysid is None
        deadline = time.monotonic() + WAIT_S
        while c.state.sysid is None and time.monotonic() < deadline:
            c.poll(0.3)  # never connect(): polling alone meets the vehicle
        assert c.state.sysid == 1
        assert c.state.heartbeats >= 1 and c.state.mission_state is not None
        assert c.state.mission_state.name == "IDLE"
        assert c.connect(WAIT_S) == 1  # connect() on a vehicle met by polling: the same vehicle, at once
    v.close()


def test_client_mission_round_trip_refusal_and_commands(vehicle: Callable[..., FakeVehicle], plan_file: Path) -> None:
    v = vehicle(*FAST_HEARTBEAT, "--lose-first-param-set", "--lose-first-command")
    items = read_mission(plan_file).items
    with GcsClient(v.link, timeout_s=0.3) as c:
        assert c.connect(WAIT_S) == 1
        # lost requests are resent until the answer comes
        assert c.param_set("WP_RADIUS_M", 7.5) == 7.5
        assert c.command_long(mav.MAV_CMD_DO_SET_SERVO, [1, 1500]) == mav.MAV_RESULT_UNSUPPORTED
        # an upload (item 1 re-requested) comes back equal
        c.upload_mission(items)
        assert same_items(c.download_mission(), items)
        # a latitude of 91 deg: refused with its code and the vehicle's words, the mission before kept
        bad = [items[0], dataclasses.replace(items[1], lat_deg=91.0), items[2]]
        with pytest.raises(MissionUploadError) as refused:
            c.upload_mission(bad)
        assert refused.value.result_name == "MAV_MISSION_INVALID_PARAM5_X"
        assert "item 1: latitude 91 outside [-90, 90]" in str(refused.value)
        assert same_items(c.download_mission(), items)
        # a start before arming is refused with the reason; armed, it is accepted
        with pytest.raises(CommandRefusedError, match=r"MAV_RESULT_DENIED.*arm first"):
            c.start_mission()
        with pytest.raises(ParamRefusedError, match=r"allowed \[0.05, 4\]"):
            c.param_set("HDG_RATE_DPS", 0.01)
        c.arm()
        c.start_mission()
        c.poll(0.5)
        assert c.state.armed and c.state.mission_state is not None
        assert c.state.mission_state.name in ("RUNNING", "COMPLETE")
        assert c.param_get("WP_RADIUS_M") == 7.5
        c.clear_mission()
        assert c.download_mission() == []
    seen = v.close()
    assert seen["lost"] == ["PARAM_SET", "COMMAND_LONG"]
    assert seen["uploads_accepted"] == 1 and seen["uploads_refused"] == 1
