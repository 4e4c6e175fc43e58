"""``hrc-auv soak`` at a small size (docs/soak-fuzz.md): GIVEN the SITL and the app in lockstep for 72 simulated
seconds (a 30 s circle manoeuvre, then the box), WHEN the soak tool flies it, THEN its table and soak.json carry
every figure (covariance per strategy, RSS, latency windows, timeouts, bus drops, tlog, navigation error), its
checks pass on a healthy run, each check fails when its figure is bad, and no process is left behind.
``make soak`` is the full 10 h.
"""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from app.config import load_config
from app.services.nav import TICK_CPU_READ_S
from drivers.mavlink_extra import mavlink as mav2
from drivers.tlog import TlogWriter
from drivers.vocab.messages import NavEstimate, NavHealth
from tests.system.stack import ROOT, hrc
from tools.harness.soak import (
    SoakOptions,
    _tlog_chunks,
    checks,
    memory_figures,
    rss_kib,
    scan_nav_health,
    soak_plan,
    table,
)

pytestmark = pytest.mark.slow(s=25)  # one short lockstep run and its checks
HOURS = 0.02  # 72 s simulated: about 6 s of flying at lockstep speed, the rest is the two processes starting


def _args(**kw: Any) -> SoakOptions:
    # the limits the short run is flown with (below): a good run is judged by them; under make test's load the
    # last window's p99 has come out above 1.5 times the first's (a failed landing), so 1.5 is only used to
    # show that the latency check fails
    base = {"strategies": "mains,baseline", "max_rss_mib_per_h": 1e9, "max_latency_ratio": 100.0}
    return SoakOptions(**{**base, **kw})


@pytest.fixture(scope="module")
def soaked(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    out = tmp_path_factory.mktemp("soak")
    # the RSS and latency limits off: over a minute the app's heap is still settling, and make test's other
    # worker shares the two cores (both are checked on the 10 h run; their failing is checked below). RSS every
    # 0.1 wall s: the fitted window is the ~30 simulated s after the set-up, a second or two of wall time in
    # lockstep, and at 0.5 s it held only 2 samples once (three test suites at once on the two cores)
    cmd = hrc("soak", "--hours", str(HOURS), "--param", "CID_DURATION_S=30", "--sample-s", "0.1",
              "--warmup-min", "0.2", "--max-rss-mib-per-h", "1e9", "--max-latency-ratio", "100", "--out", str(out))
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=180)
    return out, proc


def test_a_short_soak_prints_its_table_and_passes(soaked: tuple[Path, subprocess.CompletedProcess[str]]) -> None:
    out, proc = soaked
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    for row in ("covariance mains", "covariance baseline", "app RSS", "latency first window", "latency slope",
                "bus drops 0", "timeouts 0", "nav error", "app longest step", "PASSED"):
        assert row in proc.stdout, row
    info = json.loads((out / "soak.json").read_text())
    assert info["passed"] and info["stopped_by"] == "duration"
    assert info["sim_time_s"] == pytest.approx(HOURS * 3600.0, abs=0.02)
    assert info["mission"]["final_state"] == "RUNNING"  # the circle flown, the box begun, never aborted
    for name in ("mains", "baseline"):
        c = info["covariance"]["strategies"][name]
        # every sample after navigation started has its estimate, Cholesky-tested (spd_check_every 1)
        assert c["estimates"] > 0.9 * HOURS * 3600.0 * 100 and c["repairs"] == 0 and c["bad_std"] == 0
    mem = info["memory"]
    assert mem["samples"] >= 3 and 20.0 < mem["start_mib"] < 2000.0 and math.isfinite(mem["slope_mib_per_h"])
    # the RSS is measured after the set-up: the 30 s circle and the filters' restart (RUNNING at 31 s, seen
    # by the watcher within a position report's and a heartbeat's period of wall time, a few simulated s),
    # then the warm-up (12 s asked, capped at a fifth of the time left)
    assert 25.0 <= mem["setup_end_s"] < 50.0
    assert mem["from_s"] == pytest.approx(mem["setup_end_s"] + min(12.0, (HOURS * 3600.0 - mem["setup_end_s"]) / 5))
    assert min(r["sim_s"] for r in info["samples"]["rss"] if r["sim_s"] >= mem["from_s"]) >= mem["from_s"]
    lat = info["latency"]
    assert lat["windows"] and lat["first"]["n"] > 0 and 0 < lat["first"]["p50_ms"] <= lat["first"]["p99_ms"]
    assert info["answer_timeouts"] == 0 and info["app"]["bus_drops"] == 0 and info["tlog_mib"] > 0
    # the longest step is placed on the mission's timeline, its send's share of it said
    app = info["app"]
    assert 0.0 <= app["tick_max_at_s"] <= HOURS * 3600.0 and app["tick_max_state"]
    assert 0.0 <= app["tick_max_send_ms"] <= app["tick_max_ms"] and app["ticks_long"] >= 0
    # its CPU beside its wall time (read only past the read threshold: None under it), never more than the wall
    cpu = app["tick_max_cpu_ms"]
    assert (cpu is None and app["tick_max_ms"] <= 1e3 * TICK_CPU_READ_S + 1e-3) or 0.0 <= cpu <= app["tick_max_ms"]
    assert app["tick_cpu_max_ms"] >= 0.0 and ", CPU " in proc.stdout and "most CPU in a step" in proc.stdout
    assert info["nav_error_m"]["final"] < 30.0
    assert len(info["samples"]["rss"]) >= mem["samples"]


