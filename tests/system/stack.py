"""The whole stack for system tests: the SITL process and the app process, on real ptys and UDP on 127.0.0.1.

Each is a real process (``python -m sim.sitl``, ``python -m app``), started in its own session and killed
with its parent if that dies, stopped with SIGINT (SIGKILL after a timeout) and reaped whatever the test
does; ``Stack`` is a context manager so a failing test leaves nothing behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from tools.harness import JsonLines, free_udp_port, start_process, stop_process

ROOT = Path(__file__).resolve().parents[2]
READY_TIMEOUT_S = 120.0


def hrc(*args: str) -> list[str]:
    """``hrc-auv ARGS`` as a subprocess argv, with this interpreter."""
    return [sys.executable, "-m", "tools.cli", *args]


def truth(out: Path) -> np.ndarray:
    """A run's truth.csv (``drivers.vocab.truth_columns.TC`` names its columns)."""
    return np.loadtxt(out / "truth.csv", delimiter=",", skiprows=1, ndmin=2)


class Stack:
    """The SITL (``sim_args``: what to fly, the speed) and the app (``app_args``) with links between them;
    ``gcs_port``: where the app sends its ground-station traffic (a test's GcsClient listens there)."""

    def __init__(self, tmp: Path, *, sim_args: list[str], app_args: list[str] | None = None,
                 param_file: Path | None = None) -> None:
        self.tmp = tmp
        self.links = tmp / "links"
        self.links.mkdir(parents=True, exist_ok=True)
        self.ap_port = free_udp_port()
        self.gcs_port = free_udp_port()
        self.sim_args = sim_args
        self.app_args = app_args or []
        self.param_file = param_file or tmp / "params.toml"
        self.sitl: subprocess.Popen[bytes] | None = None
        self.app: subprocess.Popen[bytes] | None = None
        self.lines: JsonLines | None = None
        self.sim_events: list[dict[str, Any]] = []
        self.app_runs = 0

    # -- processes --------------------------------------------------------------------------------
    def spawn_sitl(self) -> None:
        """Start the SITL without waiting for it (several side by side: then ``wait_sim_event("ready", ...)``
        each; from the test's own thread, which the child's PR_SET_PDEATHSIG is tied to)."""
        cmd = [sys.executable, "-m", "sim.sitl", "--mti-link", str(self.links / "mti"),
               "--gps-link", str(self.links / "gps"), "--autopilot-listen", f"udpin:127.0.0.1:{self.ap_port}",
               "--out", str(self.tmp / "sim"), "--stop-on-stdin-eof", *self.sim_args]
        self.sitl = start_process(cmd, self.tmp / "sim.log", stdout_pipe=True)
        assert self.sitl.stdout is not None
        self.lines = JsonLines(self.sitl.stdout)

    def start_sitl(self) -> dict[str, Any]:
        self.spawn_sitl()
        return self.wait_sim_event("ready", READY_TIMEOUT_S)

    def app_command(self, out: Path, extra: list[str] = ()) -> list[str]:
        return [sys.executable, "-m", "app", "--profile", "sitl", "--mti", f"serial:{self.links / 'mti'}:115200",
                "--gps", f"serial:{self.links / 'gps'}:4800", "--autopilot", f"udpout:127.0.0.1:{self.ap_port}",
                "--gcs", f"udpout:127.0.0.1:{self.gcs_port}", "--out", str(out),
                "--param-file", str(self.param_file), *self.app_args, *extra]

    def start_app(self, extra: list[str] = ()) -> Path:
        """A new run of the app (a new run folder each time); returns the folder."""
        self.app_runs += 1
        out = self.tmp / f"app{self.app_runs}"
        self.app = start_process(self.app_command(out, list(extra)), self.tmp / f"app{self.app_runs}.log",
                                 stdout_pipe=False)
        return out

    def wait_app_up(self, timeout_s: float = 90.0) -> None:
        """Until the app's log says its links are open (a ground station that heard the last run's heartbeats
        would otherwise take those for the new run's)."""
        deadline = time.monotonic() + timeout_s
        while "app: MTi " not in self.app_log():
            assert self.app is not None and self.app.poll() is None, self.app_log()[-2000:]
            assert time.monotonic() < deadline, f"the app was not up within {timeout_s:g} s"
            time.sleep(0.1)

    def stop_app(self, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> tuple[int | None, float]:
        """Signal the app and wait; (exit status, seconds it took)."""
        assert self.app is not None
        t0 = time.monotonic()
        if self.app.poll() is None:
            self.app.send_signal(sig)
        try:
            self.app.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.app.kill()
            self.app.wait()
        return self.app.returncode, time.monotonic() - t0

    def app_log(self) -> str:
        p = self.tmp / f"app{self.app_runs}.log"
        return p.read_text(errors="replace") if p.exists() else ""

    # -- the SITL's stdout --------------------------------------------------------------------------
    def poll_sim(self) -> list[dict[str, Any]]:
        assert self.lines is not None
        new = self.lines.read()
        self.sim_events += new
        return new

    def wait_sim_event(self, event: str, timeout_s: float, cond: Any = None) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for obj in self.poll_sim():
                if obj.get("event") == event and (cond is None or cond(obj)):
                    return obj
            if self.sitl is not None and self.sitl.poll() is not None and self.lines is not None and self.lines.closed:
                break
            time.sleep(0.05)
        log = (self.tmp / "sim.log").read_text(errors="replace")[-3000:] if (self.tmp / "sim.log").exists() else ""
        raise AssertionError(f"no {event!r} from the SITL within {timeout_s} s; its log:\n{log}")

    def last_progress(self) -> dict[str, Any] | None:
        self.poll_sim()
        prog = [e for e in self.sim_events if e.get("event") == "progress"]
        return prog[-1] if prog else None

    # -- lifetime ---------------------------------------------------------------------------------
    def close(self) -> dict[str, Any] | None:
        """Stop the app, then the SITL; the SITL's end summary if it printed one."""
        stop_process(self.app)
        stop_process(self.sitl)
        with contextlib.suppress(Exception):
            self.poll_sim()
        ends = [e for e in self.sim_events if e.get("event") == "end"]
        return ends[-1] if ends else None

    def __enter__(self) -> Stack:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def no_process_left(pids: list[int]) -> bool:
    for pid in pids:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, 0)
            return False
    return True


def read_json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())
