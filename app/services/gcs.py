"""The ground-station face: to QGroundControl, MAVProxy and MAVSDK the app *is* the vehicle (MAVLink 2, component 1).

``GcsService(vehicle, links, bus, cfg, params, param_file).run()`` serves every link given (already open,
built with ``source_system = links.gcs.sysid``, ``source_component = links.gcs.compid``) until cancelled. What
a ground station sees (the identity and modes in HEARTBEAT, the commands and their MAV_RESULTs, the telemetry
table and its rates, parameters, missions, signing, the connect-time probes) is written for its users in
docs/ground-station.md; every number is pymavlink's (``pymavlink.dialects.v20.ardupilotmega``). Why some of
it is as it is:

- HEARTBEAT never sets CUSTOM_MODE_ENABLED: pymavlink would read custom_mode with ArduSub's table, MAVSDK
  with PX4's; custom_mode carries the mission state (0 IDLE ... 5 ABORT) for those who read it raw.
- PROTOCOL_VERSION is answered: QGroundControl takes a vehicle that does not for MAVLink 1 (no signing).
- MISSION_ITEM_REACHED goes out for every item finished, missed ones too, as ArduPilot's
  ``verify_command_callback`` does, so a ground station counting "last reached + 1" never waits for nothing.
- PARAM_REQUEST_LIST is streamed a few per loop turn, so a UDP burst does not overflow a radio's buffer.
- FILE_TRANSFER_PROTOCOL gets a NAK (FileNotFound), so MAVProxy falls back to PARAM_REQUEST_LIST at once.
- Signing refusals are said in one STATUSTEXT per burst (then at most every ``SIGNING_TEXT_PERIOD_S``): a
  flood must not drown the link in texts. SETUP_SIGNING is refused: the key comes from the vehicle's file.
- Ground-station loss (no HEARTBEAT from an allowed sysid for FS_GCS_TIMEOUT_S, once one was heard) trips one
  ``Failsafe("gcs", ...)``; a vehicle that never heard a ground station (``--mission``, no radio) does not.

Every message received from and sent to a ground station goes on ``Topic.GCS`` as ``GcsTraffic``.
"""

from __future__ import annotations

import asyncio
import copy
import logging
import math
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import drivers  # noqa: F401  (sets MAVLINK20 before pymavlink's mavutil is imported)
from app.config import Config
from app.mission import MissionState, Transition, item_report_text
from app.params import ParamTable
from app.services import gcs_telemetry as tm
from app.services.bus import Bus, Topic
from app.services.gcs_mission import MissionServer, MissionStats
from app.services.gcs_params import ParamServer, ParamStats
from app.services.status import GcsTraffic, VehicleStatus, VehicleView
from app.vehicle import (
    Abort,
    Arm,
    Disarm,
    EventResult,
    Failsafe,
    FailsafeAction,
    Notice,
    Severity,
    StartCurrentId,
    StartMission,
    TickOutput,
    VehicleEvent,
)
from drivers import mavlink_extra as proto
from drivers.mavlink_signing import REFUSAL_TEXT, MavlinkSigning, Refusal

# isort: split
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

log = logging.getLogger(__name__)

MIN_INTERVAL_S = 0.01  # SET_MESSAGE_INTERVAL: at most 100 Hz per stream
MAX_SLEEP_S = 0.1  # the loop looks at the vehicle at least this often (MISSION_CURRENT on change, failsafe)
PARAMS_PER_TURN = 4
PARAM_PERIOD_S = 0.02  # with PARAMS_PER_TURN: 200 PARAM_VALUE/s, the whole table in a fraction of a second
LINK_QUEUE = 1024
SIGNING_TEXT_PERIOD_S = 5.0  # signing refusals are said at most this often (one STATUSTEXT per burst)

CMD_ABORT = mavlink.MAV_CMD_DO_FLIGHTTERMINATION
CMD_CURRENT_ID = mavlink.MAV_CMD_USER_1

# MAVFTP (FILE_TRANSFER_PROTOCOL payload): seq u16, session u8, opcode u8, size u8, req_opcode u8,
# burst_complete u8, padding u8, offset u32, data[239]
_FTP_PAYLOAD_LEN = 251
_FTP_DATA = 12


