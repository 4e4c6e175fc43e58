"""``hrc-auv doctor`` against the SITL (``python -m sim.sitl --speed 1``: the MTi and the GPS on real ptys, the
autopilot emulator on UDP 127.0.0.1), as a process, the way a field engineer runs it: every row OK and exit
0 against a well set-up vehicle; against an autopilot emulator started with SERVO3_FUNCTION = 0 and
RC_OVERRIDE_TIME = -1 (``--autopilot-param``) exactly those two rows FAIL, the fixes named, exit 1.

Both SITLs and both doctors run side by side (the test's wall time is one SITL start and one doctor); every
process is stopped and reaped by ``Stack``, whatever happens.
"""

from __future__ import annotations

import json
import re
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest

from tests.system.stack import READY_TIMEOUT_S, ROOT, Stack, hrc
from tools.preflight import CLOCK_TOLERANCE_S

pytestmark = pytest.mark.slow(s=15)

LEAD_S = 6.0  # from the SITL's start to its clock's (ready, then the doctor configures the MTi): its GPS UTC then
DOCTOR_TIMEOUT_S = 40.0  # the doctor bounds itself to 15 s; the rest is the interpreter's start on a loaded machine


def sitl_clock_profile(tmp: Path, t0_wall: float) -> Path:
    """The simulated receiver's UTC at the SITL's t = 0 set to the wall clock then, so the doctor's clock row
    (no NTP in a container: the system clock against the GPS's UTC) compares like a real receiver."""
    p = tmp / "sim_clock.toml"
    p.write_text(f"[sensors.gps]\nutc_start_s = {t0_wall % 86400.0:.3f}\n")
    return p


def doctor_profile(tmp: Path) -> Path:
    p = tmp / "doctor.toml"
    p.write_text(f'[log]\nruns_dir = "{tmp / "runs"}"\nmax_total_mib = 64.0\n')
    return p


def doctor_argv(st: Stack, *extra: str) -> list[str]:
    return hrc("doctor", "--profile", "sitl", "--profile", str(doctor_profile(st.tmp)),
               "--mti", f"serial:{st.links / 'mti'}:115200", "--gps", f"serial:{st.links / 'gps'}:4800",
               "--autopilot", f"udpout:127.0.0.1:{st.ap_port}", "--gcs", f"udpout:127.0.0.1:{st.gcs_port}",
               "--param-file", str(st.tmp / "params.toml"), *extra)


