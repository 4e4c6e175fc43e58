"""Mission files: QGroundControl ``.plan`` (JSON) and ``QGC WPL 110`` text, parsed and written.

Depth convention (both formats): the altitude field carries depth as a negative altitude,
``alt = -depth_m``, in frame MAV_FRAME_GLOBAL_RELATIVE_ALT (3): 5 m deep is ``alt = -5``. Frames
GLOBAL (0, sea level taken as the surface) and the ``_INT`` variants (5, 6) read the same way; non-
positional commands may use MAV_FRAME_MISSION (2). A positive altitude is refused (QGC's default of
+50 m would otherwise read as a depth of -50 m). NAV_LOITER_TIME at lat = lon = 0 means "stop here".

In ``QGC WPL 110`` files the line with index 0 is the home position (as ArduPilot, MAVProxy and QGC
write them); mission items follow from index 1 and are numbered from 0 here. A ``.plan`` file's
``plannedHomePosition`` is the home. Every refusal is a ``MissionError`` naming the item (its
``seq``, the JSON path or the line), the rule broken and a MAV_MISSION_RESULT code.

The parsers and formatters are pure (text in, text out); ``read_mission``/``write_mission`` are the
thin file helpers.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from app.mission import MissionError, MissionResult, command_name
from drivers.vocab.messages import MissionCommand, MissionItem

WPL_HEADER = "QGC WPL 110"
POSITION_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                             mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
ALTITUDE_TOLERANCE_M = 0.01  # a hair above the surface from rounding is still the surface


@dataclass(frozen=True, slots=True)
class MissionPlan:
    """A mission as a file holds it: items (numbered from 0) and the home position, if any."""

    items: tuple[MissionItem, ...]
    home_lat_deg: float = math.nan
    home_lon_deg: float = math.nan
    home_alt_m: float = 0.0

    @property
    def has_home(self) -> bool:
        return math.isfinite(self.home_lat_deg) and math.isfinite(self.home_lon_deg)


# --------------------------------------------------------------------------------------------------
# Items <-> the seven MAVLink params
# --------------------------------------------------------------------------------------------------


def waypoint(seq: int, lat_deg: float, lon_deg: float, depth_m: float = 0.0, *, hold_s: float = 0.0,
             acceptance_radius_m: float = 0.0) -> MissionItem:
    """A NAV_WAYPOINT item (param1 hold s, param2 acceptance radius m)."""
    return MissionItem(seq=seq, command=int(MissionCommand.NAV_WAYPOINT), lat_deg=lat_deg, lon_deg=lon_deg,
                       depth_m=depth_m, acceptance_radius_m=acceptance_radius_m, hold_s=hold_s,
                       params=(hold_s, acceptance_radius_m, 0.0, 0.0))


def loiter_time(seq: int, lat_deg: float, lon_deg: float, stop_s: float, depth_m: float = 0.0) -> MissionItem:
    """A NAV_LOITER_TIME item: go to lat/lon (0, 0: here), then stop with the thruster off for ``stop_s``."""
    return MissionItem(seq=seq, command=int(MissionCommand.NAV_LOITER_TIME), lat_deg=lat_deg, lon_deg=lon_deg,
                       depth_m=depth_m, hold_s=stop_s, params=(stop_s, 0.0, 0.0, 0.0))


def change_speed(seq: int, speed_mps: float) -> MissionItem:
    """A DO_CHANGE_SPEED item (param1 speed type 1 = ground speed, param2 speed m/s, param3 -1 throttle)."""
    return MissionItem(seq=seq, command=int(MissionCommand.DO_CHANGE_SPEED), lat_deg=0.0, lon_deg=0.0,
                       params=(1.0, speed_mps, -1.0, 0.0))


def return_to_launch(seq: int) -> MissionItem:
    return MissionItem(seq=seq, command=int(MissionCommand.NAV_RETURN_TO_LAUNCH), lat_deg=0.0, lon_deg=0.0)


def _positional(command: int) -> bool:
    return command in (MissionCommand.NAV_WAYPOINT, MissionCommand.NAV_LOITER_TIME)


def item_from_params(seq: int, command: int, frame: int, p: list[float], where: str) -> MissionItem:
    """One item from MAVLink's (command, frame, param1..7), with the depth convention applied."""
    if command not in {int(c) for c in MissionCommand}:
        supported = ", ".join(f"{c.name} ({int(c)})" for c in MissionCommand)
        raise MissionError(seq, "unsupported command", MissionResult.UNSUPPORTED,
                           f"{where}: command {command} ({command_name(command)}) is not supported by this "
                           f"vehicle; supported: {supported}")
    lat, lon, alt = p[4], p[5], p[6]
    if _positional(command) or command == MissionCommand.NAV_RETURN_TO_LAUNCH:
        rtl = command == MissionCommand.NAV_RETURN_TO_LAUNCH
        allowed = POSITION_FRAMES | ({mavlink.MAV_FRAME_MISSION} if rtl else set())
    else:
        allowed = POSITION_FRAMES | {mavlink.MAV_FRAME_MISSION}
    if frame not in allowed:
        raise MissionError(seq, "frame", MissionResult.UNSUPPORTED_FRAME,
                           f"{where}: frame {frame} is not supported for {command_name(command)}; use "
                           f"MAV_FRAME_GLOBAL_RELATIVE_ALT (3) with alt = -depth_m")
    depth = 0.0
    if _positional(command):
        for name, v, lo, hi, code in (("latitude", lat, -90.0, 90.0, MissionResult.INVALID_PARAM5_X),
                                      ("longitude", lon, -180.0, 180.0, MissionResult.INVALID_PARAM6_Y)):
            if not (math.isfinite(v) and lo <= v <= hi):
                raise MissionError(seq, name, code, f"{where}: {command_name(command)} {name} {v} deg is outside "
                                   f"[{lo:g}, {hi:g}] deg")
        if not math.isfinite(alt):
            raise MissionError(seq, "depth", MissionResult.INVALID_PARAM7,
                               f"{where}: altitude (param7) {alt} is not a number; it carries -depth_m")
        if alt > ALTITUDE_TOLERANCE_M:
            raise MissionError(seq, "depth convention", MissionResult.INVALID_PARAM7,
                               f"{where}: altitude +{alt:g} m is above the surface: this vehicle reads the altitude "
                               f"as -depth_m (negative below the surface, 0 at the surface)")
        depth = max(0.0, -alt)
    params = (p[0], p[1], p[2], p[3])
    hold = p[0] if _positional(command) else 0.0
    radius = p[1] if command == MissionCommand.NAV_WAYPOINT else 0.0
    return MissionItem(seq=seq, command=command, lat_deg=lat if _positional(command) else 0.0,
                       lon_deg=lon if _positional(command) else 0.0, depth_m=depth,
                       acceptance_radius_m=radius, hold_s=hold, params=params)


