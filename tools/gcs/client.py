"""A synchronous MAVLink ground-station client for scripts: parameters, missions, commands, vehicle state.

It speaks to the vehicle's ground-station face (docs/ground-station.md) the way QGroundControl
and MAVProxy do: it sends its own HEARTBEAT at 1 Hz as a GCS, resends PARAM_SET until the
PARAM_VALUE echo arrives, answers the vehicle's MISSION_REQUEST_INT during an upload, resends COMMAND_LONG
until its COMMAND_ACK. It runs in its own process and blocks while it waits (no asyncio): every wait drains
the link, so the vehicle state (``GcsClient.state``) stays current whatever the client is doing, and the
events seen meanwhile (STATUSTEXT, state changes, items reached) are kept for the next ``poll()``.

With ``signing_key`` (``hrc-auv gcs --signing-key FILE``, ``drivers.mavlink_signing.load_key``) the link signs
what it sends and drops what the vehicle sends unsigned or wrongly signed, through pymavlink's own signing as
MAVProxy's ``signing key`` does (RADIO_STATUS from a telemetry radio let in unsigned, as MAVProxy does).

Nothing here prints; failures are ``GcsError`` subclasses whose message quotes what the vehicle said.
"""

from __future__ import annotations

import math
import re
import struct
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import drivers  # noqa: F401  (first: it sets MAVLINK20=1, which pymavlink's mavutil reads when imported)

# isort: split
from pymavlink import mavutil

from app.mission import MissionError, MissionState
from app.mission_files import POSITION_FRAMES, item_from_params, item_to_params
from drivers.mavlink_signing import UNSIGNED_ALLOWED_IDS
from drivers.uri import UriError, parse_uri
from drivers.vocab.messages import MissionItem

mav = mavutil.mavlink

DEFAULT_LINK = "udpin:127.0.0.1:14550"  # the vehicle sends to udpout:127.0.0.1:14550 by default
VEHICLE_COMPONENT = mav.MAV_COMP_ID_AUTOPILOT1  # the vehicle is component 1 (QGC builds a vehicle only from it)
HEARTBEAT_PERIOD_S = 1.0
PARAM_ID_MAX_LEN = 16
MISSION_TYPE = mav.MAV_MISSION_TYPE_MISSION
DEG_E7 = 1e7  # MISSION_ITEM_INT and GLOBAL_POSITION_INT carry degrees * 1e7
TEXT_LINGER_S = 0.5  # how long a refusal waits for the vehicle's STATUSTEXT explaining it
BUSY_RETRY_S = 0.5  # between the tries of a command the vehicle answered TEMPORARILY_REJECTED
STATUSTEXT_CHUNK_LEN = 50  # a STATUSTEXT chunk this long may be continued in the next one
_PASSED = re.compile(r"^Passed waypoint #(\d+) ")  # ArduPilot's wording of a waypoint passed, not reached


class GcsError(Exception):
    """The vehicle did not do what was asked; the message says what it answered (or that it did not)."""

    def __init__(self, message: str, texts: Sequence[str] = ()) -> None:
        self.texts = tuple(texts)
        super().__init__(message + (f"; vehicle says: {' | '.join(self.texts)}" if self.texts else ""))


class GcsLinkError(GcsError):
    """The link could not be opened (bad URI, port in use, nothing listening)."""


class GcsTimeoutError(GcsError):
    """No answer within the timeout, after every retry."""


class ParamRefusedError(GcsError):
    """PARAM_SET echoed with another value: the vehicle kept ``kept`` instead of ``requested``."""

    def __init__(self, param_id: str, requested: float, kept: float, texts: Sequence[str]) -> None:
        self.param_id, self.requested, self.kept = param_id, requested, kept
        kept_text = "no PARAM_VALUE echo" if math.isnan(kept) else f"it kept {kept:.7g}"
        super().__init__(f"{param_id} = {requested:g} refused by the vehicle ({kept_text})", texts)


class MissionUploadError(GcsError):
    """MISSION_ACK with a result other than MAV_MISSION_ACCEPTED."""

    def __init__(self, result: int, texts: Sequence[str]) -> None:
        self.result = result
        self.result_name = enum_name("MAV_MISSION_RESULT", result)
        super().__init__(f"mission upload refused: {self.result_name}", texts)


class CommandRefusedError(GcsError):
    """COMMAND_ACK with a result other than MAV_RESULT_ACCEPTED."""

    def __init__(self, command: int, result: int, texts: Sequence[str]) -> None:
        self.command, self.result = command, result
        super().__init__(f"{enum_name('MAV_CMD', command)} refused: {enum_name('MAV_RESULT', result)}", texts)


def enum_name(enum: str, value: int) -> str:
    """The MAVLink name of an enum value (``MAV_MISSION_INVALID_PARAM5_X``), or ``ENUM value`` if unknown."""
    entry = mav.enums.get(enum, {}).get(int(value))
    return entry.name if entry is not None else f"{enum} {value}"


def severity_name(severity: int) -> str:
    return enum_name("MAV_SEVERITY", severity).removeprefix("MAV_SEVERITY_")