def test_doctor_green_and_a_misconfigured_autopilot(tmp_path: Path) -> None:
    t_start = time.time()
    good_dir, bad_dir = tmp_path / "good", tmp_path / "bad"
    for d in (good_dir, bad_dir):
        d.mkdir()
    sim = ["--speed", "1", "--no-mission", "--profile", "sitl"]
    good = Stack(good_dir, sim_args=[*sim, "--profile", str(sitl_clock_profile(good_dir, t_start + LEAD_S))])
    bad = Stack(bad_dir, sim_args=[*sim, "--profile", str(sitl_clock_profile(bad_dir, t_start + LEAD_S)),
                                   "--autopilot-param", "SERVO3_FUNCTION=0", "--autopilot-param",
                                   "RC_OVERRIDE_TIME=-1"])
    with good, bad:
        for st in (good, bad):
            st.spawn_sitl()
        for st in (good, bad):
            st.wait_sim_event("ready", READY_TIMEOUT_S)
        time.sleep(max(0.0, t_start + LEAD_S - 1.0 - time.time()))  # ~1 s: the doctor's start to the MTi's
        procs = [subprocess.Popen(doctor_argv(good, "--json"), cwd=ROOT, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True),
                 subprocess.Popen(doctor_argv(bad), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True)]
        try:
            (g_out, g_err), (b_out, b_err) = (p.communicate(timeout=DOCTOR_TIMEOUT_S) for p in procs)
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
        # when the good SITL's clock (and its receiver's UTC) started, against when its profile said: a SITL or a
        # doctor slow to start on a loaded machine starts it late (the simulated clock then keeps the wall's pace)
        late = []
        for st in (good, bad):
            prog = st.last_progress()
            late.append(0.0 if prog is None else time.time() - float(prog["t_s"]) - (t_start + LEAD_S))
        late_s = late[0]

    # a well set-up vehicle: every row OK, exit 0
    assert procs[0].returncode == 0, g_out + g_err
    report: dict[str, Any] = json.loads(g_out)
    rows = {r["check"]: r for r in report["rows"]}
    not_ok = [r["check"] for r in report["rows"] if r["status"] != "OK"]
    if abs(late_s) < CLOCK_TOLERANCE_S - 4.0:
        assert not_ok == [], report["rows"]
    else:  # the simulated receiver's UTC is off by that lateness: the doctor must measure it
        assert not_ok in ([], ["clock"]), report["rows"]
    m = re.search(r"system clock ([0-9.]+) s (ahead of|behind) GPS UTC", rows["clock"]["value"])
    assert m is not None, rows["clock"]
    offset_s = float(m.group(1)) * (1.0 if m.group(2) == "ahead of" else -1.0)
    assert abs(offset_s - late_s) < 3.0, (offset_s, late_s)
    for check in ("app not running", "MTi found", "MTi configured", "MTi rate", "MTi status", "GPS sentences",
                  "GPS fix", "GPS rate", "autopilot heartbeat", "autopilot firmware", "autopilot armed",
                  "servo thruster (SERVO3)", "servo rudder (SERVO1)", "servo stern_plane (SERVO2)",
                  "RC_OVERRIDE_TIME", "autopilot GCS sysid", "ground stations", "ground-station identity", "clock",
                  "log folder"):
        assert check in rows, (check, list(rows))
    assert "MTi-300" in rows["MTi configured"]["value"]
    assert rows["MTi rate"]["value"].startswith("100.0 Hz on its clock"), rows["MTi rate"]
    assert "0 lost" in rows["MTi rate"]["value"]
    assert "self-test passed, filter valid" in rows["MTi status"]["value"]
    assert rows["GPS rate"]["value"].startswith("1.00 Hz")
    assert "SERVO3_FUNCTION = 53 (RCIN3)" in rows["servo thruster (SERVO3)"]["value"]
    assert "MAV_AUTOPILOT_ARDUPILOTMEGA" in rows["autopilot firmware"]["value"]
    assert rows["autopilot armed"]["value"] == "disarmed"
    assert "sysids 255, 245" in rows["ground stations"]["value"]
    assert report["elapsed_s"] < 15.0  # the doctor's own bound (TOTAL_TIMEOUT_S): a check that hung would show

    # the autopilot set up wrong: those two rows FAIL with the fix in words, the rest stay OK, exit 1
    assert procs[1].returncode == 1, b_out + b_err
    lines = b_out.splitlines()
    failing = [ln for ln in lines if "  FAIL  " in ln]
    assert len(failing) == 2, b_out
    assert failing[0].startswith("servo thruster (SERVO3)") and "SERVO3_FUNCTION = 0 (Disabled)" in failing[0]
    assert failing[1].startswith("RC_OVERRIDE_TIME") and "never time out" in failing[1]
    fixes = [lines[lines.index(f) + 1] for f in failing]
    assert "-> set SERVO3_FUNCTION = 53 (RCIN3)" in fixes[0], b_out
    assert "-> set RC_OVERRIDE_TIME = 3 (s)" in fixes[1], b_out
    assert any(ln.startswith("servo rudder (SERVO1)") and "  OK  " in ln for ln in lines), b_out
    clock_warn = any(ln.startswith("clock") and "  WARN  " in ln for ln in lines)
    assert not clock_warn or abs(late[1]) >= CLOCK_TOLERANCE_S - 4.0, (late[1], b_out)  # only a late SITL's
    assert f"2 FAIL, {int(clock_warn)} WARN: not ready" in b_out
