"""The SITL process (``python -m sim.sitl``) against a stand-in app on the real drivers
(``sitl_fake_app.py``, its own process): real pseudo-terminals, real UDP on 127.0.0.1, JSON lines on stdout.

Lockstep streams every 100 Hz AHRS sample (decoded by the MTi driver), a GPS fix a second and a depth every
tenth of a second, counts one answer per command period (one override, or three DO_SET_SERVO) and none
missing, and the plant turns under the commanded rudder; two runs with one seed write byte-identical truth
and tlog; SIGINT, or a parent closing stdin, ends a run at once and cleanly; --speed 1 keeps to the wall
clock; without an app the answer timeouts are counted and the run still ends; an open-loop scenario is
refused. Every process is killed and every path checked in ``finally``, so a failing test leaves nothing.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import queue
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from drivers.tlog import read_tlog
from drivers.vocab.truth_columns import TC, TRUTH_COLUMNS
from tools.harness import free_udp_port

ROOT = Path(__file__).resolve().parents[2]
FAKE_APP = Path(__file__).with_name("sitl_fake_app.py")
START_S = 90.0  # generous: imports and the numba cache on a shared, loaded machine
LOCKSTEP_S = 30.0  # simulated seconds of the lockstep runs
SEED = 7


class Child:
    """A child process; its stdout lines (JSON events for the SITL) and stderr collected by threads."""

    def __init__(self, argv: list[str], *, stdin_pipe: bool = False) -> None:
        self.argv = argv
        self.p = subprocess.Popen(argv, cwd=ROOT, stdin=subprocess.PIPE if stdin_pipe else subprocess.DEVNULL,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.stdout: list[str] = []
        self.stderr: list[str] = []
        self._threads = [threading.Thread(target=self._pump, args=(self.p.stdout, True), daemon=True),
                         threading.Thread(target=self._pump, args=(self.p.stderr, False), daemon=True)]
        for t in self._threads:
            t.start()

    def _pump(self, stream: Any, is_stdout: bool) -> None:
        for line in stream:
            (self.stdout if is_stdout else self.stderr).append(line)
            if is_stdout:
                self.lines.put(line)
        if is_stdout:
            self.lines.put(None)

    def event(self, name: str, timeout_s: float) -> dict[str, Any]:
        """The next JSON line with this event name (earlier events are skipped)."""
        while True:
            try:
                line = self.lines.get(timeout=timeout_s)
            except queue.Empty:
                raise AssertionError(f"no {name!r} event within {timeout_s} s from {self.argv[:4]}; stderr: "
                                     f"{''.join(self.stderr)[-2000:]}") from None
            if line is None:
                raise AssertionError(f"{self.argv[:4]} ended (rc {self.p.poll()}) before a {name!r} event; "
                                     f"stderr: {''.join(self.stderr)[-2000:]}")
            if line.startswith("{"):
                ev = json.loads(line)
                if ev.get("event") == name:
                    return ev

    def events(self, name: str) -> list[dict[str, Any]]:
        return [json.loads(ln) for ln in self.stdout if ln.startswith("{") and f'"event": "{name}"' in ln]

    def wait(self, timeout_s: float) -> int:
        rc = self.p.wait(timeout=timeout_s)
        for t in self._threads:
            t.join(timeout=5.0)
        return rc

    def signal(self, sig: int) -> None:
        if self.p.poll() is None:
            self.p.send_signal(sig)

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.p.wait(timeout=10.0)


@dataclass
class Rig:
    """Paths and ports of one SITL run."""

    out: Path
    mti: Path
    gps: Path
    port: int

    @classmethod
    def at(cls, tmp: Path) -> Rig:
        return cls(out=tmp / "out", mti=tmp / "mti", gps=tmp / "gps", port=free_udp_port())

    def sitl_argv(self, *extra: str) -> list[str]:
        return [sys.executable, "-m", "sim.sitl", "--mti-link", str(self.mti), "--gps-link", str(self.gps),
                "--autopilot-listen", f"udpin:127.0.0.1:{self.port}", "--out", str(self.out), *extra]

    def app_argv(self, report: Path, *extra: str) -> list[str]:
        return [sys.executable, str(FAKE_APP), "--mti", str(self.mti), "--gps", str(self.gps),
                "--autopilot", f"udpout:127.0.0.1:{self.port}", "--out", str(report), *extra]

    def assert_links_gone(self) -> None:
        for p in (self.mti, self.gps):
            assert not p.exists() and not p.is_symlink(), f"{p} left behind"


@dataclass
class Run:
    rig: Rig
    rc: int
    summary: dict[str, Any]
    app: dict[str, Any]
    sitl: Child


def run_with_app(tmp: Path, *extra: str, app_extra: tuple[str, ...] = (), interrupt_after_progress: bool = False,
                 wall_limit_s: float = 180.0) -> Run:
    """The SITL and the fake app, each in its own process; returns once both have ended."""
    rig = Rig.at(tmp)
    report = tmp / "app.json"
    sitl = Child(rig.sitl_argv(*extra))
    app: Child | None = None
    try:
        sitl.event("ready", START_S)
        app = Child(rig.app_argv(report, *app_extra))
        sitl.event("start", START_S)
        if interrupt_after_progress:
            sitl.event("progress", 60.0)
            sitl.signal(signal.SIGINT)
        end = sitl.event("end", wall_limit_s)
        rc = sitl.wait(30.0)
        app.signal(signal.SIGTERM)
        assert app.wait(30.0) == 0, "".join(app.stderr)[-2000:]
    finally:
        sitl.kill()
        if app is not None:
            app.kill()
    rig.assert_links_gone()
    return Run(rig, rc, end, json.loads(report.read_text()), sitl)


def truth_rows(path: Path) -> list[list[str]]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == list(TRUTH_COLUMNS)
    return rows[1:]


# every sensor sample and the truth at every step in sim.tlog too (the default keeps SIM_STATE at 10 Hz and
# leaves the samples to the app's own log), so these tests can hold the log against what was sent
FULL_LOG = ("--log-samples", "--sim-state-rate-hz", "100")


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    return run_with_app(tmp_path_factory.mktemp("lockstep-a"), "--speed", "max", "--seed", str(SEED),
                        "--duration-s", str(LOCKSTEP_S), *FULL_LOG)


def test_lockstep_streams_every_sample_and_counts_one_answer_per_period(lockstep_run: Run) -> None:
    """GIVEN the SITL in lockstep and an app on the real drivers that answers every period's last sample
    WHEN 30 s are simulated
    THEN the MTi driver decodes all 3000 samples 10 ms apart, a GPS fix arrives every second and a depth
    every 0.1 s, every one of the 600 periods (and the first sample) is answered and none timed out, and the
    vehicle turns under the rudder from its heading (0 deg) towards the app's 90 deg with the thruster on."""
    r = lockstep_run
    s, app = r.summary, r.app
    assert r.rc == 0 and s["reason"] == "duration", s["reason"]
    n = round(LOCKSTEP_S * 100)
    periods = round(LOCKSTEP_S * 20) + 1  # the last sample of each 50 ms period, and the first sample of all
    assert (s["steps"], s["due_samples"], s["answers_received"], s["answer_timeouts"]) == (n, periods, periods, 0)
    assert s["samples_not_sent"] == 0 and s["mti"]["frames_sent"] == n and s["mti"]["dropped_bytes"] == 0
    assert s["app_configured_mti"] and s["app_heard"]

    assert app["samples"] == n and app["answers"] == periods
    assert app["t_first_s"] == 0.0 and math.isclose(app["t_last_s"], (n - 1) / 100, abs_tol=1e-9)
    assert abs(app["min_gap_s"] - 0.01) < 1e-9 and abs(app["max_gap_s"] - 0.01) < 1e-9
    assert (app["bad_payloads"], app["xbus_bad_checksum"], app["nmea_bad_checksum"]) == (0, 0, 0)
    assert app["fixes"] == s["gps"]["epochs_sent"] == round(LOCKSTEP_S)
    gaps = [b - a for a, b in zip(app["fix_t_s"], app["fix_t_s"][1:], strict=False)]
    assert all(abs(g - 1.0) < 0.05 for g in gaps), gaps
    assert app["depths"] == round(LOCKSTEP_S * 10)

    rows = truth_rows(r.rig.out / "truth.csv")
    assert len(rows) == n == s["truth_rows"]
    heading0 = float(rows[0][TC["heading_rad"]])
    heading1 = float(rows[-1][TC["heading_rad"]])
    assert abs(heading0) < 0.01 and math.degrees(heading1) > 45.0, (heading0, heading1)
    assert float(rows[-1][TC["rpm"]]) > 400.0 and float(rows[-1][TC["u_mps"]]) > 1.0
    assert max(float(rw[TC["down_m"]]) for rw in rows) < 0.3  # at the surface: the GPS stays dry

    tl = read_tlog(r.rig.out / "sim.tlog", require=("truth", "imu", "gps", "depth", "commands"))
    assert not tl.truncated and len(tl.truth) == len(tl.imu) == n and len(tl.gps) == app["fixes"]
    assert len(tl.depth) == app["depths"] and tl.commands[0].t_s == 0.0


