"""What ``hrc-auv gcs`` does with a ``GcsClient``: fly a plan to its end (``fly_mission``), narrating the
vehicle's events as lines (``FlyNarrator``), and the texts of its state (``fmt_state``, ``status_line``,
``current_json``). Nothing here prints: lines go to the callback the caller gives."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from drivers.vocab.messages import MissionItem
from tools.gcs.client import (
    CurrentEstimate,
    CurrentUpdated,
    FlightResult,
    GcsClient,
    GcsError,
    ItemReached,
    MissionCurrentChanged,
    StateChanged,
    StatusText,
    VehicleEvent,
    VehicleState,
    follow_mission,
    mav,
    severity_name,
)

CURRENT_PRINT_MIN_MPS = 0.01  # a current estimate is said again when it moves this much...
CURRENT_PRINT_MIN_DEG = 5.0  # ...or turns this much...
CURRENT_PRINT_PERIOD_S = 5.0  # ...but not more often than this (a live filter changes every sample)
STALE_HEARTBEAT_S = 3.0  # the status line flags the link from here on


def fmt_current(c: CurrentEstimate) -> str:
    if not c.known:
        return "current not estimated yet"
    extra = f", pos std {c.pos_std_m:.1f} m" if math.isfinite(c.pos_std_m) else ""
    return f"current {c.speed_mps:.2f} m/s towards {c.dir_deg:03.0f} deg{extra}"


def fmt_state(s: VehicleState) -> str:
    return f"{s.state_name}, {'armed' if s.armed else 'disarmed'}, {s.system_status_name}"


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


def current_json(c: CurrentEstimate) -> dict[str, Any] | None:
    if not c.known and not math.isfinite(c.north_mps):
        return None
    return {"speed_mps": _finite_or_none(c.speed_mps), "dir_deg": _finite_or_none(c.dir_deg),
            "north_mps": _finite_or_none(c.north_mps), "east_mps": _finite_or_none(c.east_mps),
            "std_mps": _finite_or_none(c.std_mps), "pos_std_m": _finite_or_none(c.pos_std_m)}


class FlyNarrator:
    """Turns the vehicle's events into one line each, handed to ``write``; the current estimate only when it
    has moved. Lines after the mission's start are stamped with the time since it."""

    def __init__(self, write: Callable[[str], None], n_items: int, t_start_s: Callable[[], float | None]) -> None:
        self.write = write
        self.n_items = n_items
        self.t_start_s = t_start_s  # the client's time of the mission start, None before it
        self.reached: set[int] = set()
        self.printed_current: CurrentEstimate | None = None
        self.printed_state: tuple[Any, ...] | None = None  # (state, armed, system_status) last shown

    def say(self, text: str, t_s: float | None = None) -> None:
        t0 = self.t_start_s()
        stamp = f"[{max(0.0, t_s - t0):7.1f} s] " if t_s is not None and t0 is not None else ""
        self.write(stamp + text)

    def __call__(self, ev: VehicleEvent) -> None:
        if isinstance(ev, StatusText):
            sev = "" if ev.severity > mav.MAV_SEVERITY_WARNING else f" {severity_name(ev.severity)}"
            self.say(f"vehicle{sev}: {ev.text}", ev.t_s)
        elif isinstance(ev, StateChanged):
            if (ev.state, ev.armed, ev.system_status) == self.printed_state:
                return
            self.printed_state = (ev.state, ev.armed, ev.system_status)
            state = ev.state.name if ev.state is not None else "?"
            status = VehicleState(system_status=ev.system_status).system_status_name
            self.say(f"state {state} ({'armed' if ev.armed else 'disarmed'}, {status})", ev.t_s)
        elif isinstance(ev, MissionCurrentChanged):
            if ev.seq < self.n_items and ev.seq not in self.reached:
                self.say(f"heading for item {ev.seq}", ev.t_s)
        elif isinstance(ev, ItemReached):
            self.reached.add(ev.seq)
            self.say(f"item {ev.seq} reached ({len(self.reached)}/{self.n_items})", ev.t_s)
        elif isinstance(ev, CurrentUpdated) and self._moved(ev.estimate):
            self.printed_current = ev.estimate
            self.say(fmt_current(ev.estimate), ev.t_s)

    def _moved(self, c: CurrentEstimate) -> bool:
        last = self.printed_current
        if not c.known:
            return False
        if last is None:
            return True
        turn_deg = abs((c.dir_deg - last.dir_deg + 180.0) % 360.0 - 180.0)
        return (c.t_s - last.t_s >= CURRENT_PRINT_PERIOD_S
                and (abs(c.speed_mps - last.speed_mps) >= CURRENT_PRINT_MIN_MPS or turn_deg >= CURRENT_PRINT_MIN_DEG))


