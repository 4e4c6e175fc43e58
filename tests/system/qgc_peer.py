"""A ground station that connects as QGroundControl does: its initial-connect sequence, step by step, over a
real pymavlink connection, each step judged by the rule QGroundControl applies to it.

The order and the rules are QGroundControl's (``src/Vehicle/InitialConnectStateMachine.cc`` and the managers it
calls): each state starts when the one before has ended, well or not.

    1 AUTOPILOT_VERSION   MAV_CMD_REQUEST_MESSAGE(148) to component 1; its capability bits decide MAVLink 2,
                          MISSION_INT / COMMAND_INT and whether the geofence and rally points are read; on any
                          failure QGroundControl assumes no capabilities
    2 PROTOCOL_VERSION    MAV_CMD_REQUEST_MESSAGE(300), skipped for ArduPilot only; on any failure (an ACK with
                          an error, no ACK, no message) max version 100: the vehicle is taken for MAVLink 1
    3 standard modes      MAV_CMD_REQUEST_MESSAGE(AVAILABLE_MODES, mode index 1, 2, ...) until the last index;
                          any failure ends it (StandardModes.cc)
    4 component info      MAV_CMD_REQUEST_MESSAGE(COMPONENT_METADATA), then COMPONENT_INFORMATION when that
                          failed; any failure ends it (ComponentInformationManager.cc)
    5 parameters          PARAM_REQUEST_LIST to MAV_COMP_ID_ALL, then PARAM_REQUEST_READ by index for the
                          missing ones (ParameterManager.cc)
    6 mission             MISSION_REQUEST_LIST, MISSION_REQUEST_INT per item (MISSION_REQUEST without the
                          MISSION_INT bit), MISSION_ACK ACCEPTED to end the read, an empty mission included
                          (PlanManager.cc)
    7 geofence, 8 rally   the same with mission_type FENCE / RALLY, only when the capability bits carry
                          MISSION_FENCE / MISSION_RALLY and the vehicle speaks MAVLink 2 (GeoFenceManager,
                          RallyPointManager)

The request-message rule (``RequestMessageCoordinator``): the message may come before or after the COMMAND_ACK;
an ACK other than ACCEPTED fails the request at once; after ACCEPTED the message must come within
``MESSAGE_WAIT_S``; no ACK within ``COMMAND_ACK_TIMEOUT_S`` sends the command again (``COMMAND_RETRIES``), then
fails it. A step that ends through a timeout, or needed a retry, still ends, but slowly: ``Step.retries`` and
``Step.elapsed_s`` say so, and the tests want neither.

``QgcPeer`` is blocking (run it in a thread beside a vehicle on the same event loop); it sends its own GCS
HEARTBEAT every second, as QGroundControl does, and signs when given a key.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import drivers  # noqa: F401  (sets MAVLINK20 before pymavlink's mavutil is imported)
from drivers import mavlink_extra

# isort: split
from pymavlink import mavutil

mav = mavutil.mavlink

COMMAND_ACK_TIMEOUT_S = 3.0  # QGroundControl's Vehicle: _mavCommandAckTimeoutMSecs
COMMAND_RETRIES = 3  # ... _mavCommandMaxRetryCount
MESSAGE_WAIT_S = 1.0  # RequestMessageCoordinator: the message after an ACCEPTED ACK
PLAN_ACK_TIMEOUT_S = 1.5  # PlanManager::_ackTimeoutMilliseconds
PLAN_RETRIES = 5  # PlanManager::_maxRetryCount
PARAM_QUIET_S = 1.0  # a stream silent this long is over: the missing ones are read by index
PARAM_READ_RETRIES = 3
HEARTBEAT_PERIOD_S = 1.0

VEHICLE = (1, mav.MAV_COMP_ID_AUTOPILOT1)


@dataclass
class Step:
    """One state of the connect sequence: how it ended, by QGroundControl's rule."""

    name: str
    ok: bool = False  # ended as QGroundControl wants it to (the data it asked for, or a clean "no")
    skipped: bool = False  # not run: QGroundControl would not run it for this vehicle
    ack: int | None = None  # the COMMAND_ACK result of a request-message step
    failure: str = ""  # "", "command error", "no ack", "no message", or a protocol step's reason
    retries: int = 0
    elapsed_s: float = 0.0
    started_s: float = field(default_factory=time.monotonic)
    messages: list[Any] = field(default_factory=list)


@dataclass
class Connect:
    """The whole sequence's outcome, as QGroundControl would hold it afterwards."""

    heartbeat: Any = None
    capabilities: int = 0
    max_proto_version: int = 0  # 100 after a failed PROTOCOL_VERSION: MAVLink 1
    params: dict[str, float] = field(default_factory=dict)
    param_count: int = -1
    mission: list[Any] = field(default_factory=list)
    fence: list[Any] | None = None
    rally: list[Any] | None = None
    steps: dict[str, Step] = field(default_factory=dict)


