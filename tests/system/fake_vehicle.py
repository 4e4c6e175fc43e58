"""A scripted stand-in for the vehicle's ground-station face (docs/ground-station.md), for the tests of ``hrc-auv gcs``.

Just enough of the vehicle side, on a real UDP socket in its own process: HEARTBEAT (SUBMARINE, the mission
state in custom_mode, SAFETY_ARMED, CRITICAL on ABORT), a REAL32 parameter table with ranges (out of range:
the old value echoed and a STATUSTEXT naming the range), the mission protocol as a vehicle (the first
MISSION_ITEM_INT of item 1 is "lost" and re-requested once; a latitude beyond 90 deg is refused with
MAV_MISSION_INVALID_PARAM5_X and the mission held before is kept), arm / MISSION_START answered by
COMMAND_ACK, then the circle manoeuvre (CID_ENABLE) and one item per ``--item-period-s`` with
MISSION_CURRENT, MISSION_ITEM_REACHED, WIND_COV, NAMED_VALUE_FLOAT and GLOBAL_POSITION_INT, to COMPLETE.
Faults on demand: ``--abort-at-item``, ``--silent-at-item`` (the link goes quiet).

    python tests/system/fake_vehicle.py --link udpout:127.0.0.1:PORT [options]

It prints one line once its link is open, and a JSON summary of what it saw when it ends (SIGTERM).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from typing import Any

import drivers  # noqa: F401  (first: it sets MAVLINK20=1 for pymavlink)

# isort: split
from pymavlink import mavutil

from app.mission import MissionState

mav = mavutil.mavlink
ALLOWED_GCS = (255, 245)
TELEMETRY_PERIOD_S = 0.5
REREQUEST_S = 0.5
CHUNK = 50  # STATUSTEXT.text
PARAMS: dict[str, tuple[float, float, float]] = {  # id: (default, min, max)
    "HDG_KP": (0.8, 0.0, 5.0), "HDG_KI": (0.0, 0.0, 1.0), "HDG_KD": (0.2, 0.0, 5.0),
    "HDG_RATE_DPS": (0.8, 0.05, 4.0), "LOS_LOOK_M": (10.0, 1.0, 200.0), "WP_RADIUS_M": (5.0, 0.5, 100.0),
    "CID_ENABLE": (0.0, 0.0, 1.0), "CID_DURATION_S": (1800.0, 0.1, 7200.0), "CID_RUDDER_DEG": (20.0, 1.0, 30.0),
    "DEPTH_MAX_M": (10.0, 0.5, 100.0), "FS_GCS_TIMEOUT_S": (10.0, 1.0, 600.0), "FS_GCS_ACTION": (0.0, 0.0, 2.0),
}


class FakeVehicle:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.conn = mavutil.mavlink_connection(args.link, source_system=1, source_component=1)
        self.params = {k: v[0] for k, v in PARAMS.items()}
        self.state = MissionState.IDLE
        self.mission: list[Any] = []  # MISSION_ITEM_INT messages as accepted
        self.upload: dict[str, Any] | None = None
        self.item = 0
        self.t_item = 0.0
        self.cid_end = 0.0
        self.current_known = False
        self.silent = False
        self.text_id = 0
        self.to_lose = {"PARAM_SET": args.lose_first_param_set, "COMMAND_LONG": args.lose_first_command}
        self.gcs = (255, 190)  # (sysid, compid) of the ground station that spoke last: answers go to it
        self.stop = False
        self.seen: dict[str, Any] = {"rerequests": 0, "param_sets": 0, "commands": [], "uploads_accepted": 0,
                                     "uploads_refused": 0, "gcs_heartbeats": 0, "ignored": 0, "lost": []}

    # ----- sending ---------------------------------------------------------------------------------

    def send(self, msg: Any) -> None:
        if not self.silent:
            self.conn.mav.send(msg)

    def heartbeat(self) -> None:
        armed = mav.MAV_MODE_FLAG_SAFETY_ARMED if self.state not in (MissionState.IDLE,) else 0
        status = {MissionState.IDLE: mav.MAV_STATE_STANDBY, MissionState.ABORT: mav.MAV_STATE_CRITICAL}.get(
            self.state, mav.MAV_STATE_ACTIVE)
        self.send(self.conn.mav.heartbeat_encode(mav.MAV_TYPE_SUBMARINE, mav.MAV_AUTOPILOT_GENERIC, armed,
                                                 int(self.state), status))

    def text(self, severity: int, text: str) -> None:
        raw = text.encode()
        if len(raw) <= CHUNK:
            self.send(self.conn.mav.statustext_encode(severity, raw))
            return
        # MAVLink 2 long text: chunks under one id, ended by a chunk shorter than 50 (empty if need be)
        self.text_id += 1
        chunks = [raw[i:i + CHUNK] for i in range(0, len(raw), CHUNK)]
        if len(chunks[-1]) == CHUNK:
            chunks.append(b"")
        for k, chunk in enumerate(chunks):
            self.send(self.conn.mav.statustext_encode(severity, chunk, self.text_id, k))

    def go(self, to: MissionState, reason: str, severity: int = mav.MAV_SEVERITY_INFO) -> None:
        self.text(severity, f"{self.state.name} -> {to.name}: {reason}")
        self.state = to
        self.heartbeat()

    def param_value(self, pid: str) -> None:
        self.send(self.conn.mav.param_value_encode(pid.encode(), self.params[pid], mav.MAV_PARAM_TYPE_REAL32,
                                                   len(self.params), list(self.params).index(pid)))

    def ack(self, mission_result: int) -> None:
        self.send(self.conn.mav.mission_ack_encode(*self.gcs, mission_result, 0))

    def request(self, seq: int) -> None:
        self.send(self.conn.mav.mission_request_int_encode(*self.gcs, seq, 0))
        if self.upload is not None:
            self.upload["t"] = time.monotonic()

    def telemetry(self) -> None:
        n, e = (self.args.current_north_mps, self.args.current_east_mps) if self.current_known else (math.nan,) * 2
        self.send(self.conn.mav.wind_cov_encode(0, n, e, 0.0, 0.0004, math.nan, 0.0, math.nan, math.nan))
        for name, v in (("cur_spd", math.hypot(n, e)), ("cur_dir", math.degrees(math.atan2(e, n)) % 360.0),
                        ("pos_std", 1.5)):
            self.send(self.conn.mav.named_value_float_encode(0, name.encode(), v))
        if self.mission:
            self.send(self.conn.mav.mission_current_encode(min(self.item, len(self.mission) - 1), len(self.mission),
                                                           0, 0))
            it = self.mission[min(self.item, len(self.mission) - 1)]
            self.send(self.conn.mav.global_position_int_encode(0, it.x, it.y, 0, 0, 0, 0, 0, 9000))
        else:  # navigating from the start, as the vehicle does from its first fix
            self.send(self.conn.mav.global_position_int_encode(0, 231500000, -823600000, 0, 0, 0, 0, 0, 9000))

    # ----- receiving -------------------------------------------------------------------------------

    def handle(self, m: Any) -> None:
        kind = m.get_type()
        if kind == "HEARTBEAT":
            self.seen["gcs_heartbeats"] += 1
            return
        if m.get_srcSystem() not in ALLOWED_GCS:
            self.seen["ignored"] += 1
            return
        if self.to_lose.get(kind):  # as if lost on the way: the ground station must resend
            self.to_lose[kind] = False
            self.seen["lost"].append(kind)
            return
        self.gcs = (m.get_srcSystem(), m.get_srcComponent())
        handler = getattr(self, "on_" + kind.lower(), None)
        if handler is not None:
            handler(m)

    def on_param_request_list(self, m: Any) -> None:
        for pid in self.params:
            self.param_value(pid)

    def on_param_request_read(self, m: Any) -> None:
        pid = m.param_id if m.param_index < 0 else list(self.params)[m.param_index]
        if pid in self.params:
            self.param_value(pid)

    def on_param_set(self, m: Any) -> None:
        self.seen["param_sets"] += 1
        pid = m.param_id
        if pid not in self.params:
            self.text(mav.MAV_SEVERITY_WARNING, f"PARAM_SET {pid}: unknown parameter")
            return
        lo, hi = PARAMS[pid][1:]
        if not (math.isfinite(m.param_value) and lo <= m.param_value <= hi):
            self.text(mav.MAV_SEVERITY_WARNING, f"{pid} {m.param_value:g} refused: allowed [{lo:g}, {hi:g}]")
        else:
            self.params[pid] = m.param_value
        self.param_value(pid)

    def on_mission_count(self, m: Any) -> None:
        if m.count == 0:
            self.mission = []
            self.ack(mav.MAV_MISSION_ACCEPTED)
            return
        self.upload = {"count": m.count, "items": [], "dropped": False, "tries": 0, "t": 0.0}
        self.request(0)

    def on_mission_item_int(self, m: Any) -> None:
        up = self.upload
        if up is None:
            return
        expected = len(up["items"])
        if m.seq != expected:
            self.request(expected)
            return
        if m.seq == 1 and not up["dropped"]:  # as if this item were lost on the way: ask again
            up["dropped"] = True
            self.seen["rerequests"] += 1
            self.request(1)
            return
        if not -90.0 <= m.x / 1e7 <= 90.0:
            self.upload = None
            self.seen["uploads_refused"] += 1
            self.ack(mav.MAV_MISSION_INVALID_PARAM5_X)
            self.text(mav.MAV_SEVERITY_WARNING, f"item {m.seq}: latitude {m.x / 1e7:g} outside [-90, 90]")
            return
        up["items"].append(m)
        up["tries"] = 0
        if len(up["items"]) < up["count"]:
            self.request(len(up["items"]))
            return
        self.mission = up["items"]
        self.upload = None
        self.seen["uploads_accepted"] += 1
        self.ack(mav.MAV_MISSION_ACCEPTED)
        self.text(mav.MAV_SEVERITY_INFO, f"mission: {len(self.mission)} items accepted")

    def on_mission_request_list(self, m: Any) -> None:
        self.send(self.conn.mav.mission_count_encode(*self.gcs, len(self.mission), 0))

    def on_mission_request_int(self, m: Any) -> None:
        if 0 <= m.seq < len(self.mission):
            it = self.mission[m.seq]
            self.send(self.conn.mav.mission_item_int_encode(
                *self.gcs, it.seq, it.frame, it.command, it.current, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, 0))

    def on_mission_clear_all(self, m: Any) -> None:
        self.mission = []
        self.ack(mav.MAV_MISSION_ACCEPTED)

    def on_command_long(self, m: Any) -> None:
        self.seen["commands"].append(m.command)
        result = mav.MAV_RESULT_ACCEPTED
        if m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM and m.param1 == 1:
            if self.state in (MissionState.IDLE, MissionState.COMPLETE, MissionState.ABORT):
                self.go(MissionState.ARMED, "armed by command")
        elif m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM and m.param1 == 0:
            if self.state is not MissionState.IDLE:
                self.go(MissionState.IDLE, "disarmed by command")
        elif m.command == mav.MAV_CMD_MISSION_START:
            if self.state is MissionState.ARMED and self.mission:
                self.start()
            elif self.state not in (MissionState.CURRENT_ID, MissionState.RUNNING):  # a resend: already started
                result = mav.MAV_RESULT_DENIED
                self.text(mav.MAV_SEVERITY_WARNING, "MISSION_START refused: " +
                          ("no mission" if not self.mission else f"{self.state.name}, arm first"))
        else:
            result = mav.MAV_RESULT_UNSUPPORTED
        self.send(self.conn.mav.command_ack_encode(m.command, result, 0, 0, *self.gcs))

    # ----- the flight ------------------------------------------------------------------------------

    def start(self) -> None:
        now = time.monotonic()
        self.item = 0
        if self.params["CID_ENABLE"] == 1:
            self.cid_end = now + self.params["CID_DURATION_S"]
            self.go(MissionState.CURRENT_ID, "mission start: circle manoeuvre")
        else:
            self.current_known = True
            self.begin_running(now, "mission start")

    def begin_running(self, now: float, reason: str) -> None:
        self.t_item = now
        self.go(MissionState.RUNNING, reason)
        self.telemetry()

    def fly(self, now: float) -> None:
        if self.state is MissionState.CURRENT_ID and now >= self.cid_end:
            self.current_known = True
            self.text(mav.MAV_SEVERITY_INFO, "current identified")
            self.begin_running(now, "circle done")
        elif self.state is MissionState.RUNNING and now - self.t_item >= self.args.item_period_s:
            if self.item == self.args.missed_at_item:
                self.text(mav.MAV_SEVERITY_WARNING, f"Passed waypoint #{self.item} dist 14.2 m: missed by 9.2 m "
                          "(acceptance radius 5 m)")
            self.send(self.conn.mav.mission_item_reached_encode(self.item))
            self.item += 1
            self.t_item = now
            if self.item == self.args.abort_at_item:
                self.go(MissionState.ABORT, f"depth 12 m beyond DEPTH_MAX_M {self.params['DEPTH_MAX_M']:g}",
                        mav.MAV_SEVERITY_CRITICAL)
            elif self.item == self.args.silent_at_item:
                self.silent = True
            elif self.item >= len(self.mission):
                self.go(MissionState.COMPLETE, "mission complete")
            else:
                self.telemetry()

    def run(self) -> None:
        period_s = 1.0 / self.args.heartbeat_hz
        next_beat = next_tm = time.monotonic()
        while not self.stop:
            now = time.monotonic()
            if now >= next_beat:
                self.heartbeat()
                next_beat = now + period_s
            if now >= next_tm:
                self.telemetry()
                next_tm = now + TELEMETRY_PERIOD_S
            up = self.upload
            if up is not None and up["t"] and now - up["t"] > REREQUEST_S:
                up["tries"] += 1
                if up["tries"] > 5:
                    self.upload = None
                    self.ack(mav.MAV_MISSION_OPERATION_CANCELLED)
                else:
                    self.request(len(up["items"]))
            self.fly(now)
            self.conn.select(0.01)
            while (m := self.conn.recv_msg()) is not None:
                if m.get_type() != "BAD_DATA":
                    self.handle(m)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--link", required=True, help="e.g. udpout:127.0.0.1:14550")
    p.add_argument("--heartbeat-hz", type=float, default=1.0)
    p.add_argument("--item-period-s", type=float, default=0.3, help="time to fly one item")
    p.add_argument("--abort-at-item", type=int, default=-1, help="ABORT when this item would begin")
    p.add_argument("--silent-at-item", type=int, default=-1, help="stop sending when this item would begin")
    p.add_argument("--missed-at-item", type=int, default=-1,
                   help="this item passed outside its radius: ArduPilot's 'Passed waypoint' text, then its REACHED")
    p.add_argument("--lose-first-param-set", action="store_true", help="ignore the first PARAM_SET")
    p.add_argument("--lose-first-command", action="store_true", help="ignore the first COMMAND_LONG")
    p.add_argument("--current-north-mps", type=float, default=0.1)
    p.add_argument("--current-east-mps", type=float, default=0.1732)
    v = FakeVehicle(p.parse_args())

    def on_term(signum: int, frame: object) -> None:
        v.stop = True

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, on_term)
    print(f"fake vehicle: sending to {v.args.link}", flush=True)
    try:
        v.run()
    finally:
        v.conn.close()
        v.seen["params"] = v.params
        v.seen["mission_lat_deg"] = [it.x / 1e7 for it in v.mission]
        print(json.dumps(v.seen), flush=True)


if __name__ == "__main__":
    sys.exit(main())
