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
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from app.mission import MissionError
from app.mission_files import MissionPlan, read_mission
from drivers.mavlink_signing import SigningKeyError, load_key
from drivers.uri import UriError
from tools.cli import ToolError
from tools.gcs.client import DEFAULT_LINK, PARAM_ID_MAX_LEN, GcsClient, GcsError, ParamRefusedError
from tools.gcs.session import FlyNarrator, fly_mission, fmt_state, status_line

DEFAULT_TIMEOUT_S = 4 * 3600.0  # a long mission with the 1800 s circle manoeuvre still fits
DEFAULT_LINK_TIMEOUT_S = 5.0  # MAVSDK gives up after 3 s without a heartbeat; a little more patience here
DEFAULT_CONNECT_TIMEOUT_S = 30.0  # time for a vehicle (or SITL) that is still starting up
WATCH_TTY_PERIOD_S = 0.25
WATCH_LINE_PERIOD_S = 1.0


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


def run_fly(args: argparse.Namespace) -> int:
    assignments = parse_assignments(args.param, "--param")
    _positive(args.timeout_s, "--timeout-s")
    _positive(args.link_timeout_s, "--link-timeout-s")
    plan = _read_plan(args.plan)
    n = len(plan.items)
    out = sys.stderr if args.json else sys.stdout
    t_start: list[float] = []
    narrator = FlyNarrator(lambda line: print(line, file=out, flush=True), n, lambda: t_start[0] if t_start else None)
    summary: dict[str, Any] = {"plan": str(args.plan), "link": args.link, "items_total": n, "params": {}}
    narrator.say(f"gcs fly {Path(args.plan).name}: {n} items; waiting for the vehicle on {args.link}")
    with _open(args) as client:
        try:
            ok = fly_mission(client, plan.items, narrator, t_start, assignments=assignments,
                             connect_timeout_s=args.connect_timeout_s, timeout_s=args.timeout_s,
                             link_timeout_s=args.link_timeout_s, summary=summary)
        except KeyboardInterrupt:
            # a script's Ctrl-C is not a reason to disarm a vehicle under way: say what it is left doing
            print(f"hrc-auv gcs fly: interrupted; the vehicle is left {fmt_state(client.state)}", file=sys.stderr)
            raise
    if not ok:
        print(f"hrc-auv gcs fly: FAILED: {summary['reason']}", file=sys.stderr, flush=True)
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
