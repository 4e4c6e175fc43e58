"""The MAVLink mission protocol as a vehicle (upload, download, clear) for ``app/services/gcs.py``.

Upload: MISSION_COUNT -> MISSION_REQUEST_INT for seq 0, 1, ... (MISSION_REQUEST once the ground station sent a
legacy MISSION_ITEM); an item that does not come within ``item_timeout_s`` is asked again, ``retries`` times,
then the upload ends with MISSION_ACK OPERATION_CANCELLED and the mission held before is kept. An item with
a seq not asked for (a duplicate, or one ahead) is ignored and the wanted one asked again at once. Each item
becomes a ``MissionItem`` through ``app.mission_files.item_from_params`` as it arrives (a bad frame or
latitude ends the upload at once with its MAV_MISSION_RESULT); the whole mission goes to the vehicle as
``UploadMission``, whose ``EventResult.mission_result`` is the MISSION_ACK's type. MISSION_COUNT 0 clears.
One upload at a time: a second ground station starting one meanwhile is refused (MAV_MISSION_DENIED).

Download: MISSION_REQUEST_LIST -> MISSION_COUNT, then each MISSION_REQUEST_INT or legacy MISSION_REQUEST is
answered with MISSION_ITEM_INT. No state is kept for it and no closing MISSION_ACK is awaited (MAVProxy sends
none). The items are served exactly as they were uploaded (frame, params, x, y, z: a NaN yaw comes back
NaN; seq 0 is the first plan item, no home item), as long as the vehicle still holds that mission; a mission
loaded another way (the command line) is served from ``vehicle.mission_items`` through
``app.mission_files.item_to_params``.

Only mission_type MISSION counts: fence and rally uploads are answered MAV_MISSION_UNSUPPORTED and their
download requests MISSION_COUNT 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import drivers  # noqa: F401  (sets MAVLINK20 before pymavlink is imported)
from app.mission import MissionError, MissionResult
from app.mission_files import item_from_params, item_to_params
from app.services.status import VehicleView
from app.vehicle import ClearMission, EventResult, Severity, UploadMission
from drivers.vocab.messages import MissionItem

# isort: split
from pymavlink.dialects.v20 import ardupilotmega as mavlink

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
DEG_E7 = 1e7  # MISSION_ITEM_INT x, y in global frames: degrees * 1e7
# frames whose x, y are latitude and longitude (MISSION_ITEM_INT: degE7; legacy MISSION_ITEM: degrees)
GLOBAL_FRAMES = frozenset({
    mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
})


@dataclass(frozen=True, slots=True)
class RawItem:
    """One item as MISSION_ITEM_INT carries it (what an upload sent, served back unchanged)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float

    @classmethod
    def from_message(cls, msg: Any) -> RawItem:
        """From MISSION_ITEM_INT, or from a legacy MISSION_ITEM (float degrees in global frames)."""
        if msg.get_type() == "MISSION_ITEM_INT":
            x, y = int(msg.x), int(msg.y)
        elif msg.frame in GLOBAL_FRAMES:
            x, y = _e7(msg.x), _e7(msg.y)
        else:
            x, y = _int_or_zero(msg.x), _int_or_zero(msg.y)
        return cls(seq=int(msg.seq), frame=int(msg.frame), command=int(msg.command), current=int(msg.current),
                   autocontinue=int(msg.autocontinue),
                   params=(float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4)),
                   x=x, y=y, z=float(msg.z))

    @classmethod
    def from_item(cls, it: MissionItem, seq: int) -> RawItem:
        frame, p = item_to_params(it)
        if frame in GLOBAL_FRAMES:
            x, y = _e7(p[4]), _e7(p[5])
        else:
            x, y = _int_or_zero(p[4]), _int_or_zero(p[5])
        return cls(seq=seq, frame=frame, command=int(it.command), current=0, autocontinue=1,
                   params=(p[0], p[1], p[2], p[3]), x=x, y=y, z=p[6])

    def params7(self) -> list[float]:
        """param1..7 as ``item_from_params`` takes them (x, y in degrees in global frames)."""
        if self.frame in GLOBAL_FRAMES:
            x, y = self.x / DEG_E7, self.y / DEG_E7
        else:
            x, y = float(self.x), float(self.y)
        return [*self.params, x, y, self.z]

    def to_message(self, target_system: int, target_component: int) -> Any:
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current, self.autocontinue,
            *self.params, self.x, self.y, self.z, MISSION)


def _e7(deg: float) -> int:
    if not math.isfinite(deg):
        return 0x7FFFFFFF  # INT32_MAX: "not set" (a NaN lat/lon of a non-positional item)
    return max(-(2**31), min(2**31 - 1, round(deg * DEG_E7)))


def _int_or_zero(v: float) -> int:
    return int(v) if math.isfinite(v) else 0


