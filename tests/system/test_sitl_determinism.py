"""Lockstep determinism under load: ``hrc-auv sitl --speed max`` flown with the machine busy.

GIVEN one core-bound busy loop per core for the whole test, two lockstep flights of one seed flown side by
side (each the other's load too), one of them with its app stopped (SIGSTOP) for longer than the SITL's old
2 s answer timeout, THEN both write the same nav.csv, byte for byte, and both summaries say reproducible.
GIVEN a tiny answer timeout and the app stopped, THEN the timeout is taken, and said: a WARNING in the
printed summary, ``reproducible: false`` with the count and the simulated times in summary.json.
Every process started here (busy loops, runs) is killed in ``finally``; the runs' own children go with them
(``tools.harness`` stops them, and they die with their parent).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.system.stack import ROOT, hrc
from tools.harness import free_udp_port

pytestmark = pytest.mark.slow(s=120)  # three lockstep flights under a busy machine
PLAN = Path(__file__).resolve().parents[1] / "data" / "short.plan"  # two legs at the surface
SEED = 5
DURATION_S = 120.0  # simulated s: the start, the first leg, GPS fixes throughout
STOP_APP_S = 2.5  # wall s the app is stopped: longer than the 2 s the SITL used to wait for an answer
RUN_TIMEOUT_S = 600.0  # wall s for one flight on a loaded two-core machine (the app's start-up is most of it)


@contextlib.contextmanager
def busy_machine() -> Iterator[list[subprocess.Popen[bytes]]]:
    """One busy loop per core, at normal priority, for the block's duration."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"], stdin=subprocess.DEVNULL,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
             for _ in range(os.cpu_count() or 2)]
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()


def start_flight(out: Path, *extra: str) -> subprocess.Popen[str]:
    cmd = hrc("sitl", "--mission", str(PLAN), "--speed", "max", "--seed", str(SEED), "--param", "CID_ENABLE=0",
              "--duration-s", f"{DURATION_S:g}", "--strategies", "mains,baseline", "--gcs",
              f"udpout:127.0.0.1:{free_udp_port()}", "--out", str(out), "--no-plot", "--rerun", "off", *extra)
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def app_pid(parent: int) -> int | None:
    """The app (``python -m app``) among ``parent``'s children."""
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        with contextlib.suppress(OSError, IndexError, ValueError):
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            argv = (d / "cmdline").read_bytes().split(b"\0")
            if ppid == parent and b"-m" in argv and argv[argv.index(b"-m") + 1] == b"app":
                return int(d.name)
    return None


def truth_t_s(path: Path) -> float:
    """How far the SITL's clock has come, roughly: its truth.csv's size over its first row's (a row a 0.01 s
    step; later rows are longer, so this runs a little ahead)."""
    with contextlib.suppress(OSError):
        with open(path, "rb") as f:
            head = f.read(4096).split(b"\n")
        if len(head) > 2:
            return path.stat().st_size / (len(head[1]) + 1) * 0.01
    return 0.0


def stop_app_mid_run(flight: subprocess.Popen[str], out: Path, stop_s: float, at_t_s: float = 20.0) -> None:
    """SIGSTOP the flight's app once the SITL's clock has passed ``at_t_s``, SIGCONT ``stop_s`` later."""
    deadline = time.monotonic() + RUN_TIMEOUT_S
    truth = out / "sim" / "truth.csv"
    while time.monotonic() < deadline and flight.poll() is None:
        pid = app_pid(flight.pid)
        if pid is not None and truth_t_s(truth) > at_t_s:
            os.kill(pid, signal.SIGSTOP)
            try:
                time.sleep(stop_s)
            finally:
                os.kill(pid, signal.SIGCONT)
            return
        time.sleep(0.2)
    raise AssertionError(f"the flight in {out} did not reach t={at_t_s} s (rc {flight.poll()})")


def finish(flight: subprocess.Popen[str]) -> tuple[str, str]:
    try:
        stdout, stderr = flight.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if flight.poll() is None:
            os.killpg(flight.pid, signal.SIGKILL)
            flight.wait()
    assert flight.returncode == 0, stderr[-3000:] + stdout[-2000:]
    return stdout, stderr


def summary(out: Path) -> dict[str, Any]:
    return json.loads((out / "summary.json").read_text())


def test_two_lockstep_flights_of_one_seed_on_a_busy_machine_write_the_same_nav_csv(tmp_path: Path) -> None:
    a_out, b_out = tmp_path / "a", tmp_path / "b"
    flights: list[subprocess.Popen[str]] = []
    try:
        with busy_machine():
            flights = [start_flight(a_out), start_flight(b_out)]
            stop_app_mid_run(flights[1], b_out, STOP_APP_S)
            (a_stdout, _), (b_stdout, _) = finish(flights[0]), finish(flights[1])
    finally:
        for f in flights:
            if f.poll() is None:
                os.killpg(f.pid, signal.SIGKILL)
                f.wait()
    sa, sb = summary(a_out)["sim"], summary(b_out)["sim"]
    for s, text in ((sa, a_stdout), (sb, b_stdout)):
        assert s["answer_timeouts"] == 0 and s["reproducible"] is True, s.get("not_reproducible_because")
        assert "WARNING" not in text and "reproducible: no wall-clock timeout" in text, text
    # the stopped app made its flight wait: the SITL's answer timeout (minutes in lockstep) outlasted it
    assert sb["wall_time_s"] > STOP_APP_S
    a, b = (a_out / "nav.csv").read_bytes(), (b_out / "nav.csv").read_bytes()
    assert len(a) > 100_000 and a.count(b"\n") > 2 * 0.9 * DURATION_S * 100
    assert a == b


def test_a_timeout_taken_in_lockstep_is_said_and_marks_the_run_not_reproducible(tmp_path: Path) -> None:
    out = tmp_path / "t"
    flight = start_flight(out, "--answer-timeout-s", "0.2", "--duration-s", "40")
    try:
        stop_app_mid_run(flight, out, 1.5, at_t_s=10.0)
        stdout, _ = finish(flight)
    finally:
        if flight.poll() is None:
            os.killpg(flight.pid, signal.SIGKILL)
            flight.wait()
    s = summary(out)["sim"]
    assert s["answer_timeouts"] >= 1 and s["reproducible"] is False, s
    # taken while the app was stopped (at about 10 s: truth.csv's size tells the clock only roughly)
    assert s["answer_timeout_t_s"] and all(5.0 <= t <= 40.0 for t in s["answer_timeout_t_s"]), s
    assert any("answer timeout" in why for why in s["not_reproducible_because"]), s
    warned = [ln for ln in stdout.splitlines() if "WARNING: not reproducible" in ln]
    assert warned and "answer timeout" in warned[0], stdout
    sim = json.loads((out / "sim" / "summary.json").read_text())
    assert sim["reproducible"] is False and sim["answer_timeout_s"] == 0.2
