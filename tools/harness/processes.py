"""Children of the harness: a free UDP port for one to bind, a child started in its own session (and killed
with this process), stopped with SIGINT then SIGKILL, the SITL's stdout read as JSON lines, and the app's
lives after an app-kill fault."""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import random
import selectors
import signal
import socket
import subprocess
import time
from pathlib import Path
from typing import IO, Any

from tools.errors import InputError

READY_TIMEOUT_S = 120.0  # the SITL compiles the plant on a cold cache
STOP_TIMEOUT_S = 10.0
EPHEMERAL_PORTS_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")
FREE_PORT_SPAN = 12_000  # the ports free_udp_port draws from: this many below the kernel's ephemeral range


class HarnessError(InputError):
    """A run the harness refuses (an option's value, named by its parameter) or whose SITL never got ready."""


def _ephemeral_low() -> int:
    """The lowest port the kernel hands out to a bind to port 0 (Linux's default range starts at 32768)."""
    try:
        return int(EPHEMERAL_PORTS_FILE.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1, free now, for a process to bind later. Drawn below the kernel's ephemeral
    range: a port the kernel picked (bind to port 0) and we released goes back into that range, and every
    socket any process opens without a port (each MAVLink udpout, each client) can be given it before the
    process meant to bind it has started; a stolen port fails silently when both bind with SO_REUSEADDR,
    as pymavlink does (seen: a watcher that heard nothing for a whole run). Below the range only an explicit
    bind can take it."""
    hi = _ephemeral_low()
    lo = max(1024, hi - FREE_PORT_SPAN)
    draw = random.SystemRandom()
    for _ in range(100):
        port = draw.randrange(lo, hi)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # that span all taken: the kernel's pick
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Linux: the child gets SIGTERM when this process dies, however it dies (kill -9 included)."""
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def start_process(cmd: list[str], log_path: Path, *, stdout_pipe: bool) -> subprocess.Popen[bytes]:
    """A child in its own session (the terminal's Ctrl-C reaches only this command, which stops the children
    in order), its stderr to ``log_path``."""
    err = open(log_path, "wb")  # noqa: SIM115  (owned by the child's lifetime; closed with it)
    try:
        # stdin a pipe this process holds: a child that watches it (the SITL) ends when this process does
        return subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE if stdout_pipe else err,
                                stderr=err, start_new_session=True, preexec_fn=_die_with_parent)
    finally:
        err.close()


def stop_process(proc: subprocess.Popen[bytes] | None, timeout_s: float = STOP_TIMEOUT_S) -> int | None:
    """SIGINT, then SIGKILL if it does not end in ``timeout_s``; its exit status."""
    if proc is None:
        return None
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


class JsonLines:
    """The SITL's stdout: JSON lines read without blocking."""

    def __init__(self, stream: IO[bytes]) -> None:
        self.stream = stream
        os.set_blocking(stream.fileno(), False)
        self.buf = b""
        self.closed = False

    def read(self) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        try:
            chunk = os.read(self.stream.fileno(), 65536)
        except BlockingIOError:
            return out
        if not chunk:
            self.closed = True
        self.buf += chunk
        *lines, self.buf = self.buf.split(b"\n")
        for ln in lines:
            with contextlib.suppress(ValueError):
                obj = json.loads(ln)
                if isinstance(obj, dict):
                    out.append(obj)
        return out


def wait_for_event(lines: JsonLines, proc: subprocess.Popen[bytes], event: str, timeout_s: float,
                   log_path: Path) -> dict[str, Any]:
    """The SITL's first ``event`` line; HarnessError (with the tail of its log) if it exits or is late."""
    deadline = time.monotonic() + timeout_s
    sel = selectors.DefaultSelector()
    sel.register(lines.stream, selectors.EVENT_READ)
    try:
        while time.monotonic() < deadline:
            sel.select(0.2)
            for obj in lines.read():
                if obj.get("event") == event:
                    return obj
            if proc.poll() is not None or lines.closed:
                tail = log_path.read_text(errors="replace")[-2000:] if log_path.exists() else ""
                raise HarnessError(f"the SITL exited (status {proc.poll()}) before it was ready:\n{tail}")
    finally:
        sel.close()
    raise HarnessError(f"the SITL was not ready within {timeout_s:g} s (see {log_path})")


class Apps:
    """The app's process and, after an app-kill fault, its next lives: each in its own folder (app, app-2,
    ...), started as the vehicle's boot would start it again: no --mission, no --arm-and-start (the kept
    mission and parameters are loaded, disarmed)."""

    def __init__(self, cmd: list[str], out: Path) -> None:
        self.cmd = cmd
        self.out = out
        self.proc: subprocess.Popen[bytes] | None = None
        self.lives = 0
        self.name = "app"

    @property
    def run_dir(self) -> Path:
        return self.out / self.name

    def start(self) -> str:
        self.lives += 1
        self.name = "app" if self.lives == 1 else f"app-{self.lives}"
        cmd = self.cmd if self.lives == 1 else restart_command(self.cmd, self.run_dir)
        self.proc = start_process(cmd, self.out / f"{self.name}.log", stdout_pipe=False)
        return self.name

    def kill(self) -> None:
        """kill -9: no cleanup of any kind, as a crash or a watchdog reset."""
        if self.proc is not None and self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGKILL)
            self.proc.wait()


def restart_command(cmd: list[str], run_dir: Path) -> list[str]:
    """The app's command as a boot starts it again: without --mission FILE and --arm-and-start, its run folder
    (and live view) in ``run_dir``."""
    out: list[str] = []
    it = iter(cmd)
    for a in it:
        if a == "--mission":
            next(it, None)
        elif a == "--arm-and-start":
            continue
        elif a == "--out":
            next(it, None)
            out += ["--out", str(run_dir)]
        elif a == "--rerun":
            v = next(it, "")
            out += ["--rerun", f"save={run_dir / 'run.rrd'}" if v.startswith("save=") else v]
        else:
            out.append(a)
    return out
