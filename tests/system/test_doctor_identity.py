"""The doctor's ground-station identity row, on real UDP sockets on 127.0.0.1: a pymavlink peer where a ground
station (or BlueOS's MAVLink router) would be heartbeats as the components it stands for, and the doctor's
``check_gcs`` listens on the app's ground-station link.

GIVEN the app's identity toward the ground station (system 1, component 1) WHEN a peer heartbeats as ArduSub
with its default identity (also system 1, component 1) THEN the row is WARN and its fix names SYSID_THISMAV and
the router's endpoint; WHEN ArduSub is system 2 and QGroundControl is heard too THEN the row is OK and lists
both; WHEN one identity is heard with two kinds (an autopilot and a companion) THEN WARN; WHEN the link only
echoes the doctor's own heartbeat back THEN OK (the doctor is not another component).
"""

from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path

import drivers  # noqa: F401  (first: it sets MAVLINK20=1, which pymavlink's mavutil reads when imported)

# isort: split
import pytest
from pymavlink import mavutil

from app.config import load_config
from tools.harness import free_udp_port
from tools.preflight import OK, WARN, Row, check_gcs

pytestmark = pytest.mark.slow(s=12)

mav = mavutil.mavlink
ARDUSUB = (mav.MAV_TYPE_SUBMARINE, mav.MAV_AUTOPILOT_ARDUPILOTMEGA)
QGC = (mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID)
COMPANION = (mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_GENERIC)
HEARTBEAT_PERIOD_S = 0.25


class Peer(threading.Thread):
    """The other end of the ground-station link (``udpin``: it answers whoever sent last, as a router's UDP
    server endpoint or QGroundControl's UDP link does): once the doctor has sent, a heartbeat from each
    (sysid, compid, kind) every HEARTBEAT_PERIOD_S; with ``echo`` it sends back every heartbeat it gets."""

    def __init__(self, port: int, components: list[tuple[int, int, tuple[int, int]]], *, echo: bool = False) -> None:
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=250)
        self.senders = [(mav.MAVLink(self.conn, srcSystem=s, srcComponent=c), kind) for s, c, kind in components]
        self.echo = echo
        self.heard_doctor = 0
        self.stopped = threading.Event()

    def run(self) -> None:
        next_s = 0.0
        while not self.stopped.is_set():
            m = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.05)
            if m is not None:
                self.heard_doctor += 1
                if self.echo:
                    self.conn.write(m.get_msgbuf())
            if self.conn.clients and time.monotonic() >= next_s:  # the doctor heard from: it has an address
                next_s = time.monotonic() + HEARTBEAT_PERIOD_S
                for sender, (mav_type, autopilot) in self.senders:
                    sender.heartbeat_send(mav_type, autopilot, 0, 0, mav.MAV_STATE_ACTIVE)

    def __enter__(self) -> Peer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stopped.set()
        self.join(timeout=5.0)
        self.conn.close()


def identity_row(tmp: Path, components: list[tuple[int, int, tuple[int, int]]], *, echo: bool = False) -> Row:
    port = free_udp_port()
    cfg = load_config(overrides={"links": {"gcs_uris": [f"udpout:127.0.0.1:{port}"]}})
    assert (cfg.links.gcs.sysid, cfg.links.gcs.compid) == (1, 1)  # the app's default identity
    with Peer(port, components, echo=echo) as peer:
        rows = {r.check: r for r in asyncio.run(check_gcs(cfg, tmp / "params.toml"))}
    assert peer.heard_doctor >= 2  # the doctor heartbeats once a second while it listens
    assert rows["ground stations"].status == OK, rows
    return rows["ground-station identity"]


def test_ardusub_at_its_default_identity_is_the_apps_identity_warn(tmp_path: Path) -> None:
    row = identity_row(tmp_path, [(1, 1, ARDUSUB), (255, 190, QGC)])
    assert row.status == WARN, row
    assert "system 1 component 1, the app's identity" in row.value and "SUBMARINE/ARDUPILOTMEGA" in row.value
    assert "SYSID_THISMAV = 2" in row.fix and "links.autopilot.target_sysid = 2" in row.fix
    assert "router" in row.fix and "docs/vehicle.md" in row.fix


def test_ardusub_moved_to_system_2_is_ok_and_everyone_heard_is_listed(tmp_path: Path) -> None:
    row = identity_row(tmp_path, [(2, 1, ARDUSUB), (255, 190, QGC)])
    assert row.status == OK, row
    assert "2/1 SUBMARINE/ARDUPILOTMEGA" in row.value and "255/190 GCS/INVALID" in row.value
    assert row.fix == ""


def test_two_kinds_under_one_identity_warn(tmp_path: Path) -> None:
    row = identity_row(tmp_path, [(2, 1, ARDUSUB), (2, 1, COMPANION)])
    assert row.status == WARN, row
    assert "system 2 component 1 is two components" in row.value
    assert "ONBOARD_CONTROLLER/GENERIC" in row.value and "SUBMARINE/ARDUPILOTMEGA" in row.value
    assert "SYSID_THISMAV" in row.fix


def test_the_doctors_own_heartbeat_echoed_back_is_not_another_component(tmp_path: Path) -> None:
    row = identity_row(tmp_path, [], echo=True)
    assert row.status == OK, row
    assert "no other heartbeat" in row.value