def item_to_params(it: MissionItem) -> tuple[int, list[float]]:
    """(frame, param1..7) of an item, the inverse of ``item_from_params``."""
    p = [float(v) for v in it.params]
    if it.command == MissionCommand.NAV_WAYPOINT:
        p[0], p[1] = it.hold_s, it.acceptance_radius_m
    elif it.command == MissionCommand.NAV_LOITER_TIME:
        p[0] = it.hold_s
    if _positional(it.command):
        alt = -it.depth_m if it.depth_m != 0.0 else 0.0
        return mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, [*p, it.lat_deg, it.lon_deg, alt]
    if it.command == MissionCommand.NAV_RETURN_TO_LAUNCH:
        return mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, [*p, 0.0, 0.0, 0.0]
    return mavlink.MAV_FRAME_MISSION, [*p, 0.0, 0.0, 0.0]


# --------------------------------------------------------------------------------------------------
# QGroundControl .plan (JSON)
# --------------------------------------------------------------------------------------------------


def _num(v: Any, seq: int, where: str, what: str) -> float:
    if v is None:  # QGC writes null for "unset" (e.g. the yaw of a waypoint)
        return math.nan
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise MissionError(seq, "item format", MissionResult.ERROR, f"{where}: {what} {v!r} is not a number")
    try:
        return float(v)
    except OverflowError:  # a JSON integer has no size limit; float() of 10**400 raises (make fuzz)
        raise MissionError(seq, "item format", MissionResult.ERROR,
                           f"{where}: {what} is an integer beyond any float") from None