@dataclass
class GcsStats:
    """Counters of the ground-station face (a bad packet is counted here, never fatal)."""

    received: int = 0
    sent: int = 0
    send_failures: int = 0  # the link could not take a message (udpin peer not heard yet, link down)
    commands: Counter[str] = field(default_factory=Counter)  # by MAV_RESULT name
    unsupported_commands: Counter[int] = field(default_factory=Counter)  # by MAV_CMD id
    ignored_sysids: Counter[int] = field(default_factory=Counter)  # messages from systems not allowed
    ignored_commands: int = 0  # of those: commands, parameter sets, mission messages
    not_for_us: int = 0  # addressed to another system or component
    statustexts: int = 0
    pings: int = 0
    ftp_naks: int = 0
    signing_refused: Counter[str] = field(default_factory=Counter)  # by ``Refusal`` value, all links
    signing_refused_sysids: Counter[int] = field(default_factory=Counter)  # by the sender's sysid
    setup_signing_refused: int = 0  # SETUP_SIGNING from an allowed ground station (the key is a file)
    bad_messages: int = 0  # a message whose handling raised (logged with its traceback)
    build_errors: int = 0  # a telemetry message that could not be built from the status (logged once per id)
    gcs_link_losses: int = 0
    gcs_link_regains: int = 0
    mission: MissionStats = field(default_factory=MissionStats)
    params: ParamStats = field(default_factory=ParamStats)


@dataclass
class _LinkState:
    link: Any
    uri: str
    intervals_s: dict[int, float]  # math.inf: off
    next_due_s: dict[int, float]
    refused_seen: dict[str, int] = field(default_factory=dict)  # the link's signing counters at the last turn
    refused_sysids_seen: dict[int, int] = field(default_factory=dict)
    refused_unsaid: Counter[str] = field(default_factory=Counter)  # since the last STATUSTEXT about them
    refused_sysids_unsaid: Counter[int] = field(default_factory=Counter)


@dataclass(frozen=True, slots=True)
class _Answer:
    result: int
    text: str = ""
    then: tuple[Any, ...] = ()  # messages sent after the COMMAND_ACK
    severity: int = Severity.WARNING  # of the STATUSTEXT of a refusal


_ACTION_TEXT = {
    FailsafeAction.CONTINUE: "the mission goes on (FS_GCS_ACTION 0)",
    FailsafeAction.ABORT: "ABORT (FS_GCS_ACTION 1)",
    FailsafeAction.SURFACE: "surfacing (FS_GCS_ACTION 2)",
}


def _given(x: float) -> bool:
    """A command param that carries a value (MAVSDK fills unused ones with NaN)."""
    return math.isfinite(x)


