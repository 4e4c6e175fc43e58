"""``hrc-auv doctor`` with the app running on the vehicle's ports (the SITL at real time, the app flying nothing but
its 100 Hz AHRS stream): the app is named and its CPU, sampled from /proc over a few seconds, is reported against
the budget; ``app_cpu_row`` says OK within the budget and WARN, with the fix in words, over it."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest

from tests.system.stack import READY_TIMEOUT_S, ROOT, Stack
from tests.system.test_doctor import DOCTOR_TIMEOUT_S, doctor_argv
from tools.preflight import APP_CPU_BUDGET_PCT, OK, WARN, app_cpu_row

pytestmark = pytest.mark.slow(s=20)


def test_the_doctor_reports_the_running_apps_cpu(tmp_path: Path) -> None:
    with Stack(tmp_path, sim_args=["--speed", "1", "--no-mission", "--profile", "sitl"]) as st:
        st.spawn_sitl()
        st.start_app()
        st.wait_sim_event("ready", READY_TIMEOUT_S)
        st.wait_app_up()
        st.wait_sim_event("progress", 60.0)  # the SITL's clock runs: the app steps at 100 Hz
        assert st.app is not None
        p = subprocess.run(doctor_argv(st, "--json"), cwd=ROOT, capture_output=True, text=True,
                           timeout=DOCTOR_TIMEOUT_S, check=False)
    assert p.returncode == 1, p.stdout + p.stderr  # the app holds the ports: not ready for the doctor's checks
    rows = {r["check"]: r for r in json.loads(p.stdout)["rows"]}
    assert rows["app not running"]["status"] == "FAIL" and f"pid {st.app.pid}" in rows["app not running"]["value"]
    cpu = rows["app CPU"]
    m = re.match(rf"pid {st.app.pid}: ([0-9.]+) % of one core over ([0-9.]+) s", cpu["value"])
    assert m is not None, cpu
    assert float(m.group(1)) > 0.0 and float(m.group(2)) >= 2.9, cpu
    assert cpu["status"] in (OK, WARN)  # how much depends on the machine and its load


def test_the_cpu_row_against_the_budget() -> None:
    ok = app_cpu_row(42, cpu_s=0.06, wall_s=3.0)
    assert ok.status == OK and ok.value.startswith("pid 42: 2.0 % of one core over 3.0 s") and not ok.fix
    over = app_cpu_row(42, cpu_s=0.3, wall_s=3.0)
    assert over.status == WARN and over.value.startswith("pid 42: 10.0 %") and "hrc-auv bench app" in over.fix
    assert f"budget {APP_CPU_BUDGET_PCT:g} %" in over.value