class QgcPeer:
    """QGroundControl's connect sequence over ``uri`` (module docstring)."""

    def __init__(self, uri: str, key: bytes | None = None, sysid: int = 255,
                 compid: int = mav.MAV_COMP_ID_MISSIONPLANNER, link_id: int = 1) -> None:
        self.conn = mavutil.mavlink_connection(uri, source_system=sysid, source_component=compid)
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True, link_id=link_id)
        self.received: list[Any] = []
        self._heartbeat_s = -1e9

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> QgcPeer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- the link

    def send(self, msg: Any) -> None:
        self.conn.mav.send(msg)

    def heartbeat(self) -> None:
        self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                                mav.MAV_STATE_ACTIVE, 3))
        self._heartbeat_s = time.monotonic()

    def recv(self, timeout_s: float) -> Any | None:
        """The next message from the vehicle within ``timeout_s`` (kept in ``received``), heartbeats sent
        meanwhile."""
        deadline = time.monotonic() + timeout_s
        while True:
            now = time.monotonic()
            if now - self._heartbeat_s >= HEARTBEAT_PERIOD_S:
                self.heartbeat()
            left = deadline - now
            if left <= 0:
                return None
            m = self.conn.recv_match(blocking=True, timeout=min(left, HEARTBEAT_PERIOD_S / 4))
            if m is None or m.get_type() == "BAD_DATA":
                continue
            self.received.append(m)
            if (m.get_srcSystem(), m.get_srcComponent()) == VEHICLE:
                return m

    def wait(self, pred: Any, timeout_s: float) -> Any | None:
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            m = self.recv(left)
            if m is not None and pred(m):
                return m
        return None

    # ---------------------------------------------------------------- request message

    def request_message(self, step: Step, msg_id: int, param2: float = 0.0) -> Any | None:
        """MAV_CMD_REQUEST_MESSAGE as QGroundControl sends and judges it: the message, or None with
        ``step.failure`` set."""
        want = mav.mavlink_map[msg_id].msgname if msg_id in mav.mavlink_map else None
        message = None
        for attempt in range(COMMAND_RETRIES + 1):
            step.retries = attempt
            self.send(mav.MAVLink_command_long_message(*VEHICLE, mav.MAV_CMD_REQUEST_MESSAGE, attempt, msg_id,
                                                       param2, 0, 0, 0, 0, 0))
            deadline = time.monotonic() + COMMAND_ACK_TIMEOUT_S
            ack = None
            while ack is None and (left := deadline - time.monotonic()) > 0:
                m = self.recv(left)
                if m is None:
                    continue
                if want is not None and m.get_type() == want:
                    message = m  # before the ACK: kept, as RequestMessageCoordinator does
                elif m.get_type() == "COMMAND_ACK" and m.command == mav.MAV_CMD_REQUEST_MESSAGE:
                    ack = m
            if ack is None:
                continue
            step.ack = int(ack.result)
            if ack.result != mav.MAV_RESULT_ACCEPTED:
                step.failure = "command error"
                return None
            if message is None and want is not None:
                message = self.wait(lambda m: m.get_type() == want, MESSAGE_WAIT_S)
            if message is None:
                step.failure = "no message"
                return None
            step.messages.append(message)
            return message
        step.failure = "no ack"
        return None

    # ---------------------------------------------------------------- the sequence

    def connect(self, heartbeat_timeout_s: float = 5.0, *, mission_types: bool | None = None) -> Connect:
        """Run the whole sequence; ``mission_types`` True reads the geofence and rally points whatever the
        capability bits say (None: as QGroundControl, by the bits)."""
        out = Connect()
        self.heartbeat()
        out.heartbeat = self.wait(lambda m: m.get_type() == "HEARTBEAT", heartbeat_timeout_s)
        if out.heartbeat is None:
            raise AssertionError(f"no HEARTBEAT from the vehicle {VEHICLE} within {heartbeat_timeout_s} s")
        ardupilot = out.heartbeat.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA

        s = self._step(out, "autopilot_version")
        av = self.request_message(s, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        self._end(s, ok=av is not None)
        out.capabilities = int(av.capabilities) if av is not None else 0

        s = self._step(out, "protocol_version")
        if ardupilot:
            s.skipped = s.ok = True
        else:
            pv = self.request_message(s, mavlink_extra.MSG_ID_PROTOCOL_VERSION)
            out.max_proto_version = int(pv.max_version) if pv is not None else 100
            self._end(s, ok=pv is not None)

        s = self._step(out, "standard_modes")
        index = 1
        while True:
            modes = self.request_message(s, mavlink_extra.MSG_ID_AVAILABLE_MODES, index)
            if modes is None or modes.mode_index >= modes.number_modes:
                break
            index = modes.mode_index + 1
        # a refusal is the clean end; a timeout ends it too, but after waiting
        self._end(s, ok=s.failure in ("", "command error"))

        s = self._step(out, "component_information")
        meta = self.request_message(s, mavlink_extra.MSG_ID_COMPONENT_METADATA)
        if meta is None and s.failure == "command error":
            s.failure = ""
            meta = self.request_message(s, mavlink_extra.MSG_ID_COMPONENT_INFORMATION)
        self._end(s, ok=s.failure in ("", "command error"))

        s = self._step(out, "parameters")
        self._parameters(out, s)

        mission_int = bool(out.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT)
        s = self._step(out, "mission")
        out.mission = self._plan(s, mav.MAV_MISSION_TYPE_MISSION, mission_int)
        for name, bit, mtype in (("fence", mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE, mav.MAV_MISSION_TYPE_FENCE),
                                 ("rally", mav.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY, mav.MAV_MISSION_TYPE_RALLY)):
            s = self._step(out, name)
            supported = bool(out.capabilities & bit) and out.max_proto_version >= 200
            if not (supported if mission_types is None else mission_types):
                s.skipped = s.ok = True
                continue
            setattr(out, name, self._plan(s, mtype, mission_int))
        return out

    def _step(self, out: Connect, name: str) -> Step:
        s = out.steps[name] = Step(name)
        return s

    @staticmethod
    def _end(s: Step, ok: bool) -> None:
        s.ok = ok
        s.elapsed_s = time.monotonic() - s.started_s

    def _parameters(self, out: Connect, s: Step) -> None:
        self.send(mav.MAVLink_param_request_list_message(VEHICLE[0], mav.MAV_COMP_ID_ALL))
        got: dict[int, Any] = {}

        def take(m: Any) -> None:
            if m.get_type() == "PARAM_VALUE":
                got[int(m.param_index)] = m
                out.param_count = int(m.param_count)

        while (m := self.recv(PARAM_QUIET_S)) is not None:
            take(m)
            if out.param_count >= 0 and len(got) >= out.param_count:
                break
        for attempt in range(PARAM_READ_RETRIES):
            missing = [i for i in range(max(out.param_count, 0)) if i not in got]
            if not missing:
                break
            s.retries = attempt + 1
            for i in missing:
                self.send(mav.MAVLink_param_request_read_message(*VEHICLE, b"", i))
            while (m := self.recv(PARAM_QUIET_S)) is not None:
                take(m)
        out.params = {str(m.param_id): float(m.param_value) for m in got.values()}
        s.messages = [got[i] for i in sorted(got)]
        complete = out.param_count > 0 and len(got) == out.param_count
        s.failure = "" if complete else f"{len(got)} of {out.param_count} parameters"
        self._end(s, ok=complete)

    def _plan(self, s: Step, mission_type: int, mission_int: bool) -> list[Any]:
        """PlanManager's read: MISSION_COUNT, each item, MISSION_ACK ACCEPTED; a retry per timeout."""
        def reply(names: tuple[str, ...], send: Any) -> Any | None:
            for _attempt in range(PLAN_RETRIES + 1):
                send()
                m = self.wait(lambda m: m.get_type() in names and getattr(m, "mission_type", 0) == mission_type,
                              PLAN_ACK_TIMEOUT_S)
                if m is not None:
                    return m
                s.retries += 1
            return None

        count = reply(("MISSION_COUNT", "MISSION_ACK"), lambda: self.send(
            mav.MAVLink_mission_request_list_message(*VEHICLE, mission_type)))
        items: list[Any] = []
        if count is None or count.get_type() == "MISSION_ACK":
            s.failure = "no MISSION_COUNT" if count is None else f"MISSION_ACK {count.type}"
            self._end(s, ok=False)
            return items
        request = mav.MAVLink_mission_request_int_message if mission_int else mav.MAVLink_mission_request_message
        for seq in range(int(count.count)):
            item = reply(("MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK"), lambda seq=seq: self.send(
                request(*VEHICLE, seq, mission_type)))
            if item is None or item.get_type() == "MISSION_ACK" or item.seq != seq:
                s.failure = f"item {seq}: {'nothing' if item is None else item.get_type()}"
                self._end(s, ok=False)
                return items
            items.append(item)
        self.send(mav.MAVLink_mission_ack_message(*VEHICLE, mav.MAV_MISSION_ACCEPTED, mission_type))
        s.messages = [count, *items]
        self._end(s, ok=True)
        return items