@pytest.mark.portable
def test_two_lockstep_runs_with_one_seed_are_identical(lockstep_run: Run, tmp_path: Path) -> None:
    """GIVEN a second lockstep run with the same seed and an app whose commands depend only on the samples
    THEN truth.csv and sim.tlog are byte for byte those of the first run (nothing in them depends on the
    machine's timing; same machine, same build: bit for bit)."""
    b = run_with_app(tmp_path, "--speed", "max", "--seed", str(SEED), "--duration-s", str(LOCKSTEP_S), *FULL_LOG)
    a = lockstep_run
    assert b.rc == 0 and b.summary["answer_timeouts"] == 0
    assert (b.rig.out / "truth.csv").read_bytes() == (a.rig.out / "truth.csv").read_bytes()
    assert (b.rig.out / "sim.tlog").read_bytes() == (a.rig.out / "sim.tlog").read_bytes()


def test_lockstep_takes_three_do_set_servo_as_one_answer(tmp_path: Path) -> None:
    """GIVEN command_mode do_set_servo for both (a profile): the app answers with one DO_SET_SERVO per actuator
    THEN each period waits for all three, none times out, and the plant still gets the app's thruster."""
    profile = tmp_path / "servo.toml"
    profile.write_text('[links.autopilot]\ncommand_mode = "do_set_servo"\n')
    r = run_with_app(tmp_path, "--speed", "max", "--duration-s", "10", "--profile", str(profile),
                     app_extra=("--profile", str(profile)))
    s = r.summary
    assert r.rc == 0 and (s["due_samples"], s["answers_received"], s["answer_timeouts"]) == (201, 201, 0)
    assert s["autopilot"]["set_servo_accepted"] == 3 * 201 and s["autopilot"]["overrides_accepted"] == 0
    assert float(truth_rows(r.rig.out / "truth.csv")[-1][TC["rpm"]]) > 300.0


