"""Faults injected into a SITL run: what a vehicle at sea meets (cables, links, clocks, a crashing process),
at given simulated times, so that a system test can show what the app does about each (docs/sitl.md, 'Faults at sea').

A fault is written ``KIND@T[+DURATION][:ARG]``: simulated seconds from the start of the run, the duration in
simulated seconds (absent: the fault stays until the end, where a duration makes sense), and an argument
for the kinds that take one. ``sim.sitl`` acts on the device faults, ``hrc-auv sitl`` (tools/harness/sitl.py) on
the two that live outside the simulator (the ground station's link, the app's process).

Pacing. The app notices most faults on wall-clock timers (a port that fails to reopen, a heartbeat that
stops, a GPS gone stale: timers facing links are on the wall clock). In lockstep the
simulated clock is decoupled from the wall clock, so a fault of 5 simulated seconds could pass in a few milliseconds or,
held, never end. A *paced* kind is therefore flown at real time over its window (the SITL leaves lockstep
for it and reads the autopilot's outputs as they are, as at ``--speed 1``): the app then sees the fault as
it would at sea, for as long, and the rest of the run keeps lockstep's speed. The corruptions and the clock
jump act on bytes and timestamps, not timers, and stay in lockstep.

Pure: no I/O, no clock; the SITL asks ``FaultPlan.events_at(k)`` once per step.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

FaultKind = Literal["mti-unplug", "mti-reboot", "mti-garbage", "gps-loss", "gps-garbage", "autopilot-link-loss",
                    "gcs-loss", "clock-jump", "app-kill"]


@dataclass(frozen=True, slots=True)
class KindSpec:
    """What one kind of fault is and how it is flown."""

    description: str
    paced: bool  # flown at real time over its window (module docstring)
    needs_duration: bool  # a window is required (the fault has no meaning without an end)
    default_duration_s: float | None  # when none is given (None: until the end of the run)
    arg_name: str = ""  # what the :ARG is ("" : none taken)
    arg_default: float = math.nan
    arg_lo: float = math.nan
    arg_hi: float = math.nan
    in_sim: bool = True  # acted on by sim.sitl (False: by hrc-auv sitl, the SITL only paces it)


# the SampleTimeFine wrap: 2**32 ticks of 0.1 ms
SAMPLE_TIME_WRAP_S = (1 << 32) / 10_000.0

KINDS: dict[str, KindSpec] = {
    "mti-unplug": KindSpec("the MTi's cable pulled (its pty and path vanish; the device stays powered) and put "
                           "back at the end", paced=True, needs_duration=False, default_duration_s=None),
    "mti-reboot": KindSpec("the MTi power-cycles: WakeUp, its stored configuration, SampleTimeFine and the packet "
                           "counter from 0; the window is the time the app gets to configure it again",
                           paced=True, needs_duration=False, default_duration_s=5.0),
    "mti-garbage": KindSpec("bytes of the MTi's stream corrupted (each with probability ARG, XORed with a random "
                            "non-zero byte)", paced=False, needs_duration=True, default_duration_s=None,
                            arg_name="rate", arg_default=1e-3, arg_lo=0.0, arg_hi=0.5),
    "gps-loss": KindSpec("the GPS stops sending (antenna lost): no sentences at all", paced=True,
                         needs_duration=False, default_duration_s=None),
    "gps-garbage": KindSpec("bytes of the GPS's NMEA corrupted (probability ARG each)", paced=False,
                            needs_duration=True, default_duration_s=None, arg_name="rate", arg_default=1e-3,
                            arg_lo=0.0, arg_hi=0.5),
    "autopilot-link-loss": KindSpec("the autopilot link cut both ways (no heartbeat, telemetry, depth; "
                                    "nothing the app sends arrives)", paced=True, needs_duration=False,
                                    default_duration_s=None),
    "gcs-loss": KindSpec("the ground station's radio link cut both ways", paced=True, needs_duration=False,
                         default_duration_s=None, in_sim=False),
    "clock-jump": KindSpec("the MTi's SampleTimeFine jumps by ARG seconds (default: to 1 s before its 2^32-tick "
                           "wrap, so it wraps a second later too)", paced=False, needs_duration=False,
                           default_duration_s=0.0, arg_name="jump_s", arg_default=math.nan,
                           arg_lo=-SAMPLE_TIME_WRAP_S, arg_hi=SAMPLE_TIME_WRAP_S),
    "app-kill": KindSpec("the app killed (SIGKILL) and started again, without --arm-and-start; the window is "
                         "flown at real time so the restart meets the vehicle as at sea", paced=True,
                         needs_duration=False, default_duration_s=15.0, in_sim=False),
}

# a paced window goes on this long after its fault ends: the app's recovery (a port reopened and the device
# configured, a link's heartbeat heard again) is flown at real time too, and measured on the wall clock
PACE_AFTER_S = 3.0
# and begins this long before it: the app meets the fault running at real time, as at sea (a log flushed once a
# wall second, a heartbeat once a second)
PACE_BEFORE_S = 2.0

_SPEC = re.compile(r"^(?P<kind>[a-z-]+)@(?P<t>[0-9.eE+-]+?)(?:\+(?P<d>[0-9.eE+-]+?))?(?::(?P<arg>[0-9.eE+-]+))?$")


class FaultError(ValueError):
    """A fault spec refused; the message names the spec and what is allowed."""


@dataclass(frozen=True, slots=True)
class Fault:
    kind: str
    t_s: float  # simulated start
    duration_s: float | None  # None: until the end of the run
    arg: float = math.nan

    @property
    def spec(self) -> KindSpec:
        return KINDS[self.kind]

    @property
    def end_s(self) -> float:
        return math.inf if self.duration_s is None else self.t_s + self.duration_s

    @property
    def text(self) -> str:
        out = f"{self.kind}@{self.t_s:g}"
        if self.duration_s is not None:
            out += f"+{self.duration_s:g}"
        if math.isfinite(self.arg):
            out += f":{self.arg:g}"
        return out

    def active(self, t_s: float) -> bool:
        return self.t_s <= t_s < self.end_s


def _number(text: str, what: str, spec: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise FaultError(f"--fault {spec}: {what} {text!r} is not a number") from None
    if not math.isfinite(v):
        raise FaultError(f"--fault {spec}: {what} {text!r} must be finite")
    return v


def parse_fault(spec: str) -> Fault:
    """``KIND@T[+DURATION][:ARG]`` to a ``Fault``; a bad spec raises ``FaultError`` naming what is allowed."""
    m = _SPEC.match(spec.strip())
    if m is None:
        raise FaultError(f"--fault {spec}: expected KIND@T[+DURATION][:ARG] in simulated seconds, e.g. "
                         "mti-unplug@60+5; kinds: " + ", ".join(KINDS))
    kind = m["kind"]
    ks = KINDS.get(kind)
    if ks is None:
        raise FaultError(f"--fault {spec}: unknown kind {kind!r}; kinds: {', '.join(KINDS)}")
    t = _number(m["t"], "the start", spec)
    if t < 0:
        raise FaultError(f"--fault {spec}: the start {t:g} s must be >= 0")
    d: float | None
    if m["d"] is not None:
        d = _number(m["d"], "the duration", spec)
        if not d > 0:
            raise FaultError(f"--fault {spec}: the duration {d:g} s must be > 0")
    elif ks.needs_duration:
        raise FaultError(f"--fault {spec}: {kind} needs a duration (KIND@T+DURATION)")
    else:
        d = ks.default_duration_s
    arg = math.nan
    if m["arg"] is not None:
        if not ks.arg_name:
            raise FaultError(f"--fault {spec}: {kind} takes no :ARG")
        arg = _number(m["arg"], ks.arg_name, spec)
        if not ks.arg_lo <= arg <= ks.arg_hi:
            raise FaultError(f"--fault {spec}: {ks.arg_name} {arg:g} outside [{ks.arg_lo:g}, {ks.arg_hi:g}]")
    elif ks.arg_name:
        arg = ks.arg_default
    return Fault(kind, t, d, arg)


def parse_faults(specs: Iterable[str]) -> tuple[Fault, ...]:
    """Several specs; two windows of one kind that overlap are refused (which one would end the fault?)."""
    faults = tuple(sorted((parse_fault(s) for s in specs), key=lambda f: (f.t_s, f.kind)))
    for i, a in enumerate(faults):
        for b in faults[i + 1:]:
            if a.kind == b.kind and b.t_s < a.end_s:
                raise FaultError(f"--fault {a.text} and {b.text}: two {a.kind} windows overlap")
    return faults


@dataclass(frozen=True, slots=True)
class FaultEvent:
    """A fault starting (``begin``) or ending at a step."""

    fault: Fault
    begin: bool


class FaultPlan:
    """The faults of a run on the step grid: ``events_at(k)`` is what starts or ends at step k (cheap when
    nothing does: one comparison), ``paced(k)`` whether step k lies in a paced window."""

    def __init__(self, faults: Sequence[Fault], dt_s: float) -> None:
        self.faults = tuple(faults)
        self.dt_s = dt_s
        events: dict[int, list[FaultEvent]] = {}
        self._paced: list[tuple[int, float]] = []  # [k_begin, k_end) of each paced window
        for f in self.faults:
            k0 = round(f.t_s / dt_s)
            events.setdefault(k0, []).append(FaultEvent(f, True))
            k1 = math.inf if f.duration_s is None else round(f.end_s / dt_s)
            if math.isfinite(k1):
                # a zero-length window (clock-jump) still begins before it ends
                events.setdefault(max(int(k1), k0), []).append(FaultEvent(f, False))
            if f.spec.paced:
                k_end = k1 + round(PACE_AFTER_S / dt_s)
                k_begin = max(0, k0 - round(PACE_BEFORE_S / dt_s))
                self._paced.append((k_begin, k_end))
                events.setdefault(k_begin, [])
                if math.isfinite(k_end):
                    events.setdefault(int(k_end), [])  # a step where the pacing changes
        self._events = events
        self._keys = sorted(events)
        self._next = 0

    @property
    def next_k(self) -> float:
        """The next step with events (inf: none left)."""
        return self._keys[self._next] if self._next < len(self._keys) else math.inf

    def events_at(self, k: int) -> list[FaultEvent]:
        """The events due at step k (and at any step skipped before it), in order: ends before begins."""
        out: list[FaultEvent] = []
        while self._next < len(self._keys) and self._keys[self._next] <= k:
            key = self._keys[self._next]
            evs = self._events[key]
            # windows that end here first, then those that begin, then the zero-length ones begun here
            starts_here = {id(e.fault) for e in evs if e.begin}
            out += [e for e in evs if not e.begin and id(e.fault) not in starts_here]
            out += [e for e in evs if e.begin]
            out += [e for e in evs if not e.begin and id(e.fault) in starts_here]
            self._next += 1
        return out

    def paced(self, k: int) -> bool:
        return any(a <= k < b for a, b in self._paced)

    def __bool__(self) -> bool:
        return bool(self.faults)


def kinds_table() -> str:
    """The kinds, for --help."""
    return "\n".join(f"  {k:<20} {v.description}" + (f" (:{v.arg_name}, default {v.arg_default:g})"
                                                      if v.arg_name and math.isfinite(v.arg_default) else "")
                     for k, v in KINDS.items())


def corrupt_bytes(data: bytes, rate: float, rng: object) -> tuple[bytes, int]:
    """``data`` with each byte XORed with a random non-zero byte with probability ``rate`` (``rng``: a
    ``numpy.random.Generator``); returns the bytes and how many were changed. A line noise model: a
    single corrupted byte always breaks an 8-bit sum or XOR checksum, two in one frame may not."""
    g: np.random.Generator = rng  # type: ignore[assignment]
    n = int(g.binomial(len(data), rate)) if data and rate > 0.0 else 0
    if n == 0:
        return data, 0
    buf = bytearray(data)
    where = g.choice(len(buf), size=min(n, len(buf)), replace=False)
    for i, x in zip(where, g.integers(1, 256, size=where.size), strict=True):
        buf[int(i)] ^= int(x)
    return bytes(buf), int(where.size)