def test_each_check_fails_when_its_figure_is_bad(soaked: tuple[Path, subprocess.CompletedProcess[str]]) -> None:
    out, _ = soaked
    good = json.loads((out / "soak.json").read_text())
    assert all(c["ok"] for c in checks(_args(), good))

    def failed(info: dict[str, Any], **kw: Any) -> set[str]:
        return {c["check"] for c in checks(_args(**kw), info) if not c["ok"]}

    bad = copy.deepcopy(good)
    bad["covariance"]["strategies"]["mains"]["repairs"] = 1
    bad["answer_timeouts"] = 2
    bad["app"]["bus_drops"] = 1
    bad["mission"]["states_seen"].append("ABORT")
    assert failed(bad) == {"mains: covariance repairs", "answer timeouts", "bus drops",
                           "mission flying at the end, never aborted"}
    assert failed(good, max_rss_mib_per_h=good["memory"]["slope_mib_per_h"] - 1.0) == {"app RSS slope, MiB per sim h"}
    slow = copy.deepcopy(good)
    slow["latency"]["last"]["p99_ms"] = 2.0 * slow["latency"]["first"]["p99_ms"] + 2.0
    assert failed(slow, max_latency_ratio=1.5) == {"latency p99, last window vs first"}
    bad["checks"], bad["passed"] = checks(_args(), bad), False
    assert "FAIL  mains: covariance repairs: 1" in table(bad) and table(bad).endswith("FAILED")


def test_the_tlog_pass_counts_a_repair_and_a_bad_std(tmp_path: Path) -> None:
    # GIVEN a log of two strategies, one estimate flagged COVARIANCE_RESET and one with a NaN std
    path = tmp_path / "run.tlog"

    def est(t: float, name: str, health: int = 0, std: float = 1.0) -> NavEstimate:
        return NavEstimate(t_s=t, strategy=name, north_m=1.0, east_m=2.0, heading_rad=0.1, u_mps=1.5, v_mps=0.0,
                           r_radps=0.0, current_speed_mps=0.2, current_dir_rad=1.7, std_north_m=std, std_east_m=std,
                           health=health)

    with TlogWriter(path) as w:
        for k in range(50):
            t = 0.01 * k
            w.write_nav(est(t, "mains", NavHealth.COVARIANCE_RESET if k == 7 else 0), full=False)
            w.write_nav(est(t, "baseline", std=math.nan if k == 9 else 0.5 + 0.01 * k), full=False)
    # WHEN it is scanned THEN the repair and the bad value are found, on their strategies
    s = scan_nav_health(path)["strategies"]
    assert s["mains"] == {"estimates": 50, "repairs": 1, "bad_std": 0, "std_min_m": 1.0, "std_max_m": 1.0}
    assert s["baseline"]["estimates"] == 50 and s["baseline"]["repairs"] == 0 and s["baseline"]["bad_std"] == 2
    assert s["baseline"]["std_min_m"] == pytest.approx(0.5) and s["baseline"]["std_max_m"] == pytest.approx(0.99)


def test_the_soak_plan_outlasts_the_hours_asked() -> None:
    cfg = load_config()
    plan = soak_plan(10.0, cfg)
    # 1.9 m/s through the water and 0.2 m/s of current: at most 2.1 m/s over ground, 75.6 km in 10 h
    legs = len(plan.items) - 1
    assert legs * 3200.0 / 4 > 10 * 3600 * 2.1 and len(plan.items) < 1000  # the upload limit of the GCS face


# a stand-in for the app: its memory grows once at its set-up (40 MiB, written so that it is resident), then
# stays (healthy) or grows by 256 KiB every 50 ms (a leak); it says when the set-up is over
CHILD = """
import sys, time
time.sleep(0.5)
keep = [b"\\x01" * (40 << 20)]
print("set up", flush=True)
end = time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    if sys.argv[1] == "leak":
        keep.append(b"\\x01" * (256 << 10))
    time.sleep(0.05)
print("done", flush=True)  # then killed: what it frees on its way out is not its memory in the run
time.sleep(60)
"""
SIM_PER_WALL = 600.0  # the stand-ins' "simulated" seconds per wall second: 3 s of wall are half an hour
RUN_WALL_S = 3.0