@dataclass
class MissionStats:
    uploads: int = 0  # accepted by the vehicle (a clear included)
    uploads_refused: int = 0  # refused by an item check or by the vehicle
    uploads_cancelled: int = 0  # items never came (retries exhausted) or the ground station cancelled
    uploads_denied_busy: int = 0  # another upload was in progress
    downloads: int = 0  # MISSION_REQUEST_LIST answered
    items_served: int = 0
    retries: int = 0  # MISSION_REQUEST sent again after a timeout
    reasks: int = 0  # the wanted item asked again after an unexpected seq
    items_ignored: int = 0  # duplicates, out of order, or no upload in progress
    unsupported_type: int = 0  # fence / rally


@dataclass
class _Upload:
    link: Any
    sysid: int
    compid: int
    count: int
    use_int: bool = True
    raw: list[RawItem] = field(default_factory=list)
    items: list[MissionItem] = field(default_factory=list)
    deadline_s: float = math.inf
    retries: int = 0

    @property
    def expected(self) -> int:
        return len(self.raw)


@dataclass(frozen=True, slots=True)
class _Held:
    raw: tuple[RawItem, ...]
    items: tuple[MissionItem, ...]  # vehicle.mission_items right after the upload was accepted


Send = Callable[[Any, Any], None]  # (link, message)
Say = Callable[[int, str], None]  # (severity, text): a STATUSTEXT to every ground station


