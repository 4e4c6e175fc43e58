"""``hrc-auv gcs``: a scriptable ground station: fly a plan, get and set parameters, watch the vehicle.

    hrc-auv gcs fly PLAN [--link URI] [--param NAME=VALUE ...] [--timeout-s S] [--json]
    hrc-auv gcs params [--link URI] [--set NAME=VALUE ...] [--json]
    hrc-auv gcs watch [--link URI] [--duration-s S]

The link is a transport URI (udpin:127.0.0.1:14550 by default, where the vehicle sends; udpout:HOST:PORT,
tcp:HOST:PORT, serial:DEVICE:BAUD). ``--signing-key FILE``: MAVLink 2 signing with the vehicle's key file (a
passphrase on one line, or 32 raw bytes: drivers/mavlink_signing.py), for a vehicle that refuses unsigned
messages (``links.gcs.signing_key_file``). Exit status: 0 done; 1 the vehicle refused or failed (a parameter or a
mission refused, ABORT, link lost, timeout), with the reason on stderr; 2 a refused input (a bad plan file,
option or link) before anything was sent.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

from app.mission import MissionError
from app.mission_files import MissionPlan, read_mission
from drivers.mavlink_signing import SigningKeyError, load_key
from drivers.uri import UriError
from tools.cli import ToolError
from tools.gcs_client import (
    DEFAULT_LINK,
    PARAM_ID_MAX_LEN,
    CurrentEstimate,
    CurrentUpdated,
    FlightResult,
    GcsClient,
    GcsError,
    ItemReached,
    MissionCurrentChanged,
    ParamRefusedError,
    StateChanged,
    StatusText,
    VehicleEvent,
    VehicleState,
    follow_mission,
    mav,
    severity_name,
)

DEFAULT_TIMEOUT_S = 4 * 3600.0  # a long mission with the 1800 s circle manoeuvre still fits
DEFAULT_LINK_TIMEOUT_S = 5.0  # MAVSDK gives up after 3 s without a heartbeat; a little more patience here
DEFAULT_CONNECT_TIMEOUT_S = 30.0  # time for a vehicle (or SITL) that is still starting up
CURRENT_PRINT_MIN_MPS = 0.01  # a current estimate is printed again when it moves this much...
CURRENT_PRINT_MIN_DEG = 5.0  # ...or turns this much...
CURRENT_PRINT_PERIOD_S = 5.0  # ...but not more often than this (a live filter changes every sample)
WATCH_TTY_PERIOD_S = 0.25
WATCH_LINE_PERIOD_S = 1.0
STALE_HEARTBEAT_S = 3.0  # watch flags the link from here on


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("gcs", help="a scriptable ground station: fly a plan, get and set parameters, watch",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    gsub = p.add_subparsers(dest="gcs_command", required=True, metavar="ACTION")

    fly = gsub.add_parser("fly", help="upload a plan, set parameters, arm, start and follow it to its end",
                          description="Upload a QGC .plan or QGC WPL 110 file, set parameters (each echoed), arm, "
                          "start, and follow the mission: exit 0 only when every item was reached and the vehicle "
                          "reports COMPLETE; 1 on ABORT, link loss or timeout.")
    fly.add_argument("plan", metavar="PLAN", help="QGC .plan or QGC WPL 110 mission file")
    _link_options(fly)
    fly.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                     help="set a vehicle parameter before the upload (repeatable), e.g. CID_DURATION_S=120")
    fly.add_argument("--timeout-s", type=float, default=DEFAULT_TIMEOUT_S,
                     help="give up when the mission has not ended this long after its start, s (default %(default)g)")
    fly.add_argument("--link-timeout-s", type=float, default=DEFAULT_LINK_TIMEOUT_S,
                     help="the link counts as lost after this long without a vehicle HEARTBEAT, s "
                     "(default %(default)g)")
    fly.add_argument("--json", action="store_true",
                     help="print a JSON summary on stdout at the end (progress goes to stderr)")
    fly.set_defaults(func=run_fly)

    params = gsub.add_parser("params", help="print the vehicle's parameter table, or set values",
                             description="Without --set: every parameter (id, value) in the vehicle's order. "
                             "With --set: each value set and its echo printed; exit 1 if the vehicle refused one.")
    _link_options(params)
    params.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", dest="assign",
                        help="set a parameter (repeatable)")
    params.add_argument("--json", action="store_true", help="print the result as one JSON object")
    params.set_defaults(func=run_params)

    watch = gsub.add_parser("watch", help="a live one-line status of the vehicle",
                            description="State, armed, mission item, position, depth and current estimate: "
                            "rewritten in place on a terminal, one line per second otherwise.")
    _link_options(watch)
    watch.add_argument("--duration-s", type=float, default=None, help="stop after this long, s (default: Ctrl-C)")
    watch.set_defaults(func=run_watch)


def _link_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--link", default=DEFAULT_LINK, metavar="URI",
                   help="MAVLink link to the vehicle (default %(default)s, where the vehicle sends by default)")
    p.add_argument("--sysid", type=int, default=255,
                   help="this ground station's system id (the vehicle obeys 255 and 245 by default)")
    p.add_argument("--connect-timeout-s", type=float, default=DEFAULT_CONNECT_TIMEOUT_S,
                   help="how long to wait for the vehicle's first HEARTBEAT, s (default %(default)g)")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="sign with this MAVLink 2 key file, the vehicle's (a passphrase on one line, hashed with "
                   "SHA-256 as MAVProxy and QGroundControl do, or 32 raw bytes); unsigned and wrongly signed "
                   "messages from the vehicle are then dropped")


# --------------------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------------------


def parse_assignments(texts: Sequence[str], option: str) -> list[tuple[str, float]]:
    """``NAME=VALUE`` options as (id, value), each id once; ToolError naming the one that is wrong."""
    out: list[tuple[str, float]] = []
    for text in texts:
        name, sep, value_text = text.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ToolError(f"{option} {text!r}: expected NAME=VALUE, e.g. HDG_KP=0.5")
        if len(name) > PARAM_ID_MAX_LEN or not name.isascii():
            raise ToolError(f"{option} {text!r}: a parameter id is at most {PARAM_ID_MAX_LEN} ASCII characters")
        try:
            value = float(value_text)
        except ValueError:
            raise ToolError(f"{option} {text!r}: {value_text!r} is not a number") from None
        if not math.isfinite(value):
            raise ToolError(f"{option} {text!r}: the value must be a finite number")
        if any(n == name for n, _ in out):
            raise ToolError(f"{option} {name}: given twice")
        out.append((name, value))
    return out


def _positive(value: float | None, option: str) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ToolError(f"{option} {value}: must be a positive number of seconds")


def _open(args: argparse.Namespace) -> GcsClient:
    _positive(args.connect_timeout_s, "--connect-timeout-s")
    if not 1 <= args.sysid <= 255:
        raise ToolError(f"--sysid {args.sysid}: allowed 1 to 255")
    key = None
    if args.signing_key is not None:
        try:
            key = load_key(args.signing_key)
        except SigningKeyError as e:
            raise ToolError(f"--signing-key: {e}") from None
    try:
        return GcsClient(args.link, source_system=args.sysid, signing_key=key)
    except UriError as e:
        raise ToolError(f"--link: {e}") from None
    except GcsError as e:
        raise ToolError(f"--link: {e}") from None


def _read_plan(path: str) -> MissionPlan:
    try:
        plan = read_mission(path)
    except MissionError as e:
        raise ToolError(f"{path}: {e}") from None
    if not plan.items:
        raise ToolError(f"{path}: the plan has no mission items")
    return plan


# --------------------------------------------------------------------------------------------------
# Formatting
# --------------------------------------------------------------------------------------------------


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


class FlyPrinter:
    """Turns the vehicle's events into one line each; the current estimate only when it has moved."""

    def __init__(self, out: TextIO, n_items: int, t_start_s: Callable[[], float | None]) -> None:
        self.out = out
        self.n_items = n_items
        self.t_start_s = t_start_s  # the client's time of the mission start, None before it
        self.reached: set[int] = set()
        self.printed_current: CurrentEstimate | None = None
        self.printed_state: tuple[Any, ...] | None = None  # (state, armed, system_status) last shown

    def say(self, text: str, t_s: float | None = None) -> None:
        t0 = self.t_start_s()
        stamp = f"[{max(0.0, t_s - t0):7.1f} s] " if t_s is not None and t0 is not None else ""
        print(stamp + text, file=self.out, flush=True)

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


