"""A recording's clock followed through its steps: what is a line out of order, a midnight roll-over, a clock
jump that comes back (an outlier) and one that runs on from where it jumped (a step).

The times, in file order (an NMEA log's UTC times of day, wrapping at 24 h; an autopilot log's record times),
are taken one by one against the last one placed. A step of at most ``jump_s`` forward is the clock running;
back by up to ``jump_s`` (or not at all), a line repeated or out of order. A step of more than ``jump_s``
either way is a jump, judged by the ``confirm`` times after it: when each of them is nearer the jumped time
than the last one placed, the clock runs on from the jump (a **step**: forward, a gap in the recording or the
clock set ahead, placed as it reads; back, nothing after it can be placed by its time: refused by the
caller); otherwise the jumped time is an **outlier** and is skipped, the clock having come back (a time
with nothing after it is one too). With ``day_s`` the times are times of day: steps are taken modulo the
day (within half a day either way), so 23:59:59 -> 00:00:00 is one second forward and the day is counted
(a **roll-over**), and 10:00 -> 00:00:05 (a receiver's clock reset) ten hours back.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

OK, ORDER, OUTLIER = "ok", "order", "outlier"


@dataclass
class ClockTrack:
    placed: list[float]  # per time: where it is placed (the day added), NaN when not placed
    status: list[str]  # per time: OK, ORDER (repeated or out of order) or OUTLIER
    steps: list[tuple[int, float]] = field(default_factory=list)  # (index, seconds) of the forward steps kept
    rollovers: list[int] = field(default_factory=list)  # the indices at which a day began
    back: tuple[int, int, float] | None = None  # (index, index of the last placed, seconds back): refused


def _signed(d: float, day_s: float | None) -> float:
    if day_s is None:
        return d
    d %= day_s
    return d - day_s if d > day_s / 2 else d


def follow_clock(times: Sequence[float], *, jump_s: float, day_s: float | None = None,
                 confirm: int = 3) -> ClockTrack:
    """The times placed (module docstring); stops at the first step back (``back``), leaving the rest unplaced."""
    n = len(times)
    nan = float("nan")
    out = ClockTrack(placed=[nan] * n, status=[OK] * n)
    last_i: int | None = None
    day = 0.0
    for i, u in enumerate(times):
        if last_i is None:
            out.placed[i] = u
            last_i = i
            continue
        last_u = times[last_i]
        d = _signed(u - last_u, day_s)
        if d <= 0.0 and -d <= jump_s:
            out.status[i] = ORDER
            continue
        if abs(d) > jump_s:
            after = times[i + 1:i + 1 + confirm]
            runs_on = bool(after) and all(abs(_signed(v - u, day_s)) < abs(_signed(v - last_u, day_s)) for v in after)
            if not runs_on:
                out.status[i] = OUTLIER
                continue
            if d < 0.0:
                out.back = (i, last_i, -d)
                for k in range(i, n):
                    out.status[k] = OUTLIER
                return out
            out.steps.append((i, d))
        if day_s is not None and u < last_u:
            day += day_s  # past midnight
            out.rollovers.append(i)
        out.placed[i] = u + day
        last_i = i
    return out
