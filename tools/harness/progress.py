"""What the progress line of a SITL run shows (the SITL's truth, the app's telemetry) and its rendering on a
stream: on a terminal one line updated in place, in a pipe a line per simulated minute and per change of the
mission's state or item; the estimate's error against the truth's track at the estimate's time."""

from __future__ import annotations

import bisect
import collections
import contextlib
import itertools
import math
from dataclasses import dataclass, field
from typing import IO, Any

PROGRESS_PERIOD_S = 1.0  # wall s between updates of the progress line on a terminal
# in a pipe or a file: a progress line per this many simulated seconds (and at a change of the mission's state
# or item), none while nothing changes
PROGRESS_SIM_PERIOD_S = 60.0
TRACK_GAP_MAX_S = 2.0  # simulated s: the widest gap in the truth's track an estimate is interpolated across
TRACK_KEPT = 1800  # the truth's track points kept (one a simulated second: half an hour behind the SITL)


@dataclass
class Progress:
    """What the progress line shows, from the SITL's truth and the app's telemetry."""

    started: bool = False  # the SITL's clock runs (its "start" event)
    t_s: float = 0.0
    rtf: float = math.nan
    truth_ne: tuple[float, float] | None = None
    state: str = "?"
    item: str = "-"
    est_error_m: float = math.nan
    complete_at_s: float | None = None
    events: list[dict[str, Any]] = field(default_factory=list)
    faults: Any = None  # the run's FaultWatch (tools.harness.faults), once the watch has begun


WAITING_LINE = "waiting for the vehicle (the SITL holds its clock until the app has configured the MTi)"


class ProgressPrinter:
    """The progress line on ``stream``. On a terminal one line, updated in place about once a wall second; in a
    pipe or a file one line per PROGRESS_SIM_PERIOD_S of simulated time and one at each change of the mission's
    state or item, none while nothing changes (waiting for the vehicle: one line)."""

    def __init__(self, stream: IO[str], tty: bool, sim_period_s: float = PROGRESS_SIM_PERIOD_S) -> None:
        self.stream = stream
        self.tty = tty
        self.sim_period_s = sim_period_s
        self._last_wall = -math.inf
        self._next_t_s = 0.0  # a pipe: the next line once the clock passes this
        self._last_key: tuple[str, str] | None = None
        self._waiting_said = False
        self._on_screen = False

    def _write(self, text: str) -> None:
        with contextlib.suppress(BrokenPipeError, ValueError):
            self.stream.write(text)
            self.stream.flush()

    def update(self, p: Progress, now: float) -> None:
        if self.tty:
            if now - self._last_wall < PROGRESS_PERIOD_S:
                return
            self._last_wall = now
            # \r to the line's start, ESC[K clears what a longer line left on the right
            self._write("\r" + (progress_line(p) if p.started else WAITING_LINE) + "\x1b[K")
            self._on_screen = True
            return
        if not p.started:
            if not self._waiting_said:
                self._waiting_said = True
                self._write(WAITING_LINE + "\n")
            return
        key = (p.state, p.item)
        if p.t_s >= self._next_t_s or key != self._last_key:
            self._last_key = key
            self._next_t_s = (math.floor(p.t_s / self.sim_period_s) + 1.0) * self.sim_period_s
            self._write(progress_line(p) + "\n")

    def close(self) -> None:
        """A terminal's line is left as it stands, the cursor on the next line."""
        if self.tty and self._on_screen:
            self._on_screen = False
            self._write("\n")


def progress_line(p: Progress) -> str:
    err = f"{p.est_error_m:6.1f} m" if math.isfinite(p.est_error_m) else "     - "
    rtf = f"x{p.rtf:5.1f}" if math.isfinite(p.rtf) else "x  -  "
    return f"t={p.t_s:8.1f} s {rtf} real time  {p.state:<10} item {p.item:<7} estimate vs truth {err}"


def error_on_track(track: collections.deque[tuple[float, float, float]],
                   estimates: collections.deque[tuple[float, float, float]]) -> float | None:
    """The newest estimate's horizontal error against the truth's track interpolated at its time (None: the
    track does not reach it yet, or has a gap wider than TRACK_GAP_MAX_S there)."""
    if not track or not estimates:
        return None
    times = [p[0] for p in track]
    for te, ne, ee in reversed(estimates):
        i = bisect.bisect_left(times, te)
        if i < len(times) and times[i] == te:
            return math.hypot(ne - track[i][1], ee - track[i][2])
        if 0 < i < len(times):
            (t0, n0, e0), (t1, n1, e1) = track[i - 1], track[i]
            if t1 - t0 > TRACK_GAP_MAX_S:
                return None
            w = (te - t0) / (t1 - t0)
            return math.hypot(ne - (n0 + w * (n1 - n0)), ee - (e0 + w * (e1 - e0)))
        if i == 0:  # older than the track kept: so is every estimate before it
            return None
    return None


def error_at_truth(truth_due: list[tuple[float, float, float]],
                    estimates: collections.deque[tuple[float, float, float]]) -> float | None:
    """The estimate's error at the newest truth point the estimates have passed (interpolated between the two
    estimates around it); the points used are dropped from ``truth_due``."""
    err = None
    while truth_due and estimates and estimates[-1][0] >= truth_due[0][0]:
        t, tn, te = truth_due.pop(0)
        for (t0, n0, e0), (t1, n1, e1) in itertools.pairwise(estimates):
            if t0 <= t <= t1 and t1 - t0 <= 5.0:
                w = (t - t0) / (t1 - t0) if t1 > t0 else 0.0
                err = math.hypot(n0 + w * (n1 - n0) - tn, e0 + w * (e1 - e0) - te)
                break
    return err