def fly_mission(client: GcsClient, items: Sequence[MissionItem], narrator: FlyNarrator,
                t_start: list[float], *, assignments: Sequence[tuple[str, float]], connect_timeout_s: float,
                timeout_s: float, link_timeout_s: float, summary: dict[str, Any]) -> bool:
    """Connect, wait for a position, set ``assignments`` (each echoed), upload ``items``, arm, start and follow
    the mission to its end; ``summary`` filled with what happened (the JSON of ``hrc-auv gcs fly``), the
    mission's start appended to ``t_start`` (the client's time). True when every item was reached and the
    vehicle reported COMPLETE. A Ctrl-C is let through, the vehicle left as it is."""
    n = len(items)
    result: FlightResult | None = None
    reason = ""

    def flush_events() -> None:
        for ev in client.poll():
            narrator(ev)

    try:
        sysid = client.connect(connect_timeout_s)
        summary["sysid"] = sysid
        narrator.say(f"connected to vehicle {sysid}: {fmt_state(client.state)}")
        pos = client.wait_position(connect_timeout_s)
        narrator.say(f"vehicle position {pos.lat_deg:.6f}, {pos.lon_deg:.6f}: navigation running")
        narrator.printed_state = (client.state.mission_state, client.state.armed, client.state.system_status)
        for pid, value in assignments:
            got = client.param_set(pid, value)
            summary["params"][pid] = got
            narrator.say(f"param {pid} = {got:.7g} (echoed)")
        client.upload_mission(items)
        flush_events()
        narrator.say(f"mission uploaded: {n} items")
        client.arm()
        flush_events()
        narrator.say("armed")
        client.start_mission()
        t_start.append(client.elapsed_s())
        narrator.say("mission started", client.elapsed_s())
        result = follow_mission(client, n, timeout_s=timeout_s, link_timeout_s=link_timeout_s, on_event=narrator)
        reason = result.reason
    except GcsError as e:
        flush_events()
        reason = str(e)
    ok = result is not None and result.ok
    s = client.state
    reached = result.reached if result is not None else {}
    summary.update({
        "ok": ok, "reason": reason,
        "items_reached": [{"seq": k, "t_s": round(v, 2)} for k, v in sorted(reached.items())],
        "not_reached": [i for i in range(n) if i not in reached],
        "final_state": s.state_name, "armed": s.armed, "system_status": s.system_status_name,
        "duration_s": round(result.duration_s, 2) if result is not None else None,
        "current": current_json(s.current),
        "statustexts": [{"t_s": round(t.t_s - (t_start[0] if t_start else 0.0), 2),
                         "severity": severity_name(t.severity), "text": t.text} for t in s.texts],
    })
    last_current = fmt_current(s.current)
    if ok and result is not None:
        narrator.say(f"OK: {reason} in {result.duration_s:.1f} s; {last_current}")
    elif "sysid" in summary:  # connected: say how far it got
        narrator.say(f"items reached: {len(reached)}/{n}; vehicle {summary['final_state']}; {last_current}")
    return ok


def status_line(client: GcsClient, t_s: float) -> str:
    s = client.state
    item = "item -" if s.mission_seq is None else f"item {s.mission_seq}" + (
        f"/{s.mission_total}" if s.mission_total is not None else "")
    if s.position is not None:
        p = s.position
        hdg = f"  hdg {p.heading_deg:03.0f}" if math.isfinite(p.heading_deg) else ""
        where = f"{p.lat_deg:.6f} {p.lon_deg:.6f}  depth {p.depth_m:4.1f} m{hdg}"
    else:
        where = "position -"
    line = (f"{t_s:6.0f} s  {s.state_name:<10} {'ARMED' if s.armed else 'disarmed':<8}  {item:<9}  {where}  "
            f"{fmt_current(s.current)}  {s.system_status_name}")
    age = client.heartbeat_age_s()
    return line + (f"  NO HEARTBEAT for {age:.0f} s" if age > STALE_HEARTBEAT_S else "")