def test_sigint_ends_the_run_at_once_and_cleanly(tmp_path: Path) -> None:
    """GIVEN a lockstep run meant to last 10 simulated minutes
    WHEN SIGINT arrives after the first progress line
    THEN the SITL exits 0 at once, its ptys' symlinks are gone (run_with_app checks), and truth.csv, sim.tlog
    and summary.json are complete and agree on where it stopped."""
    r = run_with_app(tmp_path, "--speed", "max", "--duration-s", "600", *FULL_LOG, interrupt_after_progress=True,
                     wall_limit_s=30.0)
    s = r.summary
    assert r.rc == 0 and s["reason"] == "SIGINT"
    assert 0 < s["steps"] < 60000 and s["sim_time_s"] < 600.0
    assert r.sitl.events("progress"), "no progress line"
    rows = truth_rows(r.rig.out / "truth.csv")
    assert len(rows) == s["steps"] and all(len(rw) == len(TRUTH_COLUMNS) for rw in rows)
    on_disk = json.loads((r.rig.out / "summary.json").read_text())
    assert on_disk["steps"] == s["steps"] and on_disk["reason"] == "SIGINT"
    tl = read_tlog(r.rig.out / "sim.tlog", require=("truth", "imu"))
    # a step cut at its wait for the answer has sent (and logged) its sample and truth, but not applied a command
    assert not tl.truncated and len(tl.truth) - s["steps"] in (0, 1) and len(tl.imu) == len(tl.truth)
    assert "lost" in r.app["mti_events"]  # the app saw the device go, as a cable pull


