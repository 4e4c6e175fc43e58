"""QGroundControl's initial-connect sequence against the ground-station face, on real UDP sockets on 127.0.0.1:
the vehicle's GcsService on a MavlinkLink in front of a real VehicleTick, and ``qgc_peer.QgcPeer`` replaying
what QGroundControl sends on connect, in its order, each step judged by QGroundControl's own rule. Every step
must end as QGroundControl wants: AUTOPILOT_VERSION with MAVLink 2, PROTOCOL_VERSION 200 (not the MAVLink 1
fallback), standard modes and component information refused at once (no waiting on a timeout), every
parameter, the mission (empty too), the geofence and rally points not asked for (no capability bit) and empty
when asked; the same under MAVLink 2 signing, and against the app in its own process flying the SITL."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from qgc_peer import COMMAND_ACK_TIMEOUT_S, MESSAGE_WAIT_S, Connect, QgcPeer
from test_gcs_signing_udp import CFG, KEY, Vehicle
from test_mavlink_link import free_port

from app.config import load_config
from app.mission_files import loiter_time, waypoint
from app.params import ParamTable
from app.services.gcs import GcsService
from app.vehicle import UploadMission
from drivers import mavlink_extra
from drivers.mavlink_signing import MavlinkSigning
from tests.system.stack import Stack
from tests.unit.mavlink_loopback import serving

mav = mavutil.mavlink
ORIGIN = (CFG.sensors.gps.origin_lat_deg, CFG.sensors.gps.origin_lon_deg)
CONNECT_S = 8.0  # the whole sequence: a prompt vehicle needs a fraction of a second


@contextlib.asynccontextmanager
async def vehicle_on(port: int, signing: MavlinkSigning | None = None, *, mission: bool = True,
                     service: type[GcsService] = GcsService) -> AsyncIterator[Vehicle]:
    v = Vehicle(f"udpin:127.0.0.1:{port}", signing)
    if service is not GcsService:
        v.service = service(v.vehicle, [v.link], v.bus, CFG, v.service.params, None, signing=signing)
    if mission:
        v.vehicle.step(1, fix=True)
        lat, lon = ORIGIN
        items = (waypoint(0, lat + 0.003, lon, 2.0), waypoint(1, lat + 0.003, lon + 0.004, 2.0),
                 loiter_time(2, 0.0, 0.0, 30.0))
        assert v.vehicle.apply(UploadMission(items, source="test")).accepted
    async with v.link, serving(v.service):
        yield v


async def connect(port: int, key: bytes | None = None, **kw: Any) -> tuple[Connect, QgcPeer]:
    """The peer's whole sequence, in a thread (it blocks) beside the vehicle on this loop."""
    def go() -> tuple[Connect, QgcPeer]:
        with QgcPeer(f"udpout:127.0.0.1:{port}", key=key) as peer:
            return peer.connect(**kw), peer

    return await asyncio.wait_for(asyncio.to_thread(go), CONNECT_S + 10.0)


def run(coro_fn: Callable[[], Any], timeout_s: float = 40.0) -> None:
    asyncio.run(asyncio.wait_for(coro_fn(), timeout_s))


def assert_connect_as_qgc_wants(c: Connect, v: Vehicle, n_items: int) -> None:
    """Every step of the sequence ended as QGroundControl wants it to."""
    st = c.steps
    hb = c.heartbeat
    assert hb.type == mav.MAV_TYPE_SUBMARINE and hb.autopilot == mav.MAV_AUTOPILOT_GENERIC
    assert bytes(hb.get_msgbuf())[0] == mav.PROTOCOL_MARKER_V2
    # 1: AUTOPILOT_VERSION at the first request, with the bits QGroundControl acts on
    s = st["autopilot_version"]
    assert s.ok and s.ack == mav.MAV_RESULT_ACCEPTED and s.retries == 0, s
    for bit in (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2, mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
                mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT):
        assert c.capabilities & bit, bit
    assert not c.capabilities & (mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mav.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)
    # 2: PROTOCOL_VERSION: MAVLink 2 stays (the fallback would be 100)
    s = st["protocol_version"]
    assert s.ok and not s.skipped and s.ack == mav.MAV_RESULT_ACCEPTED and s.retries == 0, s
    pv = s.messages[0]
    assert (pv.version, pv.min_version, pv.max_version) == (200, 100, 200) and c.max_proto_version == 200
    # 3, 4: refused at once: a clean end, neither a retry nor a wait for the message
    for name in ("standard_modes", "component_information"):
        s = st[name]
        assert s.ok and s.ack == mav.MAV_RESULT_DENIED and s.failure == "command error", s
        assert s.retries == 0 and s.elapsed_s < min(COMMAND_ACK_TIMEOUT_S, MESSAGE_WAIT_S), s
    # 5: every parameter in the first stream, as the table holds it
    s = st["parameters"]
    table = v.service.params
    assert s.ok and s.retries == 0 and c.param_count == len(table) == len(c.params), s.failure
    for pid, value in c.params.items():
        assert value == float(np.float32(table.value(pid))), pid  # REAL32 on the wire
    assert {m.param_type for m in s.messages} == {mav.MAV_PARAM_TYPE_REAL32}
    # 6: the mission, read item by item with MISSION_REQUEST_INT and closed with MISSION_ACK
    s = st["mission"]
    assert s.ok and s.retries == 0 and [m.seq for m in c.mission] == list(range(n_items)), s.failure
    assert all(m.get_type() == "MISSION_ITEM_INT" for m in c.mission)
    assert v.service.stats.mission.downloads == 1 and v.service.stats.mission.items_served == n_items
    # the vehicle answered every request with ACCEPTED or a refusal, never silence
    assert v.service.stats.commands == {"ACCEPTED": 2, "DENIED": 3}, v.service.stats.commands
    assert not v.service.stats.unsupported_commands and v.service.stats.bad_messages == 0