def float32(x: float) -> float:
    """``x`` as the REAL32 a PARAM_VALUE carries, so an echo compares equal to what was sent."""
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


def connection_args(link_uri: str) -> tuple[str, int]:
    """pymavlink's (device, baud) for a project transport URI (drivers.uri): ``udpin:``/``udpout:``/``tcp:``
    pass as they are, ``serial:/dev/ttyUSB0:115200`` becomes the device and its baud rate."""
    uri = parse_uri(link_uri)  # UriError names what is wrong
    if uri.is_serial:
        return uri.path, uri.baudrate
    if ":" in uri.host:
        raise UriError(f"transport URI {link_uri!r}: pymavlink's network links take IPv4 hosts or names only")
    return str(uri), 115200


def _is_vehicle_heartbeat(m: Any) -> bool:
    """A vehicle's HEARTBEAT: from component 1 and not a ground station's."""
    return (m.get_type() == "HEARTBEAT" and m.get_srcComponent() == VEHICLE_COMPONENT
            and m.type != mav.MAV_TYPE_GCS)


# --------------------------------------------------------------------------------------------------
# What the client knows about the vehicle
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class CurrentEstimate:
    """The vehicle's sea-current estimate: WIND_COV (the water's velocity, NED) and NAMED_VALUE_FLOAT."""

    north_mps: float = math.nan
    east_mps: float = math.nan
    speed_mps: float = math.nan
    dir_deg: float = math.nan  # where the water flows to, clockwise from north
    std_mps: float = math.nan  # sqrt(WIND_COV.var_horiz)
    pos_std_m: float = math.nan
    t_s: float = math.nan

    @property
    def known(self) -> bool:
        return math.isfinite(self.speed_mps) and math.isfinite(self.dir_deg)


@dataclass(frozen=True, slots=True)
class Position:
    """GLOBAL_POSITION_INT: the vehicle's estimated position (relative_alt = -depth)."""

    lat_deg: float
    lon_deg: float
    depth_m: float
    heading_deg: float  # NaN when the vehicle does not say
    t_s: float
    time_boot_s: float = math.nan  # the vehicle's own time of the estimate (its time_boot_ms)


@dataclass(frozen=True, slots=True)
class StatusText:
    t_s: float
    severity: int
    text: str

    def __str__(self) -> str:
        return f"{severity_name(self.severity)}: {self.text}"


@dataclass(frozen=True, slots=True)
class StateChanged:
    """The vehicle's HEARTBEAT changed: mission state (custom_mode), armed (base_mode) or system_status."""

    t_s: float
    state: MissionState | None
    armed: bool
    system_status: int


@dataclass(frozen=True, slots=True)
class ItemReached:
    t_s: float
    seq: int


@dataclass(frozen=True, slots=True)
class MissionCurrentChanged:
    t_s: float
    seq: int
    total: int | None  # None: the vehicle does not say


@dataclass(frozen=True, slots=True)
class CurrentUpdated:
    t_s: float
    estimate: CurrentEstimate


VehicleEvent = StatusText | StateChanged | ItemReached | MissionCurrentChanged | CurrentUpdated


@dataclass(slots=True)
class VehicleState:
    """The latest of everything the vehicle said. Times are the client's ``t_s`` (monotonic, from its start)."""

    sysid: int | None = None
    heartbeats: int = 0  # HEARTBEATs received; lets a caller trust only those after a command
    last_heartbeat_s: float = math.nan
    custom_mode: int | None = None
    mission_state: MissionState | None = None  # custom_mode read as app.mission.MissionState
    armed: bool = False
    system_status: int = mav.MAV_STATE_UNINIT
    mission_seq: int | None = None
    mission_total: int | None = None
    reached: dict[int, float] = field(default_factory=dict)  # seq -> t_s of MISSION_ITEM_REACHED
    # seq -> t_s of a "Passed waypoint #N ...: missed" STATUSTEXT: finished (its MISSION_ITEM_REACHED comes,
    # as ArduPilot sends it), but outside its acceptance radius
    missed: dict[int, float] = field(default_factory=dict)
    texts: deque[StatusText] = field(default_factory=lambda: deque(maxlen=200))
    current: CurrentEstimate = field(default_factory=CurrentEstimate)
    position: Position | None = None
    # every position report since the last take, oldest first (``position`` is only the newest): a watcher
    # that polls a fast lockstep run a few times a simulated second would otherwise see them seconds apart
    positions: deque[Position] = field(default_factory=lambda: deque(maxlen=4096))

    @property
    def state_name(self) -> str:
        if self.mission_state is not None:
            return self.mission_state.name
        return "?" if self.custom_mode is None else f"mode {self.custom_mode}"

    @property
    def system_status_name(self) -> str:
        return enum_name("MAV_STATE", self.system_status).removeprefix("MAV_STATE_")


# --------------------------------------------------------------------------------------------------
# The client
# --------------------------------------------------------------------------------------------------


def _text_of(raw: Any) -> str:
    return raw.decode("utf-8", "replace") if isinstance(raw, bytes) else str(raw)