# --------------------------------------------------------------------------------------------------
# gcs fly
# --------------------------------------------------------------------------------------------------


def run_fly(args: argparse.Namespace) -> int:
    assignments = parse_assignments(args.param, "--param")
    _positive(args.timeout_s, "--timeout-s")
    _positive(args.link_timeout_s, "--link-timeout-s")
    plan = _read_plan(args.plan)
    n = len(plan.items)
    out = sys.stderr if args.json else sys.stdout
    t_start: list[float] = []
    printer = FlyPrinter(out, n, lambda: t_start[0] if t_start else None)
    summary: dict[str, Any] = {"plan": str(args.plan), "link": args.link, "items_total": n, "params": {}}
    result: FlightResult | None = None
    reason = ""
    printer.say(f"gcs fly {Path(args.plan).name}: {n} items; waiting for the vehicle on {args.link}")
    with _open(args) as client:
        def flush_events() -> None:
            for ev in client.poll():
                printer(ev)

        try:
            sysid = client.connect(args.connect_timeout_s)
            summary["sysid"] = sysid
            printer.say(f"connected to vehicle {sysid}: {fmt_state(client.state)}")
            pos = client.wait_position(args.connect_timeout_s)
            printer.say(f"vehicle position {pos.lat_deg:.6f}, {pos.lon_deg:.6f}: navigation running")
            printer.printed_state = (client.state.mission_state, client.state.armed, client.state.system_status)
            for pid, value in assignments:
                got = client.param_set(pid, value)
                summary["params"][pid] = got
                printer.say(f"param {pid} = {got:.7g} (echoed)")
            client.upload_mission(plan.items)
            flush_events()
            printer.say(f"mission uploaded: {n} items")
            client.arm()
            flush_events()
            printer.say("armed")
            client.start_mission()
            t_start.append(client.elapsed_s())
            printer.say("mission started", client.elapsed_s())
            result = follow_mission(client, n, timeout_s=args.timeout_s, link_timeout_s=args.link_timeout_s,
                                    on_event=printer)
            reason = result.reason
        except GcsError as e:
            flush_events()
            reason = str(e)
        except KeyboardInterrupt:
            # a script's Ctrl-C is not a reason to disarm a vehicle under way: say what it is left doing
            print(f"hrc-auv gcs fly: interrupted; the vehicle is left {fmt_state(client.state)}", file=sys.stderr)
            raise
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
        printer.say(f"OK: {reason} in {result.duration_s:.1f} s; {last_current}")
    else:
        if "sysid" in summary:  # connected: say how far it got
            printer.say(f"items reached: {len(reached)}/{n}; vehicle {summary['final_state']}; {last_current}")
        print(f"hrc-auv gcs fly: FAILED: {reason}", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps(summary), flush=True)
    return 0 if ok else 1