def _rss_series(kinds: tuple[str, ...]) -> dict[str, tuple[list[tuple[float, float, float, float]], float]]:
    """Each stand-in's RSS samples as the soak keeps them (wall s, sim s, KiB, KiB) from its start, with the soak's
    own rss_kib every 50 ms, and its set-up's end (sim s)."""
    t0 = time.monotonic()
    procs = {k: subprocess.Popen([sys.executable, "-c", CHILD, k, str(RUN_WALL_S)], stdout=subprocess.PIPE,
                                 text=True) for k in kinds}
    setup: dict[str, float] = {}
    done: set[str] = set()

    def said(k: str, p: subprocess.Popen[str]) -> None:
        assert p.stdout is not None
        if p.stdout.readline().strip() == "set up":  # written after the set-up's allocation
            setup[k] = (time.monotonic() - t0) * SIM_PER_WALL
        if p.stdout.readline().strip() == "done":
            done.add(k)

    readers = [threading.Thread(target=said, args=kp, daemon=True) for kp in procs.items()]
    for r in readers:
        r.start()
    try:
        rss: dict[str, list[tuple[float, float, float, float]]] = {k: [] for k in kinds}
        while len(done) < len(kinds) and all(p.poll() is None for p in procs.values()) \
                and time.monotonic() - t0 < RUN_WALL_S + 30.0:
            now = time.monotonic()
            for k, p in procs.items():
                kib = rss_kib(p.pid)
                if math.isfinite(kib) and k not in done:
                    rss[k].append((now, (now - t0) * SIM_PER_WALL, kib, kib))
            time.sleep(0.05)
        assert set(setup) == set(kinds) and done == set(kinds), (setup, done)
        return {k: (rss[k], setup[k]) for k in kinds}
    finally:
        for p in procs.values():
            p.kill()
            p.wait()
        for r in readers:
            r.join(timeout=5.0)


def test_the_rss_check_passes_a_set_up_and_fails_a_real_leak(
        soaked: tuple[Path, subprocess.CompletedProcess[str]]) -> None:
    # GIVEN two processes that grow by 40 MiB at their set-up, one of them leaking 5 MiB per wall second after it
    out, _ = soaked
    good = json.loads((out / "soak.json").read_text())
    series = _rss_series(("healthy", "leak"))
    duration_s = RUN_WALL_S * SIM_PER_WALL

    def judged(kind: str, after_setup: bool) -> tuple[dict[str, Any], set[str]]:
        rss, setup_s = series[kind]
        mem = memory_figures(rss, setup_s if after_setup else None, duration_s, warmup_min=0.0)
        info = {**good, "memory": mem}
        return mem, {c["check"] for c in checks(_args(max_rss_mib_per_h=1.0), info) if not c["ok"]}

    # WHEN the soak's memory figures and checks judge them (1 MiB per simulated hour, the soak's default)
    healthy, failed_healthy = judged("healthy", after_setup=True)
    leak, failed_leak = judged("leak", after_setup=True)
    from_start, failed_from_start = judged("healthy", after_setup=False)
    # THEN the healthy one passes: measured after its set-up it does not grow
    assert healthy["samples"] >= 10 and failed_healthy == set(), healthy
    assert abs(healthy["slope_mib_per_h"]) <= 1.0
    # the leak fails, at about the rate it leaks (5 MiB per wall s is 30 MiB per "simulated" hour)
    assert failed_leak == {"app RSS slope, MiB per sim h"}, leak
    assert 10.0 < leak["slope_mib_per_h"] < 60.0 and leak["growth_mib"] > 5.0
    # and the set-up's own growth is why the window starts after it: measured from the start, the healthy
    # process's 40 MiB would fail it too
    assert failed_from_start == {"app RSS slope, MiB per sim h"} and from_start["slope_mib_per_h"] > 10.0


def test_the_tlog_pass_in_chunks_loses_no_record_where_a_chunk_cuts_one(tmp_path: Path) -> None:
    # GIVEN a log of nav records, scanned in chunks that cut records at every kind of place (inside the time,
    # the header, the payload)
    path = tmp_path / "run.tlog"
    with TlogWriter(path) as w:
        for k in range(200):
            w.write_nav(NavEstimate(t_s=0.01 * k, strategy="mains", north_m=1.0, east_m=2.0, heading_rad=0.1,
                                    u_mps=1.5, v_mps=0.0, r_radps=0.0, current_speed_mps=0.2, current_dir_rad=1.7,
                                    std_north_m=1.0, std_east_m=1.0), full=False)
    size = path.stat().st_size
    for chunk in range(97, 160):
        # THEN every byte is in a record once, and every record is read once, whatever the cut
        scans = list(_tlog_chunks(path, chunk_bytes=chunk))
        assert sum(int((s.end - s.start).sum()) for s in scans) == size, chunk
        assert sum(len(s.rows_of(mav2.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY)) for s in scans) == 200, chunk