def test_speed_1_keeps_to_the_wall_clock(tmp_path: Path) -> None:
    """GIVEN --speed 1 for 3 simulated seconds, no app (the clock starts at once)
    THEN the run takes 3 wall seconds to within a few percent and says it kept up."""
    rig = Rig.at(tmp_path)
    sitl = Child(rig.sitl_argv("--speed", "1", "--duration-s", "3", "--start-timeout-s", "0",
                               "--progress-interval-s", "0.5"))
    try:
        end = sitl.event("end", START_S + 30.0)
        assert sitl.wait(30.0) == 0
    finally:
        sitl.kill()
    rig.assert_links_gone()
    assert end["steps"] == 300 and end["kept_up"] is True
    assert abs(end["wall_time_s"] - 3.0) < 0.1, end["wall_time_s"]
    assert 0.97 < end["rtf"] < 1.03 and end["max_lag_s"] < 0.1
    prog = sitl.events("progress")
    assert len(prog) >= 4 and all(0.9 < p["rtf"] < 1.1 for p in prog), prog


def test_without_an_app_the_answer_timeouts_are_counted_and_the_run_ends(tmp_path: Path) -> None:
    """GIVEN lockstep and no app (the start timeout passes; the MTi measures after its unanswered WakeUp)
    THEN every command period's sample goes out unanswered: each is a counted timeout, reported once on
    stderr, and the run still ends at its duration with exit 0."""
    rig = Rig.at(tmp_path)
    sitl = Child(rig.sitl_argv("--speed", "max", "--duration-s", "1", "--start-timeout-s", "1",
                               "--answer-timeout-s", "0.05"))
    try:
        end = sitl.event("end", START_S + 30.0)
        assert sitl.wait(30.0) == 0
    finally:
        sitl.kill()
    rig.assert_links_gone()
    assert end["reason"] == "duration" and end["steps"] == 100
    assert not end["app_configured_mti"] and not end["app_heard"]
    assert end["due_samples"] == 21 and end["answer_timeouts"] == 21 and end["answers_received"] == 0
    err = "".join(sitl.stderr)
    assert err.count("no answer from the app") == 1, err
    assert (rig.out / "summary.json").is_file() and len(truth_rows(rig.out / "truth.csv")) == 100


def test_a_parent_closing_stdin_ends_a_run_without_end(tmp_path: Path) -> None:
    """GIVEN --no-mission (no simulated end) with --stop-on-stdin-eof, as a parent process starts it
    WHEN the parent closes the SITL's stdin (as when it dies)
    THEN the SITL stops cleanly on its own: exit 0, reason "stdin EOF", nothing left behind."""
    rig = Rig.at(tmp_path)
    sitl = Child(rig.sitl_argv("--no-mission", "--speed", "1", "--start-timeout-s", "0", "--stop-on-stdin-eof"),
                 stdin_pipe=True)
    try:
        sitl.event("start", START_S)
        assert sitl.p.stdin is not None
        sitl.p.stdin.close()
        end = sitl.event("end", 30.0)
        assert sitl.wait(30.0) == 0
    finally:
        sitl.kill()
    rig.assert_links_gone()
    assert end["reason"] == "stdin EOF" and end["duration_s"] is None and end["scenario"] == "S2 (no mission)"


def test_refuses_an_open_loop_scenario_without_a_mission(tmp_path: Path) -> None:
    """GIVEN S1 (an open-loop schedule, nothing for the app to fly) THEN exit 2 with a message, nothing made."""
    rig = Rig.at(tmp_path)
    p = subprocess.run(rig.sitl_argv("--scenario", "S1"), cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "open-loop" in p.stderr and not p.stdout
    assert not rig.out.exists()
    rig.assert_links_gone()


def test_free_ports_are_drawn_below_the_kernels_ephemeral_range() -> None:
    # a port the kernel may hand to any socket opened without one (every udpout) is not given out: a process
    # binding it later could find it taken, and with SO_REUSEADDR on both sides nothing would say so
    import socket

    from tools.harness.processes import FREE_PORT_SPAN, _ephemeral_low

    hi = _ephemeral_low()
    ports = [free_udp_port() for _ in range(20)]
    assert all(max(1024, hi - FREE_PORT_SPAN) <= p < hi for p in ports), (hi, ports)
    assert len(set(ports)) > 1  # drawn, not one fixed port
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", ports[0]))  # free when given