# --------------------------------------------------------------------------------------------------
# gcs params
# --------------------------------------------------------------------------------------------------


def run_params(args: argparse.Namespace) -> int:
    assignments = parse_assignments(args.assign, "--set")
    with _open(args) as client:
        try:
            client.connect(args.connect_timeout_s)
            if not assignments:
                table = client.params_list()
                if args.json:
                    print(json.dumps({"params": table}))
                else:
                    width = max((len(k) for k in table), default=0)
                    for pid, value in table.items():
                        print(f"{pid:<{width}}  {value:.7g}")
                return 0
            results = []
            for pid, value in assignments:
                try:
                    got = client.param_set(pid, value)
                    results.append({"id": pid, "requested": value, "value": got, "ok": True, "reason": None})
                    if not args.json:
                        print(f"{pid} = {got:.7g} (echoed)", flush=True)
                except ParamRefusedError as e:
                    kept = None if math.isnan(e.kept) else e.kept
                    results.append({"id": pid, "requested": value, "value": kept, "ok": False, "reason": str(e)})
                    print(f"hrc-auv gcs params: {e}", file=sys.stderr, flush=True)
        except GcsError as e:
            print(f"hrc-auv gcs params: {e}", file=sys.stderr)
            return 1
    if args.json:
        print(json.dumps({"set": results}))
    return 0 if all(r["ok"] for r in results) else 1


# --------------------------------------------------------------------------------------------------
# gcs watch
# --------------------------------------------------------------------------------------------------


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


def run_watch(args: argparse.Namespace) -> int:
    _positive(args.duration_s, "--duration-s")
    tty = sys.stdout.isatty()
    period_s = WATCH_TTY_PERIOD_S if tty else WATCH_LINE_PERIOD_S
    with _open(args) as client:
        try:
            print(f"gcs watch: waiting for the vehicle on {args.link}", file=sys.stderr, flush=True)
            sysid = client.connect(args.connect_timeout_s)
            print(f"gcs watch: vehicle {sysid}", file=sys.stderr, flush=True)
        except GcsError as e:
            print(f"hrc-auv gcs watch: {e}", file=sys.stderr)
            return 1
        t0 = time.monotonic()
        end = t0 + args.duration_s if args.duration_s is not None else math.inf
        width = 0
        try:
            while True:
                now = time.monotonic()
                line = status_line(client, now - t0)
                if tty:
                    # rewrite in place; pad with spaces over whatever a longer previous line left
                    sys.stdout.write("\r" + line.ljust(width))
                    sys.stdout.flush()
                    width = max(width, len(line))
                else:
                    print(line, flush=True)
                if now >= end:
                    break
                client.poll(min(period_s, max(0.0, end - now)))
        except KeyboardInterrupt:
            pass  # Ctrl-C is how a watch without --duration-s ends
        finally:
            if tty:
                sys.stdout.write("\n")
    return 0