class GcsClient:
    """One ground-station link to one vehicle. Use as a context manager, or call ``close()``.

    ``timeout_s`` is how long one exchange waits for its answer before it is resent (``retries`` times in
    all); the vehicle side of the mission protocol drives its own re-requests, so an upload fails only after
    ``timeout_s * retries`` of silence.
    """

    def __init__(self, link_uri: str = DEFAULT_LINK, *, source_system: int = 255,
                 source_component: int = mav.MAV_COMP_ID_MISSIONPLANNER, target_system: int | None = None,
                 timeout_s: float = 1.0, retries: int = 5, send_heartbeat: bool = True,
                 busy_wait_s: float = 30.0, signing_key: bytes | None = None, signing_link_id: int = 1) -> None:
        if timeout_s <= 0 or retries < 1:
            raise ValueError(f"timeout_s {timeout_s} must be > 0 and retries {retries} at least 1")
        self.link_uri = link_uri
        self.source_system = source_system
        self.source_component = source_component
        self.timeout_s = timeout_s
        self.retries = retries
        self.send_heartbeat = send_heartbeat
        self.busy_wait_s = busy_wait_s  # how long a command answered TEMPORARILY_REJECTED is asked again
        self.state = VehicleState(sysid=target_system)
        self._t0 = time.monotonic()
        self._next_heartbeat_s = 0.0
        self._events: deque[VehicleEvent] = deque(maxlen=1000)  # kept for poll(); the oldest go if nobody polls
        self._text_count = 0  # STATUSTEXTs ever received (marks "the texts since" a request)
        self._chunks: dict[int, list[str]] = {}  # STATUSTEXT id -> chunks so far (MAVLink 2 long texts)
        self._named_seen = False  # NAMED_VALUE_FLOAT cur_spd/cur_dir seen: they give speed and direction
        device, baud = connection_args(link_uri)
        try:
            # retries=0: a refused tcp connect fails at once with its reason (pymavlink would print and sleep)
            self._conn = mavutil.mavlink_connection(device, baud=baud, source_system=source_system,
                                                    source_component=source_component, autoreconnect=False,
                                                    retries=0)
        except (OSError, ValueError) as e:
            raise GcsLinkError(f"cannot open the link {link_uri}: {e}") from None
        if signing_key is not None:
            # pymavlink's timestamp starts from the wall clock (10 us since 2015) and rises to the vehicle's;
            # a frame it refuses comes out of recv_msg as BAD_DATA (robust parsing), which _next skips
            self._conn.setup_signing(signing_key, sign_outgoing=True, link_id=signing_link_id,
                                     allow_unsigned_callback=lambda _mav, msg_id: msg_id in UNSIGNED_ALLOWED_IDS)

    # ----- lifetime -------------------------------------------------------------------------------

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> GcsClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def elapsed_s(self) -> float:
        """The client's clock: monotonic seconds since it was created (every ``t_s`` here is on it)."""
        return time.monotonic() - self._t0

    def heartbeat_age_s(self) -> float:
        """Seconds since the vehicle's last HEARTBEAT (inf before the first)."""
        last = self.state.last_heartbeat_s
        return math.inf if math.isnan(last) else self.elapsed_s() - last

    @property
    def target_system(self) -> int:
        if self.state.sysid is None:
            raise GcsError("not connected: call connect() first (it learns the vehicle's system id)")
        return self.state.sysid

    def connect(self, timeout_s: float = 10.0) -> int:
        """Wait for a HEARTBEAT from a vehicle's component 1 (not a GCS); remember and return its sysid.

        On a ``udpin:`` link this is also what lets the client send: pymavlink answers whoever it heard."""
        wanted = self.state.sysid

        def is_vehicle(m: Any) -> bool:
            return _is_vehicle_heartbeat(m) and (wanted is None or m.get_srcSystem() == wanted)

        # a vehicle not yet known is adopted by _next, at its first HEARTBEAT, and that HEARTBEAT observed there
        msg = self._wait(is_vehicle, timeout_s, from_vehicle=False)
        if msg is None:
            who = "a vehicle" if wanted is None else f"vehicle {wanted}"
            raise GcsTimeoutError(f"no HEARTBEAT from {who} (component {VEHICLE_COMPONENT}) on {self.link_uri} "
                                  f"within {timeout_s:g} s: is the vehicle running and sending to this address?")
        self.state.sysid = msg.get_srcSystem()
        return self.state.sysid

    # ----- receiving --------------------------------------------------------------------------------

    def poll(self, timeout_s: float = 0.0) -> list[VehicleEvent]:
        """Drain the link for ``timeout_s`` (0: only what has arrived), then return every event since the
        last poll, including those seen while another call was waiting for its answer."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        while self._next(deadline - time.monotonic()) is not None:
            pass
        events = list(self._events)
        self._events.clear()
        return events

    def drop_pending(self) -> int:
        """Read and discard what has arrived, observing none of it (a radio link that is down: the SITL's
        gcs-loss fault); how many messages were dropped."""
        n = 0
        while self._conn.recv_msg() is not None:
            n += 1
        return n

    def wait_position(self, timeout_s: float) -> Position:
        """The vehicle's first estimated position (GLOBAL_POSITION_INT: it sends none before its navigation
        has started); GcsTimeoutError when none comes."""
        if self.state.position is not None:
            return self.state.position
        if self.wait_message("GLOBAL_POSITION_INT", timeout_s) is None or self.state.position is None:
            raise GcsTimeoutError(f"no position from the vehicle within {timeout_s:g} s (navigation not started: "
                                  "no GPS fix?)")
        return self.state.position

    def wait_message(self, msg_type: str, timeout_s: float, condition: Callable[[Any], bool] | None = None) -> Any:
        """The next ``msg_type`` from the vehicle (that ``condition`` accepts) within ``timeout_s``, else None."""
        return self._wait(lambda m: m.get_type() == msg_type and (condition is None or condition(m)), timeout_s)

    def send(self, msg: Any) -> None:
        """Send a message built by the caller (``client.mav.*_encode``), for what the methods here do not cover."""
        self._conn.mav.send(msg)

    @property
    def mav(self) -> Any:
        """pymavlink's MAVLink object of the link (its ``*_encode`` methods build messages)."""
        return self._conn.mav

    def _heartbeat_if_due(self) -> None:
        now = time.monotonic()
        if self.send_heartbeat and now >= self._next_heartbeat_s:
            self._next_heartbeat_s = now + HEARTBEAT_PERIOD_S
            # the vehicle's GCS failsafe (FS_GCS_TIMEOUT_S) counts on hearing its ground station
            self._conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)

    def _next(self, timeout_s: float) -> Any | None:
        """The next message (observed into the state), or None when ``timeout_s`` passes without one."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            self._heartbeat_if_due()
            msg = self._conn.recv_msg()
            if msg is not None:
                if msg.get_type() == "BAD_DATA":
                    continue
                if self.state.sysid is None and _is_vehicle_heartbeat(msg):
                    # the vehicle is whoever sends the first vehicle HEARTBEAT, whichever call reads it: a poll()
                    # between connect() attempts used to read and drop it, and a watcher polling and connecting
                    # in turn could miss 1 Hz heartbeats for a whole run (tools/sitl.py's, seen under load)
                    self.state.sysid = msg.get_srcSystem()
                self._observe(msg)
                return msg
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self._conn.select(min(left, max(0.0, self._next_heartbeat_s - time.monotonic()) + 1e-3, 0.1))

    def _is_vehicle(self, m: Any) -> bool:
        return m.get_srcSystem() == self.state.sysid and m.get_srcComponent() == VEHICLE_COMPONENT

    def _to_me(self, m: Any) -> bool:
        return getattr(m, "target_system", 0) in (0, self.source_system)

    def _wait(self, accept: Callable[[Any], bool], timeout_s: float, *, from_vehicle: bool = True) -> Any | None:
        """The first message ``accept`` takes within ``timeout_s`` (from the vehicle, unless told otherwise)."""
        deadline = time.monotonic() + timeout_s
        while True:
            msg = self._next(deadline - time.monotonic())
            if msg is None:
                return None
            if (not from_vehicle or self._is_vehicle(msg)) and accept(msg):
                return msg

    def _observe(self, m: Any) -> None:
        if self.state.sysid is None or not self._is_vehicle(m):
            return
        t, s, kind = self.elapsed_s(), self.state, m.get_type()
        if kind == "HEARTBEAT":
            armed = bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            try:
                ms: MissionState | None = MissionState(m.custom_mode)
            except ValueError:
                ms = None
            changed = (s.heartbeats == 0 or m.custom_mode != s.custom_mode or armed != s.armed
                       or m.system_status != s.system_status)
            s.heartbeats += 1
            s.last_heartbeat_s = t
            s.custom_mode, s.mission_state, s.armed, s.system_status = m.custom_mode, ms, armed, m.system_status
            if changed:
                self._events.append(StateChanged(t, ms, armed, m.system_status))
        elif kind == "STATUSTEXT":
            self._observe_text(t, m)
        elif kind == "MISSION_CURRENT":
            total = getattr(m, "total", 0)
            # MISSION_CURRENT.total: 0 = not supported, UINT16_MAX = no mission on the vehicle
            total_or_none = None if total in (0, 0xFFFF) else int(total)
            if (m.seq, total_or_none) != (s.mission_seq, s.mission_total):
                s.mission_seq, s.mission_total = int(m.seq), total_or_none
                self._events.append(MissionCurrentChanged(t, int(m.seq), total_or_none))
        elif kind == "MISSION_ITEM_REACHED":
            if m.seq not in s.reached:
                s.reached[int(m.seq)] = t
                self._events.append(ItemReached(t, int(m.seq)))
        elif kind == "WIND_COV":
            n, e = float(m.wind_x), float(m.wind_y)
            c = s.current
            if self._named_seen:  # the vehicle's own speed and direction, not ours recomputed
                spd, dirn = c.speed_mps, c.dir_deg
            else:
                spd, dirn = math.hypot(n, e), math.degrees(math.atan2(e, n)) % 360.0
            std = math.sqrt(m.var_horiz) if math.isfinite(m.var_horiz) and m.var_horiz >= 0 else math.nan
            self._set_current(CurrentEstimate(n, e, spd, dirn, std, c.pos_std_m, t))
        elif kind == "NAMED_VALUE_FLOAT":
            name, v, c = _text_of(m.name), float(m.value), s.current
            if name == "cur_spd":
                self._named_seen = True
                self._set_current(CurrentEstimate(c.north_mps, c.east_mps, v, c.dir_deg, c.std_mps, c.pos_std_m, t))
            elif name == "cur_dir":
                self._named_seen = True
                self._set_current(CurrentEstimate(c.north_mps, c.east_mps, c.speed_mps, v % 360.0 if math.isfinite(v)
                                                  else v, c.std_mps, c.pos_std_m, t))
            elif name == "pos_std":
                self._set_current(CurrentEstimate(c.north_mps, c.east_mps, c.speed_mps, c.dir_deg, c.std_mps, v, t))
        elif kind == "GLOBAL_POSITION_INT":
            hdg = math.nan if m.hdg == 0xFFFF else m.hdg / 100.0  # UINT16_MAX: heading unknown
            depth_m = -m.relative_alt / 1000.0 + 0.0  # + 0.0: the surface reads 0.0, not -0.0
            s.position = Position(m.lat / DEG_E7, m.lon / DEG_E7, depth_m, hdg, t, m.time_boot_ms / 1000.0)
            s.positions.append(s.position)

    def _set_current(self, c: CurrentEstimate) -> None:
        old = self.state.current
        self.state.current = c
        same = all(a == b or (math.isnan(a) and math.isnan(b)) for a, b in
                   ((old.north_mps, c.north_mps), (old.east_mps, c.east_mps), (old.speed_mps, c.speed_mps),
                    (old.dir_deg, c.dir_deg), (old.pos_std_m, c.pos_std_m)))
        if not same:
            self._events.append(CurrentUpdated(c.t_s, c))

    def _observe_text(self, t: float, m: Any) -> None:
        piece = _text_of(m.text)
        text_id = int(getattr(m, "id", 0))
        if text_id != 0:  # a long text in chunks: the last one is shorter than a full chunk
            if int(getattr(m, "chunk_seq", 0)) == 0:  # a new text under this id: drop a lost one's leftovers
                self._chunks[text_id] = []
            chunks = self._chunks.setdefault(text_id, [])
            chunks.append(piece)
            if len(piece) >= STATUSTEXT_CHUNK_LEN:
                return
            piece = "".join(self._chunks.pop(text_id))
        st = StatusText(t, int(m.severity), piece)
        passed = _PASSED.match(piece)
        if passed and "missed" in piece:
            self.state.missed.setdefault(int(passed.group(1)), t)
        self.state.texts.append(st)
        self._text_count += 1
        self._events.append(st)

    def _texts_since(self, mark: int, linger_s: float = 0.0) -> list[str]:
        """The STATUSTEXTs received since ``mark`` (a ``_text_count``). With ``linger_s``, first wait up to that
        long for one more: the vehicle explains a refusal just after its ACK or echo, and a text that came
        earlier may be about something else."""
        if linger_s > 0:
            now_count = self._text_count
            deadline = time.monotonic() + linger_s
            while self._text_count == now_count and self._next(deadline - time.monotonic()) is not None:
                pass
        n = min(self._text_count - mark, len(self.state.texts))
        return [st.text for st in list(self.state.texts)[len(self.state.texts) - n:]] if n > 0 else []

    # ----- parameters ----------------------------------------------------------------------------

    def _check_id(self, param_id: str) -> bytes:
        raw = param_id.encode("ascii", "replace")
        if not raw or len(raw) > PARAM_ID_MAX_LEN:
            raise ValueError(f"parameter id {param_id!r}: 1 to {PARAM_ID_MAX_LEN} ASCII characters")
        return raw

    def _param_value_of(self, param_id: str) -> Callable[[Any], bool]:
        return lambda m: m.get_type() == "PARAM_VALUE" and _text_of(m.param_id) == param_id

    def params_list(self) -> dict[str, float]:
        """The whole parameter table, in the vehicle's index order. Indices missing from the stream are
        asked for one by one (PARAM_REQUEST_READ by index)."""
        sysid = self.target_system
        by_index: dict[int, tuple[str, float]] = {}
        count: int | None = None
        tries = 0
        self._conn.mav.param_request_list_send(sysid, VEHICLE_COMPONENT)
        while count is None or len(by_index) < count:
            msg = self._wait(lambda m: m.get_type() == "PARAM_VALUE", self.timeout_s)
            if msg is not None:
                count = int(msg.param_count)
                if 0 <= msg.param_index < count:
                    by_index[int(msg.param_index)] = (_text_of(msg.param_id), float(msg.param_value))
                continue
            tries += 1
            if tries >= self.retries:
                got = "nothing" if count is None else f"{len(by_index)} of {count}"
                raise GcsTimeoutError(f"parameter list: {got} received after {tries} tries")
            if count is None:
                self._conn.mav.param_request_list_send(sysid, VEHICLE_COMPONENT)
            else:
                for i in range(count):
                    if i not in by_index:
                        self._conn.mav.param_request_read_send(sysid, VEHICLE_COMPONENT, b"", i)
        return {pid: v for _, (pid, v) in sorted(by_index.items())}

    def param_get(self, param_id: str) -> float:
        raw = self._check_id(param_id)
        mark = self._text_count
        for _ in range(self.retries):
            self._conn.mav.param_request_read_send(self.target_system, VEHICLE_COMPONENT, raw, -1)
            msg = self._wait(self._param_value_of(param_id), self.timeout_s)
            if msg is not None:
                return float(msg.param_value)
        raise GcsTimeoutError(f"parameter {param_id}: no PARAM_VALUE after {self.retries} requests (unknown id?)",
                              self._texts_since(mark))

    def param_set(self, param_id: str, value: float) -> float:
        """Set a REAL32 parameter; return the value the vehicle echoed. PARAM_SET is resent until the
        PARAM_VALUE echo of this id arrives; an echo of another value is a refusal (ParamRefusedError, with
        the vehicle's STATUSTEXT)."""
        raw = self._check_id(param_id)
        if not math.isfinite(value):
            raise ValueError(f"parameter {param_id}: value {value} is not a finite number")
        want = float32(value)
        mark = self._text_count
        echo = None
        for _ in range(self.retries):
            self._conn.mav.param_set_send(self.target_system, VEHICLE_COMPONENT, raw, want,
                                          mav.MAV_PARAM_TYPE_REAL32)
            echo = self._wait(self._param_value_of(param_id), self.timeout_s)
            if echo is not None:
                break
            said = [t for t in self._texts_since(mark) if param_id in t]
            if said:  # no echo, but the vehicle explained itself (an unknown id): no use resending
                raise ParamRefusedError(param_id, value, math.nan, said)
        else:
            raise GcsTimeoutError(f"PARAM_SET {param_id}: no PARAM_VALUE echo after {self.retries} tries",
                                  self._texts_since(mark))
        got = float(echo.param_value)
        if got == want:
            return got
        # a PARAM_VALUE of the old value can cross our PARAM_SET (a list download under way), so wait a little
        # for a later echo of the new one, or for the STATUSTEXT that explains a refusal, whichever comes first
        echo_mark = self._text_count
        is_echo = self._param_value_of(param_id)
        later = self._wait(lambda m: (is_echo(m) and float(m.param_value) == want) or self._text_count > echo_mark,
                           TEXT_LINGER_S)
        if later is not None and is_echo(later):
            return want
        raise ParamRefusedError(param_id, value, got, self._texts_since(mark))

    # ----- missions -------------------------------------------------------------------------------

    def _item_message(self, it: MissionItem, seq: int, as_int: bool) -> Any:
        frame, p = item_to_params(it)
        x, y = p[4], p[5]
        args = (self.target_system, VEHICLE_COMPONENT, seq, frame, int(it.command), int(seq == 0), 1,
                p[0], p[1], p[2], p[3])
        if not as_int:  # a legacy MISSION_REQUEST: answered in kind, as QGroundControl does
            return self._conn.mav.mission_item_encode(*args, x, y, p[6], MISSION_TYPE)
        if frame in POSITION_FRAMES:
            x, y = round(x * DEG_E7), round(y * DEG_E7)
        if not all(-(2**31) <= v < 2**31 for v in (x, y)):
            raise ValueError(f"mission item {seq}: latitude/longitude {p[4]}, {p[5]} do not fit MISSION_ITEM_INT")
        return self._conn.mav.mission_item_int_encode(*args, int(x), int(y), p[6], MISSION_TYPE)

    def upload_mission(self, items: Sequence[MissionItem]) -> None:
        """The mission protocol from the ground-station side: MISSION_COUNT, then each item the vehicle asks
        for (MISSION_REQUEST_INT, or a legacy MISSION_REQUEST), as often as it asks, until its MISSION_ACK.
        Raise MissionUploadError (the MAV_MISSION_RESULT name and the vehicle's STATUSTEXT) unless ACCEPTED."""
        sysid = self.target_system
        msgs = [self._item_message(it, seq, True) for seq, it in enumerate(items)]  # refuse bad items up front
        mark = self._text_count
        kinds = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")

        def answer(m: Any) -> bool:
            return (m.get_type() in kinds and self._to_me(m)
                    and getattr(m, "mission_type", MISSION_TYPE) == MISSION_TYPE)

        self._conn.mav.mission_count_send(sysid, VEHICLE_COMPONENT, len(msgs), MISSION_TYPE)
        asked = False
        silent_tries = 0
        while True:
            msg = self._wait(answer, self.timeout_s)
            if msg is None:
                silent_tries += 1
                if silent_tries >= self.retries:
                    where = "after MISSION_COUNT" if not asked else "in the middle of the transfer"
                    raise GcsTimeoutError(f"mission upload: the vehicle went silent {where} "
                                          f"({silent_tries * self.timeout_s:g} s)", self._texts_since(mark))
                if not asked:  # the count itself may have been lost; once asked, the vehicle drives the retries
                    self._conn.mav.mission_count_send(sysid, VEHICLE_COMPONENT, len(msgs), MISSION_TYPE)
                continue
            silent_tries = 0
            if msg.get_type() == "MISSION_ACK":
                if msg.type == mav.MAV_MISSION_ACCEPTED:
                    return
                raise MissionUploadError(int(msg.type), self._texts_since(mark, TEXT_LINGER_S))
            asked = True
            if 0 <= msg.seq < len(msgs):
                out = msgs[msg.seq] if msg.get_type() == "MISSION_REQUEST_INT" else \
                    self._item_message(items[msg.seq], msg.seq, False)
                self._conn.mav.send(out)

    def clear_mission(self) -> None:
        """MISSION_CLEAR_ALL, resent until the vehicle's MISSION_ACK; raise unless ACCEPTED."""
        mark = self._text_count
        for _ in range(self.retries):
            self._conn.mav.mission_clear_all_send(self.target_system, VEHICLE_COMPONENT, MISSION_TYPE)
            ack = self._wait(lambda m: m.get_type() == "MISSION_ACK" and self._to_me(m), self.timeout_s)
            if ack is None:
                continue
            if ack.type != mav.MAV_MISSION_ACCEPTED:
                raise MissionUploadError(int(ack.type), self._texts_since(mark, TEXT_LINGER_S))
            return
        raise GcsTimeoutError(f"MISSION_CLEAR_ALL: no MISSION_ACK after {self.retries} tries",
                              self._texts_since(mark))

    def download_mission(self) -> list[MissionItem]:
        """The vehicle's mission (MISSION_REQUEST_LIST, then MISSION_REQUEST_INT per item, each resent until
        it arrives), read back into MissionItems with the project's depth convention."""
        sysid = self.target_system
        count_msg = None
        for _ in range(self.retries):
            self._conn.mav.mission_request_list_send(sysid, VEHICLE_COMPONENT, MISSION_TYPE)
            count_msg = self._wait(lambda m: m.get_type() == "MISSION_COUNT" and self._to_me(m), self.timeout_s)
            if count_msg is not None:
                break
        if count_msg is None:
            raise GcsTimeoutError(f"mission download: no MISSION_COUNT after {self.retries} requests")
        items: list[MissionItem] = []
        for seq in range(int(count_msg.count)):
            def is_item(m: Any, seq: int = seq) -> bool:
                return m.get_type() in ("MISSION_ITEM_INT", "MISSION_ITEM") and m.seq == seq and self._to_me(m)

            msg = None
            for _ in range(self.retries):
                self._conn.mav.mission_request_int_send(sysid, VEHICLE_COMPONENT, seq, MISSION_TYPE)
                msg = self._wait(is_item, self.timeout_s)
                if msg is not None:
                    break
            if msg is None:
                raise GcsTimeoutError(f"mission download: item {seq} not received after {self.retries} requests")
            x, y = float(msg.x), float(msg.y)
            if msg.get_type() == "MISSION_ITEM_INT" and msg.frame in POSITION_FRAMES:
                x, y = x / DEG_E7, y / DEG_E7
            p = [float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4), x, y, float(msg.z)]
            try:
                items.append(item_from_params(seq, int(msg.command), int(msg.frame), p, f"downloaded item {seq}"))
            except MissionError as e:
                raise GcsError(f"mission download: {e}") from None
        # the closing ACK is what the protocol asks for; vehicles must not wait for it (MAVProxy sends none)
        self._conn.mav.mission_ack_send(sysid, VEHICLE_COMPONENT, mav.MAV_MISSION_ACCEPTED, MISSION_TYPE)
        return items

    # ----- commands --------------------------------------------------------------------------------

    def command_long(self, command: int, params: Iterable[float] = ()) -> int:
        """COMMAND_LONG, resent (confirmation counting up) until a COMMAND_ACK for ``command``; return its
        MAV_RESULT. Unused params go as NaN, as MAVSDK sends them. IN_PROGRESS waits for the final answer."""
        p = [float(v) for v in params]
        if len(p) > 7:
            raise ValueError(f"{enum_name('MAV_CMD', command)}: at most 7 params, got {len(p)}")
        p += [math.nan] * (7 - len(p))
        mark = self._text_count

        def is_ack(m: Any) -> bool:
            return m.get_type() == "COMMAND_ACK" and m.command == command and self._to_me(m)

        busy_until = time.monotonic() + self.busy_wait_s
        confirmation = 0
        while confirmation < self.retries:
            self._conn.mav.command_long_send(self.target_system, VEHICLE_COMPONENT, command, confirmation, *p)
            ack = self._wait(is_ack, self.timeout_s)
            while ack is not None and ack.result == mav.MAV_RESULT_IN_PROGRESS:
                ack = self._wait(is_ack, self.timeout_s * self.retries)
            if ack is not None and ack.result == mav.MAV_RESULT_TEMPORARILY_REJECTED and \
                    time.monotonic() < busy_until:
                # "not now" (e.g. navigation not initialised yet): ask again shortly, as a person would
                self.poll(BUSY_RETRY_S)
                continue
            if ack is not None:
                return int(ack.result)
            confirmation += 1
        raise GcsTimeoutError(f"{enum_name('MAV_CMD', command)}: no COMMAND_ACK after {self.retries} tries",
                              self._texts_since(mark))

    def _command_ok(self, command: int, params: Iterable[float]) -> None:
        mark = self._text_count
        result = self.command_long(command, params)
        if result != mav.MAV_RESULT_ACCEPTED:
            raise CommandRefusedError(command, result, self._texts_since(mark, TEXT_LINGER_S))

    def arm(self) -> None:
        self._command_ok(mav.MAV_CMD_COMPONENT_ARM_DISARM, [1])

    def disarm(self) -> None:
        self._command_ok(mav.MAV_CMD_COMPONENT_ARM_DISARM, [0])

    def start_mission(self, first_seq: int = 0, last_seq: int = 0) -> None:
        """MAV_CMD_MISSION_START (first = last = 0: the whole mission). The items reached so far are
        forgotten first: ``state.reached`` describes this run."""
        self.state.reached.clear()
        self.state.missed.clear()
        self._command_ok(mav.MAV_CMD_MISSION_START, [first_seq, last_seq])