class MissionServer:
    """The vehicle's side of the mission protocol (module docstring). ``send(link, msg)`` answers on one
    link; ``say(severity, text)`` tells every ground station."""

    def __init__(self, vehicle: VehicleView, send: Send, say: Say, clock: Callable[[], float], *,
                 item_timeout_s: float = 0.25, retries: int = 5, max_items: int = 1000) -> None:
        self.vehicle = vehicle
        self.send = send
        self.say = say
        self.clock = clock
        self.item_timeout_s = item_timeout_s
        self.retries = retries
        self.max_items = max_items
        self.stats = MissionStats()
        self.upload: _Upload | None = None
        self._held: _Held | None = None

    # ---------------------------------------------------------------- upload

    def _ack(self, link: Any, sysid: int, compid: int, result: int, mission_type: int = MISSION) -> None:
        self.send(link, mavlink.MAVLink_mission_ack_message(sysid, compid, result, mission_type))

    def on_count(self, link: Any, msg: Any) -> None:
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        mtype = int(getattr(msg, "mission_type", MISSION))
        if mtype != MISSION:
            self.stats.unsupported_type += 1
            self._ack(link, src, comp, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
            self.say(Severity.WARNING, f"{_type_name(mtype)} upload refused: this vehicle has missions only")
            return
        up = self.upload
        if up is not None and (up.sysid, up.compid, up.link) != (src, comp, link):
            self.stats.uploads_denied_busy += 1
            self._ack(link, src, comp, mavlink.MAV_MISSION_DENIED)
            self.say(Severity.WARNING, f"mission upload from system {src} refused: system {up.sysid} is uploading")
            return
        count = int(msg.count)
        if count == 0:
            self.upload = None
            res = self.vehicle.apply(ClearMission(source=f"gcs {src}"))
            self._finish_vehicle(link, src, comp, res, raw=())
            return
        if count > self.max_items:
            self.upload = None
            self.stats.uploads_refused += 1
            self._ack(link, src, comp, mavlink.MAV_MISSION_NO_SPACE)
            self.say(Severity.WARNING, f"mission upload refused: {count} items, at most {self.max_items}")
            return
        # a MISSION_COUNT again from the same ground station restarts its upload (it missed our first request)
        self.upload = _Upload(link=link, sysid=src, compid=comp, count=count)
        self._request(self.upload)

    def _request(self, up: _Upload) -> None:
        seq = up.expected
        cls = mavlink.MAVLink_mission_request_int_message if up.use_int else mavlink.MAVLink_mission_request_message
        self.send(up.link, cls(up.sysid, up.compid, seq, MISSION))
        up.deadline_s = self.clock() + self.item_timeout_s

    def on_item(self, link: Any, msg: Any) -> None:
        """MISSION_ITEM_INT or legacy MISSION_ITEM during an upload."""
        up = self.upload
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if up is None or (up.sysid, up.compid, up.link) != (src, comp, link) \
                or int(getattr(msg, "mission_type", MISSION)) != MISSION:
            self.stats.items_ignored += 1
            return
        if msg.get_type() == "MISSION_ITEM":
            up.use_int = False  # a legacy ground station: ask it the legacy way from now on
        if int(msg.seq) != up.expected:
            self.stats.items_ignored += 1
            self.stats.reasks += 1
            self._request(up)
            return
        raw = RawItem.from_message(msg)
        where = "upload"
        try:
            if raw.autocontinue != 1:
                raise MissionError(raw.seq, "autocontinue", MissionResult.INVALID,
                                   f"autocontinue {raw.autocontinue} is not supported: every item continues")
            item = item_from_params(raw.seq, raw.command, raw.frame, raw.params7(), where)
        except MissionError as e:
            self.upload = None
            self.stats.uploads_refused += 1
            self._ack(link, src, comp, int(e.code))
            self.say(Severity.WARNING, f"mission refused (the one held is kept): {e}")
            return
        up.raw.append(raw)
        up.items.append(item)
        up.retries = 0
        if up.expected < up.count:
            self._request(up)
            return
        self.upload = None
        res = self.vehicle.apply(UploadMission(tuple(up.items), source=f"gcs {src}"))
        self._finish_vehicle(link, src, comp, res, raw=tuple(up.raw))

    def _finish_vehicle(self, link: Any, src: int, comp: int, res: EventResult, raw: tuple[RawItem, ...]) -> None:
        if res.accepted:
            self.stats.uploads += 1
            self._held = _Held(raw, self.vehicle.mission_items)
            self._ack(link, src, comp, mavlink.MAV_MISSION_ACCEPTED)
            self.say(Severity.INFO, res.text)
            return
        self.stats.uploads_refused += 1
        code = int(res.mission_result)
        if code == MissionResult.ACCEPTED:  # refused for another reason than an item (no mission on this tick)
            code = mavlink.MAV_MISSION_DENIED
        self._ack(link, src, comp, code)
        self.say(Severity.WARNING, f"mission refused (the one held is kept): {res.text}")

    def on_ack(self, link: Any, msg: Any) -> None:
        """A ground station's MISSION_ACK: during its upload, a cancel; otherwise the end of a download."""
        up = self.upload
        if up is not None and (up.sysid, up.compid, up.link) == (msg.get_srcSystem(), msg.get_srcComponent(), link):
            self.upload = None
            self.stats.uploads_cancelled += 1
            self.say(Severity.WARNING, f"mission upload cancelled by the ground station after {up.expected} of "
                     f"{up.count} items; the mission held is kept")

    def next_deadline_s(self) -> float:
        return self.upload.deadline_s if self.upload is not None else math.inf

    def poll(self, now_s: float) -> None:
        """Ask a missing item again, or give the upload up once the retries are spent."""
        up = self.upload
        if up is None or now_s < up.deadline_s:
            return
        if up.retries >= self.retries:
            self.upload = None
            self.stats.uploads_cancelled += 1
            self._ack(up.link, up.sysid, up.compid, mavlink.MAV_MISSION_OPERATION_CANCELLED)
            self.say(Severity.WARNING, f"mission upload cancelled: item {up.expected} of {up.count} never came "
                     f"({self.retries} retries); the mission held is kept")
            return
        up.retries += 1
        self.stats.retries += 1
        self._request(up)

    # ---------------------------------------------------------------- download

    def download_items(self) -> tuple[RawItem, ...]:
        items = self.vehicle.mission_items
        held = self._held
        if held is not None and (held.items is items or held.items == items):
            return held.raw
        return tuple(RawItem.from_item(it, i) for i, it in enumerate(items))

    def on_request_list(self, link: Any, msg: Any) -> None:
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        mtype = int(getattr(msg, "mission_type", MISSION))
        if mtype != MISSION:
            self.stats.unsupported_type += 1
            self.send(link, mavlink.MAVLink_mission_count_message(src, comp, 0, mtype))
            return
        self.stats.downloads += 1
        self.send(link, mavlink.MAVLink_mission_count_message(src, comp, len(self.download_items()), MISSION))

    def on_request(self, link: Any, msg: Any) -> None:
        """MISSION_REQUEST_INT or legacy MISSION_REQUEST: the item, always as MISSION_ITEM_INT."""
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        mtype = int(getattr(msg, "mission_type", MISSION))
        if mtype != MISSION:
            self.stats.unsupported_type += 1
            self._ack(link, src, comp, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
            return
        items = self.download_items()
        seq = int(msg.seq)
        if not 0 <= seq < len(items):
            self._ack(link, src, comp, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        self.stats.items_served += 1
        self.send(link, items[seq].to_message(src, comp))

    def on_clear_all(self, link: Any, msg: Any) -> None:
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        mtype = int(getattr(msg, "mission_type", MISSION))
        if mtype not in (MISSION, mavlink.MAV_MISSION_TYPE_ALL):
            self.stats.unsupported_type += 1
            self._ack(link, src, comp, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
            return
        res = self.vehicle.apply(ClearMission(source=f"gcs {src}"))
        self._finish_vehicle(link, src, comp, res, raw=())


def _type_name(mission_type: int) -> str:
    entry = mavlink.enums["MAV_MISSION_TYPE"].get(mission_type)
    return entry.name.removeprefix("MAV_MISSION_TYPE_").lower() if entry is not None else f"type {mission_type}"
