"""``hrc-auv sitl``'s progress line: in place on a terminal (a real pty), one line per interval of simulated
time in a pipe (a real pipe) and none while nothing changes; the estimate's error against the truth's track
from the first estimate on, at any real-time factor."""

from __future__ import annotations

import collections
import contextlib
import math
import os
import pty
import select

from tools.harness.progress import PROGRESS_PERIOD_S, WAITING_LINE, Progress, ProgressPrinter, error_on_track


def _feed(printer: ProgressPrinter, steps: list[tuple[float, Progress]]) -> None:
    for now, p in steps:
        printer.update(p, now)
    printer.close()


def _script() -> list[tuple[float, Progress]]:
    """Wall s and what the line shows: 22 s waiting for the vehicle, then 300 simulated s at x10 with one
    change of state at t=95 s."""
    steps = [(0.1 * i, Progress()) for i in range(220)]
    for i in range(300):
        t = 22.0 + 0.1 * i
        p = Progress(started=True, t_s=i * 1.0, rtf=10.0, state="RUNNING" if i >= 95 else "CURRENT_ID", item="1/2")
        steps.append((t, p))
    return steps


def _read_all(fd: int) -> bytes:
    out = b""
    while select.select([fd], [], [], 0.2)[0]:
        try:
            chunk = os.read(fd, 65536)
        except OSError:
            break
        if not chunk:
            break
        out += chunk
    return out


def test_in_a_pipe_one_line_per_interval_and_none_while_nothing_changes() -> None:
    r, w = os.pipe()
    try:
        with os.fdopen(w, "w", closefd=True) as stream:
            _feed(ProgressPrinter(stream, tty=False, sim_period_s=60.0), _script())
        text = _read_all(r).decode()
    finally:
        os.close(r)
    lines = text.splitlines()
    assert "\r" not in text and "\x1b" not in text
    assert lines.count(WAITING_LINE) == 1 and lines[0] == WAITING_LINE  # 220 updates while waiting: one line
    ticks = [float(ln.removeprefix("t=").split()[0]) for ln in lines[1:]]
    # t=0 (the first), each 60 simulated s, and the change of state at 95 s; nothing repeated
    assert ticks == [0.0, 60.0, 95.0, 120.0, 180.0, 240.0], lines
    assert len(set(lines)) == len(lines)


def test_on_a_terminal_the_line_updates_in_place() -> None:
    master, slave = pty.openpty()
    try:
        with os.fdopen(slave, "w", closefd=True) as stream:
            assert stream.isatty()
            _feed(ProgressPrinter(stream, tty=True), _script())
        raw = _read_all(master).decode()
    finally:
        with contextlib.suppress(OSError):
            os.close(master)
    # the terminal's line discipline makes the last new line \r\n
    assert raw.endswith("\r\n")
    raw = raw[:-2]
    # one line updated about once a wall second: each update returns to the line's start and clears its rest
    updates = raw.split("\r")[1:]
    wall_s = 22.0 + 30.0
    assert abs(len(updates) - wall_s / PROGRESS_PERIOD_S) <= 2, len(updates)
    assert all(u.endswith("\x1b[K") for u in updates)
    assert "\n" not in raw  # no new line until the end
    assert updates[0].startswith(WAITING_LINE) and updates[-1].startswith("t=   290.0 s")


def test_the_estimate_is_held_against_the_truths_track_at_its_own_time() -> None:
    # the truth a point a simulated second (north = t), estimates 25 simulated s apart (lockstep at x100,
    # four telemetry messages a wall second): each estimate 1.5 m north of the truth at its time
    track = collections.deque((float(t), float(t), 0.0) for t in range(0, 200))
    est = collections.deque([(12.5, 14.0, 0.0), (37.5, 39.0, 0.0)])
    assert math.isclose(error_on_track(track, est) or -1.0, 1.5)
    # an estimate past the track's end: the newest one the track reaches is used
    est.append((250.0, 0.0, 0.0))
    assert math.isclose(error_on_track(track, est) or -1.0, 1.5)
    # a gap in the track wider than an interpolation can bridge: no figure rather than a wrong one
    gappy = collections.deque([(0.0, 0.0, 0.0), (30.0, 30.0, 0.0)])
    assert error_on_track(gappy, collections.deque([(12.5, 14.0, 0.0)])) is None
    assert error_on_track(collections.deque(), est) is None