def _cmd_name(cmd: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(cmd)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else f"command {cmd}"


def _result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_") if entry is not None else str(result)


class GcsService:
    """The vehicle to the ground stations (module docstring)."""

    def __init__(self, vehicle: VehicleView, links: Sequence[Any], bus: Bus, cfg: Config, params: ParamTable,
                 param_file: Path | None, clock: Callable[[], float] = time.monotonic, *,
                 mission_item_timeout_s: float = 0.25, mission_retries: int = 5,
                 params_per_turn: int = PARAMS_PER_TURN, param_period_s: float = PARAM_PERIOD_S,
                 signing: MavlinkSigning | None = None) -> None:
        g = cfg.links.gcs
        self.vehicle = vehicle
        self.bus = bus
        self.params = params
        self.param_file = param_file
        self.clock = clock
        self.sysid = g.sysid
        self.compid = g.compid
        self.allowed = frozenset(g.allowed_sysids)
        self.heartbeat_interval_s = 1.0 / g.heartbeat_rate_hz
        self.signing = signing  # the links' (they sign and check); here for its state file
        self._signing_said_s = -math.inf
        self.stats = GcsStats()
        self.ctx = tm.TelemetryContext(sysid=g.sysid, vehicle_name=cfg.vehicle.name,
                                       rpm_max=cfg.vehicle.propeller.rpm_max, clock=clock)
        self.mission = MissionServer(vehicle, self._send_on, self.say, clock, item_timeout_s=mission_item_timeout_s,
                                     retries=mission_retries)
        self.stats.mission = self.mission.stats
        self.param_server = ParamServer(params, param_file, self._apply, self._send_on, self._broadcast, self.say,
                                        clock, per_turn=params_per_turn, period_s=param_period_s)
        self.stats.params = self.param_server.stats
        now = clock()
        self._links = [_LinkState(link, str(link.uri), self._default_intervals(),
                                  dict.fromkeys(self._default_intervals(), now)) for link in links]
        self._wake = asyncio.Event()
        self._text_id = 0
        self._mission_current_key: tuple[int, int, int] | None = None
        self._heartbeat_key: tuple[int, int, int] | None = None
        self._gcs_heard_s: float | None = None  # monotonic, last HEARTBEAT of an allowed ground station
        self._gcs_lost = False
        # the items reported reached, in order, from the mission reports pushed on Topic.MISSION (the vehicle's
        # status is polled for what it is now, never for its history)
        self.items_reached: list[int] = []
        self._handlers: dict[int, Callable[[_LinkState, Any], None]] = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._on_heartbeat,
            mavlink.MAVLINK_MSG_ID_COMMAND_LONG: self._on_command_long,
            mavlink.MAVLINK_MSG_ID_COMMAND_INT: self._on_command_int,
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._targeted(self._param_list),
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._targeted(self.param_server.on_request_read),
            mavlink.MAVLINK_MSG_ID_PARAM_SET: self._targeted(self.param_server.on_set),
            mavlink.MAVLINK_MSG_ID_MISSION_COUNT: self._targeted(self.mission.on_count),
            mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT: self._targeted(self.mission.on_item),
            mavlink.MAVLINK_MSG_ID_MISSION_ITEM: self._targeted(self.mission.on_item),
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: self._targeted(self.mission.on_request_list),
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT: self._targeted(self.mission.on_request),
            mavlink.MAVLINK_MSG_ID_MISSION_REQUEST: self._targeted(self.mission.on_request),
            mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: self._targeted(self.mission.on_clear_all),
            mavlink.MAVLINK_MSG_ID_MISSION_ACK: self._targeted(self.mission.on_ack),
            mavlink.MAVLINK_MSG_ID_MISSION_SET_CURRENT: self._on_mission_set_current,
            mavlink.MAVLINK_MSG_ID_PING: self._on_ping,
            mavlink.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL: self._on_ftp,
            mavlink.MAVLINK_MSG_ID_SETUP_SIGNING: self._on_setup_signing,
        }
        # messages that act on the vehicle: counted as ignored commands when a stranger sends them
        self._acting = frozenset(self._handlers) - {mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_PING}
        self._commands: dict[int, Callable[[int, Sequence[float]], _Answer]] = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            mavlink.MAV_CMD_MISSION_START: self._cmd_mission_start,
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            CMD_ABORT: self._cmd_abort,
            CMD_CURRENT_ID: self._cmd_current_id,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_interval,
            mavlink.MAV_CMD_GET_HOME_POSITION: self._cmd_home,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_capabilities,
            mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION: self._cmd_protocol_version,
        }
        self._cmd_link: _LinkState | None = None  # the link of the command being answered
        self._build_failed: set[int] = set()

    def _default_intervals(self) -> dict[int, float]:
        out = {mavlink.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat_interval_s}
        for s in tm.STREAMS:
            out[s.msg_id] = 1.0 / s.default_hz if s.default_hz > 0 else math.inf
        return out

    # ---------------------------------------------------------------- running

    async def run(self) -> None:
        """Serve every link until cancelled."""
        subs = [(ls, ls.link.subscribe(maxsize=LINK_QUEUE)) for ls in self._links]
        notices = self.bus.subscribe(Topic.NOTICE, "gcs")
        missions = self.bus.subscribe(Topic.MISSION, "gcs", maxsize=1024)
        try:
            async with asyncio.TaskGroup() as tg:
                for ls, sub in subs:
                    tg.create_task(self._receive(ls, sub), name=f"gcs receive {ls.uri}")
                tg.create_task(self._on_notices(notices), name="gcs notices")
                tg.create_task(self._on_mission_events(missions), name="gcs mission events")
                tg.create_task(self._loop(), name="gcs loop")
        finally:
            for _, sub in subs:
                sub.close()
            notices.close()
            missions.close()
            if self.signing is not None:
                self.signing.save()  # a restart goes on from here, whatever its clock says

    async def _receive(self, ls: _LinkState, sub: Any) -> None:
        async for msg in sub:
            self.stats.received += 1
            self.bus.publish(Topic.GCS, GcsTraffic("in", ls.uri, msg))
            self._handle(ls, msg)

    def _handle(self, ls: _LinkState, msg: Any) -> None:
        """One received message (a fault in it is counted and logged, never fatal)."""
        try:
            src = msg.get_srcSystem()
            if src not in self.allowed:
                self.stats.ignored_sysids[src] += 1
                if msg.get_msgId() in self._acting:
                    self.stats.ignored_commands += 1
                return
            handler = self._handlers.get(msg.get_msgId())
            if handler is not None:
                handler(ls, msg)
        except Exception:
            self.stats.bad_messages += 1
            log.warning("ground-station message %s from %s not handled", msg, ls.uri, exc_info=True)

    async def _on_notices(self, sub: Any) -> None:
        async for n in sub:
            if isinstance(n, Notice):
                self.say(n.severity, n.text)

    async def _on_mission_events(self, sub: Any) -> None:
        async for out in sub:
            if isinstance(out, TickOutput):
                self.on_tick_output(out)

    def on_tick_output(self, out: TickOutput) -> None:
        """Mission transitions and item reports of a step (``Topic.MISSION``); its notices come on
        ``Topic.NOTICE``."""
        m = out.mission
        if m is None:
            return
        for tr in m.transitions:
            self.say(_transition_severity(tr), f"{tr.from_state.name} -> {tr.to_state.name}: {tr.reason}")
        for rep in m.reports:
            text = item_report_text(rep)
            if text is not None:
                self.say(Severity.WARNING if rep.outcome == "missed" else Severity.INFO, text)
            if rep.outcome == "reached":
                self.items_reached.append(rep.seq)
            # every item finished, missed ones too (ArduPilot's verify_command_callback does the same for a
            # waypoint passed outside its radius): a ground station never waits for an item that will not come
            self._broadcast(mavlink.MAVLink_mission_item_reached_message(rep.seq))
        self._said_if_changed()

    async def _loop(self) -> None:
        """Telemetry, parameter streams, mission timeouts and the link-loss failsafe, each when due."""
        while True:
            now = self.clock()
            wake = self._turn(now)
            delay = min(max(wake - self.clock(), 0.0), MAX_SLEEP_S)
            try:
                async with asyncio.timeout(delay):
                    await self._wake.wait()
            except TimeoutError:
                pass
            self._wake.clear()

    def _turn(self, now: float) -> float:
        """One pass over everything timed; returns when the next thing is due."""
        st = self.vehicle.status()
        self._check_gcs_link(now)
        self._signing_turn(now)
        self.mission.poll(now)
        self._said_if_changed(st)
        wake = now + MAX_SLEEP_S
        built: dict[int, list[Any]] = {}
        for ls in self._links:
            for mid, interval in ls.intervals_s.items():
                if not math.isfinite(interval):
                    continue
                due = ls.next_due_s.get(mid, now)
                if now >= due:
                    if mid not in built:
                        built[mid] = self._build_safely(mid, st)
                    for msg in built[mid]:
                        self._send(ls, msg if len(self._links) == 1 else copy.copy(msg))
                    due = due + interval if due + interval > now else now + interval
                    ls.next_due_s[mid] = due
                wake = min(wake, due)
        wake = min(wake, self.param_server.pump(now), self.mission.next_deadline_s())
        if self._gcs_heard_s is not None and not self._gcs_lost:
            wake = min(wake, self._gcs_heard_s + self.params.value("FS_GCS_TIMEOUT_S"))
        return wake

    def _build(self, msg_id: int, st: VehicleStatus) -> list[Any]:
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return tm.heartbeat(st, self.ctx)
        return tm.STREAM_BY_ID[msg_id].build(st, self.ctx)

    def _build_safely(self, msg_id: int, st: VehicleStatus) -> list[Any]:
        """A status the builder cannot take skips that message this time (counted, logged once per id): the
        heartbeat and the other streams go on."""
        try:
            return self._build(msg_id, st)
        except Exception:
            self.stats.build_errors += 1
            if msg_id not in self._build_failed:
                self._build_failed.add(msg_id)
                log.warning("telemetry message %d not built from %s", msg_id, st, exc_info=True)
            return []

    # ---------------------------------------------------------------- sending

    def _send(self, ls: _LinkState, msg: Any) -> None:
        if ls.link.send(msg):
            self.stats.sent += 1
            self.bus.publish(Topic.GCS, GcsTraffic("out", ls.uri, msg))
        else:
            self.stats.send_failures += 1

    def _send_on(self, link: Any, msg: Any) -> None:
        """``_send`` by the link object (the helpers' answers on the link a request came from)."""
        for ls in self._links:
            if ls.link is link:
                self._send(ls, msg)
                return

    def _broadcast(self, msg: Any) -> None:
        for i, ls in enumerate(self._links):
            # pack() keeps the frame on the message: each link gets its own copy for the recorder
            self._send(ls, msg if i == 0 else copy.copy(msg))

    def say(self, severity: int, text: str) -> None:
        """A STATUSTEXT to every ground station (chunked when longer than 50 bytes)."""
        self.stats.statustexts += 1
        if len(text.encode("ascii", errors="replace")) > tm.STATUSTEXT_CHUNK_BYTES:
            self._text_id = self._text_id % 0xFFFF + 1
        for msg in tm.statustext_chunks(int(severity), text, self._text_id):
            self._broadcast(msg)
        log.log(logging.WARNING if severity <= Severity.WARNING else logging.INFO, "to the GCS: %s", text)

    def _for_me(self, msg: Any) -> bool:
        ok = (getattr(msg, "target_system", 0) in (0, self.sysid)
              and getattr(msg, "target_component", 0) in (0, self.compid))
        if not ok:
            self.stats.not_for_us += 1
        return ok

    def _apply(self, event: VehicleEvent) -> EventResult:
        res = self.vehicle.apply(event)
        self._said_if_changed()
        return res

    def _said_if_changed(self, st: VehicleStatus | None = None) -> None:
        """A change of state, armed or failsafe: a HEARTBEAT at once; of the item flown or the mission: a
        MISSION_CURRENT at once (both also go at their rates)."""
        st = st if st is not None else self.vehicle.status()
        hb_key = (int(st.state), tm.base_mode(st), tm.system_status(st))
        mc_key = (tm.mission_current_seq(st), int(st.state), st.mission_count)
        first = self._heartbeat_key is None
        hb_changed, mc_changed = hb_key != self._heartbeat_key, mc_key != self._mission_current_key
        self._heartbeat_key, self._mission_current_key = hb_key, mc_key
        if first:
            return
        if hb_changed:
            for msg in tm.heartbeat(st, self.ctx):
                self._broadcast(msg)
        if mc_changed:
            for msg in tm.mission_current(st, self.ctx):
                self._broadcast(msg)

    # ---------------------------------------------------------------- heartbeat, link loss

    def _on_heartbeat(self, ls: _LinkState, msg: Any) -> None:
        now = self.clock()
        if self._gcs_lost and self._gcs_heard_s is not None:
            self._gcs_lost = False
            self.stats.gcs_link_regains += 1
            self.say(Severity.WARNING, f"ground station link regained after {now - self._gcs_heard_s:.1f} s "
                     f"(system {msg.get_srcSystem()} on {ls.uri})")
        self._gcs_heard_s = now

    def _check_gcs_link(self, now: float) -> None:
        if self._gcs_heard_s is None or self._gcs_lost:
            return
        timeout = self.params.value("FS_GCS_TIMEOUT_S")
        silent = now - self._gcs_heard_s
        if silent < timeout:
            return
        self._gcs_lost = True
        self.stats.gcs_link_losses += 1
        action = FailsafeAction(int(self.params.value("FS_GCS_ACTION")))
        reason = f"no ground-station HEARTBEAT for {silent:.1f} s (FS_GCS_TIMEOUT_S = {timeout:g} s)"
        res = self._apply(Failsafe("gcs", reason, action))
        sev = Severity.WARNING if action == FailsafeAction.CONTINUE else Severity.CRITICAL
        text = f"ground station link lost: {reason}: {_ACTION_TEXT[action]}"
        if not res.accepted:
            text += f" (refused: {res.text})"
        self.say(sev, text)

    # ---------------------------------------------------------------- signing

    def _signing_turn(self, now: float) -> None:
        """The links' signing refusals since the last turn into the stats; said when due; the state saved."""
        for ls in self._links:
            st = getattr(ls.link, "stats", None)
            refused: dict[str, int] = getattr(st, "signing_refused", None) or {}
            if refused == ls.refused_seen:
                continue
            for reason, n in refused.items():
                d = n - ls.refused_seen.get(reason, 0)
                self.stats.signing_refused[reason] += d
                ls.refused_unsaid[reason] += d
            for sysid, n in st.signing_refused_sysids.items():  # type: ignore[union-attr]
                d = n - ls.refused_sysids_seen.get(sysid, 0)
                if d:
                    self.stats.signing_refused_sysids[sysid] += d
                    ls.refused_sysids_unsaid[sysid] += d
            ls.refused_seen = dict(refused)
            ls.refused_sysids_seen = dict(st.signing_refused_sysids)  # type: ignore[union-attr]
        if now - self._signing_said_s >= SIGNING_TEXT_PERIOD_S:
            for ls in self._links:
                if +ls.refused_unsaid:
                    self._signing_said_s = now
                    self._say_refused(ls)
        if self.signing is not None:
            self.signing.save_if_due(now)

    def summary(self) -> dict[str, Any]:
        """The counters a run's summary.json keeps: who was ignored or refused, and each link's own."""
        s = self.stats
        links = {}
        for ls in self._links:
            st = getattr(ls.link, "stats", None)
            links[ls.uri] = {k: getattr(st, k) for k in ("received", "sent", "bad_frames", "send_failures",
                                                         "dropped", "signing_refused", "unsigned_accepted")
                             if hasattr(st, k)}
        return {"signing": self.signing is not None, "received": s.received, "sent": s.sent,
                "commands": dict(s.commands), "ignored_sysids": dict(s.ignored_sysids),
                "ignored_commands": s.ignored_commands, "signing_refused": dict(s.signing_refused),
                "signing_refused_sysids": dict(s.signing_refused_sysids),
                "setup_signing_refused": s.setup_signing_refused, "bad_messages": s.bad_messages, "links": links,
                "items_reached": list(self.items_reached)}

    def _say_refused(self, ls: _LinkState) -> None:
        parts = [f"{n} {REFUSAL_TEXT[Refusal(r)]}" for r, n in sorted(ls.refused_unsaid.items()) if n]
        systems = ", ".join(str(s) for s in sorted(ls.refused_sysids_unsaid))
        self.say(Severity.WARNING, f"signing: refused on {ls.uri}: {', '.join(parts)} message(s) from system(s) "
                 f"{systems}")
        ls.refused_unsaid.clear()
        ls.refused_sysids_unsaid.clear()

    def _on_setup_signing(self, ls: _LinkState, msg: Any) -> None:
        if not self._for_me(msg):
            return
        self.stats.setup_signing_refused += 1
        self.say(Severity.WARNING, "SETUP_SIGNING refused: the vehicle's signing key is set in its key file "
                 "(links.gcs.signing_key_file), never over the link; use MAVProxy's 'signing key', not 'signing "
                 "setup'")

    # ---------------------------------------------------------------- commands

    def _on_command_long(self, ls: _LinkState, msg: Any) -> None:
        if not self._for_me(msg):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(ls, msg, int(msg.command), [float(v) for v in p])

    def _on_command_int(self, ls: _LinkState, msg: Any) -> None:
        if not self._for_me(msg):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        self._command(ls, msg, int(msg.command), [float(v) for v in p])

    def _command(self, ls: _LinkState, msg: Any, cmd: int, p: Sequence[float]) -> None:
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        handler = self._commands.get(cmd)
        self._cmd_link = ls
        try:
            if handler is None:
                self.stats.unsupported_commands[cmd] += 1
                ans = _Answer(mavlink.MAV_RESULT_UNSUPPORTED,
                              f"{_cmd_name(cmd)} ({cmd}) is not supported by this vehicle", severity=Severity.INFO)
            else:
                ans = handler(src, p)
        finally:
            self._cmd_link = None
        self.stats.commands[_result_name(ans.result)] += 1
        self._send(ls, mavlink.MAVLink_command_ack_message(cmd, ans.result, 0, 0, src, comp))
        for m in ans.then:
            self._send(ls, m)
        if ans.result != mavlink.MAV_RESULT_ACCEPTED and ans.text:
            self.say(ans.severity, ans.text)

    def _event(self, event: VehicleEvent) -> _Answer:
        res = self._apply(event)
        return _Answer(int(res.outcome), res.text)

    def _cmd_arm_disarm(self, src: int, p: Sequence[float]) -> _Answer:
        if p[0] == 1.0:
            return self._event(Arm(source=f"gcs {src}"))
        if p[0] == 0.0:
            return self._event(Disarm(source=f"gcs {src}"))
        return _Answer(mavlink.MAV_RESULT_DENIED, f"arm/disarm refused: param1 {p[0]:g} is neither 1 (arm) nor 0")

    def _cmd_mission_start(self, src: int, p: Sequence[float]) -> _Answer:
        first = int(p[0]) if _given(p[0]) else 0
        last = int(p[1]) if _given(p[1]) else 0
        n = len(self.vehicle.mission_items)
        if first == 0 and last not in (0, -1, n - 1):
            return _Answer(mavlink.MAV_RESULT_DENIED, f"mission start refused: items {first} to {last} of {n}: only "
                           "the whole mission is flown (first = last = 0)")
        return self._event(StartMission(first_seq=first, source=f"gcs {src}"))

    def _cmd_set_mode(self, src: int, p: Sequence[float]) -> _Answer:
        base = int(p[0]) if _given(p[0]) else 0
        main = int(p[1]) if _given(p[1]) else -1
        sub = int(p[2]) if _given(p[2]) else 0
        custom = bool(base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        mavproxy_auto = custom and main == mavlink.SUB_MODE_AUTO and sub == 0
        mavsdk_mission = (custom and main == mavutil.PX4_CUSTOM_MAIN_MODE_AUTO
                          and sub == mavutil.PX4_CUSTOM_SUB_MODE_AUTO_MISSION)
        if mavproxy_auto or mavsdk_mission:
            return self._event(StartMission(source=f"gcs {src} (mode AUTO)"))
        return _Answer(mavlink.MAV_RESULT_DENIED,
                       f"mode change refused (DO_SET_MODE {p[0]:g}, {p[1]:g}, {p[2]:g}): only AUTO, which starts the "
                       "mission, is a mode here; abort with DO_FLIGHTTERMINATION")

    def _cmd_abort(self, src: int, p: Sequence[float]) -> _Answer:
        if _given(p[0]) and p[0] >= 0.5:
            return self._event(Abort(reason="flight termination commanded", source=f"gcs {src}"))
        return _Answer(mavlink.MAV_RESULT_DENIED, "flight termination param1 must be 1 to abort; there is nothing "
                       "to undo (arm again to leave ABORT)")

    def _cmd_current_id(self, src: int, p: Sequence[float]) -> _Answer:
        if _given(p[0]) and p[0] not in (0.0, 1.0):
            return _Answer(mavlink.MAV_RESULT_DENIED, f"circle manoeuvre (USER_1) refused: param1 {p[0]:g} is "
                           "neither 1 (the mission follows) nor 0")
        return self._event(StartCurrentId(then_start=p[0] == 1.0, source=f"gcs {src}"))

    def _message_once(self, msg_id: int) -> list[Any] | None:
        """A message sent on request: None when this vehicle never sends it."""
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return [tm.autopilot_version(self.ctx)]
        if msg_id == proto.MSG_ID_PROTOCOL_VERSION:
            return [proto.protocol_version()]
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT or msg_id in tm.STREAM_BY_ID:
            return self._build(msg_id, self.vehicle.status())
        return None

    def _msg_name(self, msg_id: int) -> str:
        cls = mavlink.mavlink_map.get(msg_id)
        if cls is not None:
            return str(cls.msgname)
        return proto.DISCOVERY_PROBES.get(msg_id, f"message {msg_id}")

    def _cmd_request_message(self, src: int, p: Sequence[float]) -> _Answer:
        if not _given(p[0]):
            return _Answer(mavlink.MAV_RESULT_DENIED, "REQUEST_MESSAGE refused: no message id in param1")
        mid = int(p[0])
        msgs = self._message_once(mid)
        if msgs is None:
            if mid in proto.DISCOVERY_PROBES:  # a ground station's "do you have this?" on connect: no is enough
                return _Answer(mavlink.MAV_RESULT_DENIED)
            return _Answer(mavlink.MAV_RESULT_DENIED, f"REQUEST_MESSAGE: {self._msg_name(mid)} ({mid}) is not a "
                           "message this vehicle sends", severity=Severity.INFO)
        if not msgs:
            return _Answer(mavlink.MAV_RESULT_TEMPORARILY_REJECTED, f"REQUEST_MESSAGE: no {self._msg_name(mid)} "
                           "yet (no estimate or sample)", severity=Severity.INFO)
        return _Answer(mavlink.MAV_RESULT_ACCEPTED, then=tuple(msgs))

    def _cmd_set_interval(self, src: int, p: Sequence[float]) -> _Answer:
        ls = self._cmd_link
        assert ls is not None
        if not (_given(p[0]) and _given(p[1])):
            return _Answer(mavlink.MAV_RESULT_DENIED, "SET_MESSAGE_INTERVAL refused: message id and interval needed")
        mid, us = int(p[0]), p[1]
        stream = tm.STREAM_BY_ID.get(mid)
        if stream is None:
            why = ("HEARTBEAT's rate is links.gcs.heartbeat_rate_hz" if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT
                   else "not a message this vehicle streams")
            return _Answer(mavlink.MAV_RESULT_DENIED, f"SET_MESSAGE_INTERVAL {self._msg_name(mid)} ({mid}) refused: "
                           f"{why}", severity=Severity.INFO)
        if us == 0:
            interval = 1.0 / stream.default_hz if stream.default_hz > 0 else math.inf
        elif us == -1:
            interval = math.inf
        elif us > 0:
            interval = max(us * 1e-6, MIN_INTERVAL_S)
        else:
            return _Answer(mavlink.MAV_RESULT_DENIED, f"SET_MESSAGE_INTERVAL refused: interval {us:g} us (-1 off, "
                           "0 default, > 0 us)")
        ls.intervals_s[mid] = interval
        ls.next_due_s[mid] = self.clock()
        self._wake.set()
        return _Answer(mavlink.MAV_RESULT_ACCEPTED)

    def _cmd_get_interval(self, src: int, p: Sequence[float]) -> _Answer:
        ls = self._cmd_link
        assert ls is not None
        mid = int(p[0]) if _given(p[0]) else -1
        if mid not in ls.intervals_s:
            return _Answer(mavlink.MAV_RESULT_DENIED, f"GET_MESSAGE_INTERVAL: {self._msg_name(mid)} ({mid}) is not "
                           "streamed", severity=Severity.INFO)
        interval = ls.intervals_s[mid]
        us = round(interval * 1e6) if math.isfinite(interval) else -1
        return _Answer(mavlink.MAV_RESULT_ACCEPTED, then=(mavlink.MAVLink_message_interval_message(mid, us),))

    def _cmd_home(self, src: int, p: Sequence[float]) -> _Answer:
        return _Answer(mavlink.MAV_RESULT_ACCEPTED, then=tuple(tm.home_position(self.vehicle.status(), self.ctx)))

    def _cmd_capabilities(self, src: int, p: Sequence[float]) -> _Answer:
        return _Answer(mavlink.MAV_RESULT_ACCEPTED, then=(tm.autopilot_version(self.ctx),))

    def _cmd_protocol_version(self, src: int, p: Sequence[float]) -> _Answer:
        # param1 1 asks every node on the network; this vehicle is its only node, so any param1 gets the answer
        return _Answer(mavlink.MAV_RESULT_ACCEPTED, then=(proto.protocol_version(),))

    # ---------------------------------------------------------------- parameters, missions

    def _param_list(self, link: Any, msg: Any) -> None:
        self.param_server.on_request_list(link, msg)
        self._wake.set()  # the stream starts now, not at the next telemetry turn

    def _targeted(self, fn: Callable[[Any, Any], None]) -> Callable[[_LinkState, Any], None]:
        """A helper's handler (``fn(link, msg)``) for messages addressed to this vehicle."""
        def handle(ls: _LinkState, msg: Any) -> None:
            if self._for_me(msg):
                fn(ls.link, msg)
                self._said_if_changed()
                self._wake.set()  # an upload's deadline or a parameter stream may have moved

        return handle

    def _on_mission_set_current(self, ls: _LinkState, msg: Any) -> None:
        if not self._for_me(msg):
            return
        self.say(Severity.WARNING, f"MISSION_SET_CURRENT {msg.seq} refused: only the whole mission is flown, "
                 "from its first item")
        for m in tm.mission_current(self.vehicle.status(), self.ctx):
            self._send(ls, m)

    # ---------------------------------------------------------------- PING, MAVFTP

    def _on_ping(self, ls: _LinkState, msg: Any) -> None:
        if msg.target_system != 0 or msg.target_component != 0:
            return  # a reply to someone's ping, not a request
        self.stats.pings += 1
        self._send(ls, mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                    msg.get_srcComponent()))

    def _on_ftp(self, ls: _LinkState, msg: Any) -> None:
        if msg.target_system not in (0, self.sysid) or msg.target_component not in (0, self.compid):
            self.stats.not_for_us += 1
            return
        req = list(msg.payload)
        seq = (req[0] | (req[1] << 8)) if len(req) >= 2 else 0
        session = req[2] if len(req) > 2 else 0
        opcode = req[3] if len(req) > 3 else 0
        out = [0] * _FTP_PAYLOAD_LEN
        nxt = (seq + 1) & 0xFFFF
        out[0], out[1], out[2], out[5] = nxt & 0xFF, nxt >> 8, session, opcode
        if opcode in (mavlink.MAV_FTP_OPCODE_TERMINATESESSION, mavlink.MAV_FTP_OPCODE_RESETSESSION):
            out[3], out[4] = mavlink.MAV_FTP_OPCODE_ACK, 0
        else:
            out[3], out[4], out[_FTP_DATA] = mavlink.MAV_FTP_OPCODE_NAK, 1, mavlink.MAV_FTP_ERR_FILENOTFOUND
            self.stats.ftp_naks += 1
        self._send(ls, mavlink.MAVLink_file_transfer_protocol_message(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                                                      out))


def _transition_severity(tr: Transition) -> int:
    if tr.to_state == MissionState.ABORT:
        return Severity.CRITICAL
    if tr.to_state == MissionState.COMPLETE:
        return Severity.NOTICE
    return Severity.INFO