def test_qgc_connect_sequence_ends_as_qgc_wants() -> None:
    """GIVEN a vehicle holding a 3-item mission WHEN QGroundControl's connect sequence runs over UDP THEN
    each step ends as QGroundControl wants (``assert_connect_as_qgc_wants``): MAVLink 2 kept, modes and
    component information refused at once without a STATUSTEXT, every parameter, the 3 items; the geofence
    and rally points not asked (no capability bit); nothing the vehicle said was a warning."""
    port = free_port()

    async def scenario() -> None:
        async with vehicle_on(port) as v:
            c, peer = await connect(port)
            assert_connect_as_qgc_wants(c, v, 3)
            assert c.mission[0].command == mav.MAV_CMD_NAV_WAYPOINT and c.mission[2].command == \
                mav.MAV_CMD_NAV_LOITER_TIME
            assert c.steps["fence"].skipped and c.steps["rally"].skipped and c.fence is None is c.rally
            texts = [m.text for m in peer.received if m.get_type() == "STATUSTEXT"]
            assert not [m for m in peer.received if m.get_type() == "STATUSTEXT"
                        and m.severity <= mav.MAV_SEVERITY_WARNING], texts
            assert sum(s.elapsed_s for s in c.steps.values()) < CONNECT_S

    run(scenario)


def test_an_empty_mission_and_a_geofence_and_rally_asked_anyway_complete() -> None:
    """GIVEN a vehicle without a mission WHEN the sequence runs, and reads the geofence and rally points too
    (as a ground station that ignores the capability bits would) THEN the mission read completes with 0 items,
    and so do the geofence and rally reads (MISSION_COUNT 0 each, no error ACK)."""
    port = free_port()

    async def scenario() -> None:
        async with vehicle_on(port, mission=False) as v:
            c, peer = await connect(port, mission_types=True)
            assert_connect_as_qgc_wants(c, v, 0)
            for name in ("mission", "fence", "rally"):
                s = c.steps[name]
                assert s.ok and not s.skipped and s.retries == 0 and s.messages[0].count == 0, (name, s)
            assert c.fence == [] and c.rally == []
            assert not [m for m in peer.received if m.get_type() == "MISSION_ACK"]  # no error answer

    run(scenario)


def test_qgc_connect_sequence_under_signing() -> None:
    """GIVEN a vehicle signing with a key and a QGroundControl with the same key WHEN the sequence runs THEN
    every step ends as without signing, PROTOCOL_VERSION included (MAVLink 2 stays: QGroundControl can go on
    signing its commands), everything received is signed and nothing was refused."""
    port = free_port()

    async def scenario() -> None:
        async with vehicle_on(port, MavlinkSigning(KEY)) as v:
            c, peer = await connect(port, key=KEY)
            assert_connect_as_qgc_wants(c, v, 3)
            assert c.steps["protocol_version"].messages[0].get_signed()
            assert peer.received and all(m.get_signed() for m in peer.received)
            assert not v.refused and not v.service.stats.signing_refused

    run(scenario)


class _RefusingProtocolVersion(GcsService):
    """The answer before this vehicle had PROTOCOL_VERSION: REQUEST_MESSAGE(300) DENIED."""

    def _message_once(self, msg_id: int) -> list[Any] | None:
        return None if msg_id == mavlink_extra.MSG_ID_PROTOCOL_VERSION else super()._message_once(msg_id)


def test_the_peer_tells_the_mavlink1_fallback() -> None:
    """GIVEN a vehicle that refuses REQUEST_MESSAGE(PROTOCOL_VERSION), as this one did WHEN the sequence runs
    THEN the peer judges that step failed and, by QGroundControl's rule, the vehicle MAVLink 1 (max 100): the
    check above can fail."""
    port = free_port()

    async def scenario() -> None:
        async with vehicle_on(port, service=_RefusingProtocolVersion):
            c, _peer = await connect(port)
            s = c.steps["protocol_version"]
            assert not s.ok and s.ack == mav.MAV_RESULT_DENIED and c.max_proto_version == 100
            assert c.steps["parameters"].ok and c.steps["mission"].ok  # the sequence goes on regardless

    run(scenario)


@pytest.mark.slow(s=60)
def test_qgc_connect_sequence_against_the_app_process(tmp_path: Path) -> None:
    """GIVEN the app in its own process (sitl profile) flying the SITL, sending its ground-station traffic to
    a UDP port WHEN QGroundControl's sequence runs there THEN every step ends as QGroundControl wants, as
    in-process: the app's own wiring (its links, its dialect) answers PROTOCOL_VERSION too."""
    cfg = load_config(profiles=["sitl"])
    with Stack(tmp_path, sim_args=["--no-mission", "--speed", "1", "--duration-s", "300"]) as stack:
        stack.start_sitl()
        stack.start_app()
        with QgcPeer(f"udpin:127.0.0.1:{stack.gcs_port}") as peer:
            c = peer.connect(heartbeat_timeout_s=90.0)
        st = c.steps
        assert st["autopilot_version"].ok and c.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2, st
        s = st["protocol_version"]
        assert s.ok and s.retries == 0 and c.max_proto_version == 200, s
        for name in ("standard_modes", "component_information"):
            assert st[name].ok and st[name].ack == mav.MAV_RESULT_DENIED and st[name].retries == 0, st[name]
        assert st["parameters"].ok and c.param_count == len(ParamTable.from_config(cfg)), st["parameters"]
        assert st["mission"].ok and c.mission == [] and st["fence"].skipped and st["rally"].skipped, st["mission"]
        assert all(s.retries == 0 for s in st.values()), st