# --------------------------------------------------------------------------------------------------
# Following a mission to its end
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class FlightResult:
    """How a followed mission ended. ``reached`` holds seq -> seconds after the start (missed items not)."""

    ok: bool
    reason: str
    final_state: str
    reached: dict[int, float]
    not_reached: list[int]
    duration_s: float


def follow_mission(client: GcsClient, n_items: int, *, timeout_s: float, link_timeout_s: float = 5.0,
                   complete_grace_s: float = 3.0, on_event: Callable[[VehicleEvent], None] | None = None,
                   period_s: float = 0.1) -> FlightResult:
    """Follow a started mission until it ends; call ``on_event`` for every event on the way.

    Success is COMPLETE reported by a HEARTBEAT after the start together with a MISSION_ITEM_REACHED for
    every seq in ``range(n_items)`` and none of them said missed ("Passed waypoint #N ...: missed"; a missed
    item is in ``not_reached``); ``complete_grace_s`` lets reached-messages that trail the COMPLETE
    heartbeat arrive. Failure: ABORT, the vehicle back to IDLE (disarmed), no HEARTBEAT for
    ``link_timeout_s``, or ``timeout_s`` (from this call) passing."""
    t_start = client.elapsed_s()
    beats_at_start = client.state.heartbeats  # only state from heartbeats sent after the start is trusted
    complete_since: float | None = None
    state = client.state

    def result(ok: bool, reason: str) -> FlightResult:
        return FlightResult(ok, reason, state.state_name, {k: v - t_start for k, v in sorted(state.reached.items())
                                                           if k not in state.missed},
                            [i for i in range(n_items) if i not in state.reached or i in state.missed],
                            client.elapsed_s() - t_start)

    while True:
        for ev in client.poll(period_s):
            if on_event is not None:
                on_event(ev)
        now = client.elapsed_s()
        missing = [i for i in range(n_items) if i not in state.reached]
        fresh = state.heartbeats > beats_at_start
        if fresh and state.mission_state is MissionState.ABORT:
            return result(False, "the vehicle aborted the mission" + _last_warning(state))
        if fresh and state.mission_state is MissionState.IDLE:
            return result(False, "the vehicle disarmed (IDLE) before the mission was COMPLETE" + _last_warning(state))
        if fresh and state.mission_state is MissionState.COMPLETE:
            missed = sorted(i for i in state.missed if i < n_items)
            if not missing and missed:
                return result(False, f"mission COMPLETE, but items {missed} were missed (passed outside their "
                              "acceptance radius)" + _last_warning(state))
            if not missing:
                return result(True, f"mission COMPLETE, all {n_items} items reached")
            complete_since = now if complete_since is None else complete_since
            if now - complete_since > complete_grace_s:
                return result(False, f"the vehicle reports COMPLETE but items {missing} were never reached"
                              + _last_warning(state))
        if client.heartbeat_age_s() > link_timeout_s:
            return result(False, f"link lost: no HEARTBEAT for {client.heartbeat_age_s():.1f} s")
        if now - t_start > timeout_s:
            return result(False, f"timeout: {timeout_s:g} s after the start, {n_items - len(missing)} of "
                          f"{n_items} items reached, the vehicle {state.state_name}")


def _last_warning(state: VehicleState) -> str:
    """': <the vehicle's last WARNING-or-worse STATUSTEXT>', or nothing."""
    bad = [t for t in state.texts if t.severity <= mav.MAV_SEVERITY_WARNING]
    return f": {bad[-1].text}" if bad else ""