def parse_plan(text: str, source: str = "plan") -> MissionPlan:
    """A QGroundControl ``.plan`` document. Refuses with a MissionError naming the item and the rule."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise MissionError(-1, "JSON", MissionResult.ERROR,
                           f"{source}: not valid JSON at line {e.lineno} column {e.colno}: {e.msg} "
                           "(a truncated or hand-edited file?)") from None
    except RecursionError:  # json recurses per nested array or object (make fuzz: 100 000 '[')
        raise MissionError(-1, "JSON", MissionResult.ERROR, f"{source}: not a plan: arrays or objects nested "
                           "too deep") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise MissionError(-1, "file type", MissionResult.ERROR,
                           f"{source}: not a QGroundControl plan (expected an object with \"fileType\": \"Plan\")")
    mission = doc.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise MissionError(-1, "file format", MissionResult.ERROR, f"{source}: no \"mission\": {{\"items\": [...]}}")
    items: list[MissionItem] = []
    for i, raw in enumerate(mission["items"]):
        where = f"{source}: mission.items[{i}]"
        if not isinstance(raw, dict):
            raise MissionError(i, "item format", MissionResult.ERROR, f"{where}: an item must be a JSON object")
        kind = raw.get("type")
        if kind != "SimpleItem":
            raise MissionError(i, "unsupported command", MissionResult.UNSUPPORTED,
                               f"{where}: item type {kind!r} is not supported (complex items such as surveys: "
                               "convert them to waypoints in QGroundControl first)")
        params = raw.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise MissionError(i, "item format", MissionResult.ERROR, f"{where}: \"params\" must be a list of 7")
        command, frame = raw.get("command"), raw.get("frame")
        if not isinstance(command, int) or isinstance(command, bool):
            raise MissionError(i, "item format", MissionResult.ERROR,
                               f"{where}: \"command\" {command!r} is not an integer")
        if not isinstance(frame, int) or isinstance(frame, bool):
            raise MissionError(i, "item format", MissionResult.ERROR,
                               f"{where}: \"frame\" {frame!r} is not an integer")
        if raw.get("autoContinue", True) is not True:
            raise MissionError(i, "autocontinue", MissionResult.INVALID,
                               f"{where}: autoContinue false is not supported: every item continues to the next")
        p = [_num(v, i, where, f"param{k + 1}") for k, v in enumerate(params)]
        items.append(item_from_params(i, command, frame, p, where))
    home = mission.get("plannedHomePosition")
    h_lat = h_lon = math.nan
    h_alt = 0.0
    if home is not None:
        if not (isinstance(home, list) and len(home) >= 2):
            raise MissionError(-1, "home", MissionResult.ERROR,
                               f"{source}: plannedHomePosition must be [lat, lon, alt], got {home!r}")
        h_lat, h_lon = _num(home[0], -1, source, "home latitude"), _num(home[1], -1, source, "home longitude")
        h_alt = _num(home[2], -1, source, "home altitude") if len(home) > 2 else 0.0
        if not (-90.0 <= h_lat <= 90.0 and -180.0 <= h_lon <= 180.0):
            raise MissionError(-1, "home", MissionResult.INVALID_PARAM5_X,
                               f"{source}: plannedHomePosition {h_lat}, {h_lon} is not a valid latitude, longitude")
    return MissionPlan(items=tuple(items), home_lat_deg=h_lat, home_lon_deg=h_lon,
                       home_alt_m=h_alt if math.isfinite(h_alt) else 0.0)


def _home(plan: MissionPlan) -> tuple[float, float, float]:
    """The plan's home, or the first positional item's position when it has none."""
    if plan.has_home:
        return plan.home_lat_deg, plan.home_lon_deg, plan.home_alt_m
    first = next((it for it in plan.items if _positional(it.command)), None)
    return (first.lat_deg, first.lon_deg, 0.0) if first is not None else (0.0, 0.0, 0.0)


def _json_num(v: float) -> float | None:
    return None if not math.isfinite(v) else v


def format_plan(plan: MissionPlan, cruise_speed_mps: float = 1.9) -> str:
    """The plan as QGroundControl writes it (it opens in QGC; depths as negative relative altitudes)."""
    items = []
    for i, it in enumerate(plan.items):
        frame, p = item_to_params(it)
        entry: dict[str, Any] = {}
        if _positional(it.command):
            entry.update({"AMSLAltAboveTerrain": None, "Altitude": p[6], "AltitudeMode": 1})
        entry.update({"autoContinue": True, "command": int(it.command), "doJumpId": i + 1, "frame": frame,
                      "params": [_json_num(v) for v in p], "type": "SimpleItem"})
        items.append(entry)
    doc = {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "HRC-AUV",
        "mission": {
            "cruiseSpeed": cruise_speed_mps,
            "firmwareType": mavlink.MAV_AUTOPILOT_GENERIC,
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": cruise_speed_mps,
            "items": items,
            "plannedHomePosition": list(_home(plan)),
            "vehicleType": mavlink.MAV_TYPE_SUBMARINE,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }
    return json.dumps(doc, indent=4) + "\n"


# --------------------------------------------------------------------------------------------------
# QGC WPL 110 (tab-separated text)
# --------------------------------------------------------------------------------------------------


def parse_wpl(text: str, source: str = "waypoints", home_first: bool = True) -> MissionPlan:
    """A ``QGC WPL 110`` file: INDEX CURRENT FRAME COMMAND P1 P2 P3 P4 LAT LON ALT AUTOCONTINUE per line."""
    lines = [(n + 1, ln) for n, ln in enumerate(text.splitlines()) if ln.strip()]
    if not lines or lines[0][1].split() != WPL_HEADER.split():
        got = lines[0][1].strip()[:40] if lines else "an empty file"
        raise MissionError(-1, "file format", MissionResult.ERROR, f"{source}: first line must be {WPL_HEADER!r}, "
                           f"got {got!r}")
    items: list[MissionItem] = []
    home = (math.nan, math.nan, 0.0)
    expected = 0
    for lineno, ln in lines[1:]:
        f = ln.split()
        seq = expected - 1 if home_first else expected
        where = f"{source}: line {lineno}"
        if len(f) != 12:
            raise MissionError(max(seq, -1), "item format", MissionResult.ERROR,
                               f"{where}: {len(f)} fields where 12 are expected (a truncated line?)")
        try:
            index, _current, frame, command = (int(v) for v in f[0:4])
            p = [float(v) for v in f[4:11]]
            autocontinue = int(f[11])
        except ValueError:
            raise MissionError(max(seq, -1), "item format", MissionResult.ERROR,
                               f"{where}: a field is not a number: {ln.strip()!r}") from None
        if index != expected:
            raise MissionError(max(seq, -1), "sequence", MissionResult.INVALID_SEQUENCE,
                               f"{where}: index {index} where {expected} was expected")
        expected += 1
        if home_first and index == 0:
            if not (-90.0 <= p[4] <= 90.0 and -180.0 <= p[5] <= 180.0):
                raise MissionError(-1, "home", MissionResult.INVALID_PARAM5_X,
                                   f"{where}: home {p[4]}, {p[5]} is not a valid latitude, longitude")
            home = (p[4], p[5], p[6])
            continue
        if autocontinue != 1:
            raise MissionError(seq, "autocontinue", MissionResult.INVALID,
                               f"{where}: autocontinue {autocontinue} is not supported: every item continues")
        items.append(item_from_params(seq, command, frame, p, f"{where} (item {seq})"))
    return MissionPlan(items=tuple(items), home_lat_deg=home[0], home_lon_deg=home[1], home_alt_m=home[2])


def _wpl_num(v: float) -> str:
    # WPL has no null: an unset value (NaN) is written 0, as ArduPilot does
    return repr(float(v)) if math.isfinite(v) else "0.0"


def format_wpl(plan: MissionPlan) -> str:
    """The plan as ``QGC WPL 110`` text: line 0 the home (the first waypoint if the plan has none)."""
    home = _home(plan)
    rows = [WPL_HEADER,
            "\t".join(["0", "1", str(mavlink.MAV_FRAME_GLOBAL), str(int(MissionCommand.NAV_WAYPOINT)), "0.0", "0.0",
                       "0.0", "0.0", _wpl_num(home[0]), _wpl_num(home[1]), _wpl_num(home[2]), "1"])]
    for i, it in enumerate(plan.items):
        frame, p = item_to_params(it)
        rows.append("\t".join([str(i + 1), "0", str(frame), str(int(it.command)), *(_wpl_num(v) for v in p), "1"]))
    return "\n".join(rows) + "\n"


# --------------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------------


def parse_mission(text: str, source: str = "mission") -> MissionPlan:
    """Either format, told apart by content: ``QGC WPL`` text or ``.plan`` JSON."""
    if text.lstrip().startswith("QGC WPL"):
        return parse_wpl(text, source)
    return parse_plan(text, source)


def read_mission(path: str | Path) -> MissionPlan:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissionError(-1, "file", MissionResult.ERROR, f"mission file not found: {p}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise MissionError(-1, "file", MissionResult.ERROR, f"cannot read mission file {p}: {e}") from None
    return parse_mission(text, p.name)


def write_mission(path: str | Path, plan: MissionPlan) -> None:
    """Write ``.plan`` JSON, or ``QGC WPL 110`` for a ``.waypoints``/``.txt`` path."""
    p = Path(path)
    text = format_wpl(plan) if p.suffix.lower() in (".waypoints", ".txt", ".wpl") else format_plan(plan)
    p.write_text(text, encoding="utf-8")
