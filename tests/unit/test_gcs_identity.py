"""The ground-station face's identity and what ground stations do on connect: HEARTBEAT, AUTOPILOT_VERSION,
PROTOCOL_VERSION, QGroundControl's connect-time probes, PING, MAVFTP, STATUSTEXT chunks, strangers ignored;
and every MAVLink number the project copies, pinned to pymavlink's."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable

from mavlink_loopback import Stack, serving
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from app import runlog
from app.config import load_config
from app.mission import MissionResult
from app.services import gcs_telemetry
from app.services.bus import Topic
from app.vehicle import Notice, Outcome, Severity
from drivers.vocab.messages import MissionCommand

CFG = load_config(overrides={"links": {"gcs": {"heartbeat_rate_hz": 10.0}}})
ENCODINGS = mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE


def run(coro_fn: Callable[[], Awaitable[None]], timeout_s: float = 10.0) -> None:
    asyncio.run(asyncio.wait_for(coro_fn(), timeout_s))


def test_copied_mavlink_numbers_equal_pymavlinks() -> None:
    """GIVEN the enums the pure cores copy from MAVLink THEN each value is pymavlink's."""
    for o in Outcome:
        assert o.value == getattr(mavlink, f"MAV_RESULT_{o.name}"), o
    for s in Severity:
        assert s.value == getattr(mavlink, f"MAV_SEVERITY_{s.name}"), s
    for r in MissionResult:
        assert r.value == getattr(mavlink, f"MAV_MISSION_{r.name}"), r
    assert len(MissionResult) == len([e for e in mavlink.enums["MAV_MISSION_RESULT"].values()
                                      if not e.name.endswith("ENUM_END")])
    for c in MissionCommand:
        assert c.value == getattr(mavlink, f"MAV_CMD_{c.name}"), c
    assert runlog.WARNING_SEVERITY == mavlink.MAV_SEVERITY_WARNING


def test_heartbeat_says_submarine_armed_and_the_mission_state() -> None:
    """GIVEN the service WHEN a ground station listens THEN HEARTBEATs come from component 1 as a generic
    submarine without the custom-mode flag; custom_mode follows the mission state (IDLE 0, ARMED 1, ABORT 5),
    SAFETY_ARMED while armed, system_status STANDBY then CRITICAL on ABORT."""
    async def scenario() -> None:
        s = Stack(CFG)
        gcs = s.gcs[0]
        async with serving(s.service):
            hb = await gcs.expect("HEARTBEAT")
            assert hb.get_srcSystem() == CFG.links.gcs.sysid and hb.get_srcComponent() == 1
            assert hb.type == mavlink.MAV_TYPE_SUBMARINE and hb.autopilot == mavlink.MAV_AUTOPILOT_GENERIC
            assert hb.custom_mode == 0 and hb.system_status == mavlink.MAV_STATE_STANDBY
            assert not hb.base_mode & (mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
            assert hb.get_header().mlen > 0 and gcs.received[0].get_msgbuf()[0] == 0xFD  # MAVLink 2
            sent = len(gcs.received)
            assert await gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
            before_ack = gcs.received[sent:gcs.mark]
            hb = [m for m in before_ack if m.get_type() == "HEARTBEAT"][-1]  # at once on the change, not at 10 Hz
            assert hb.custom_mode == 1 and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            assert not hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            assert await gcs.command(mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 1) == mavlink.MAV_RESULT_ACCEPTED
            hb = await gcs.expect("HEARTBEAT", timeout_s=2.5)
            assert hb.custom_mode == 5 and hb.system_status == mavlink.MAV_STATE_CRITICAL
        s.close()

    run(scenario)


def test_autopilot_version_on_both_requests_with_one_parameter_encoding() -> None:
    async def scenario() -> None:
        s = Stack(CFG)
        gcs = s.gcs[0]
        async with serving(s.service):
            versions = []
            for cmd, p1 in ((mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
                            (mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)):
                assert await gcs.command(cmd, p1, math.nan, math.nan) == mavlink.MAV_RESULT_ACCEPTED
                versions.append(await gcs.expect("AUTOPILOT_VERSION"))
        for v in versions:
            caps = v.capabilities
            for bit in (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT, mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                        mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2):
                assert caps & bit
            assert caps & ENCODINGS == mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST  # exactly one encoding
            assert v.flight_sw_version == gcs_telemetry.flight_sw_version(gcs_telemetry.package_version())
            assert v.uid == versions[0].uid != 0
        major, minor = (int(x) for x in gcs_telemetry.package_version().split(".")[:2])
        assert versions[0].flight_sw_version >> 24 == major and (versions[0].flight_sw_version >> 16) & 0xFF == minor
        assert gcs_telemetry.vehicle_uid(CFG.vehicle.name, 1) == versions[0].uid  # stable: same name, same sysid
        s.close()

    run(scenario)


def test_protocol_version_message_is_mavlinks() -> None:
    """GIVEN pymavlink's dialect without PROTOCOL_VERSION THEN the class built for it has MAVLink's wire format:
    the CRC extra 217 and the 22-byte payload of MAVLink's C library (mavlink_msg_protocol_version.h, which
    QGroundControl is built with), and a frame packed by it is parsed back by pymavlink and by the tlog
    reader."""
    from drivers import mavlink_extra
    from drivers.tlogscan import scan_tlog

    cls = mavlink_extra.MAVLink_protocol_version_message
    assert mavlink.mavlink_map[300] is cls and cls.crc_extra == 217 and cls.unpacker.size == 22
    msg = mavlink_extra.protocol_version()
    frame = bytes(msg.pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=1)))
    got = mavlink.MAVLink(None).parse_buffer(frame)
    assert got is not None and len(got) == 1 and got[0].get_type() == "PROTOCOL_VERSION"
    assert (got[0].version, got[0].min_version, got[0].max_version) == (200, 100, 200)
    assert got[0].spec_version_hash == [0] * 8 == got[0].library_version_hash
    scan = scan_tlog(bytes(8) + frame)
    assert len(scan) == 1 and scan.msgid[0] == 300 and scan.table(300)["max_version"][0] == 200
    assert scan.stop == 8 + len(frame) and scan.bad_stretches == 0


def test_protocol_version_on_both_requests_so_qgc_keeps_mavlink2() -> None:
    """GIVEN QGroundControl's connect request REQUEST_MESSAGE(PROTOCOL_VERSION) to component 1, and
    MAV_CMD_REQUEST_PROTOCOL_VERSION WHEN answered THEN ACCEPTED, then PROTOCOL_VERSION 200 / 100 / 200 from
    component 1 (a refusal would drop the vehicle to MAVLink 1 in QGroundControl); no STATUSTEXT."""
    async def scenario() -> None:
        s = Stack(CFG)
        gcs = s.gcs[0]
        async with serving(s.service):
            for cmd, p1 in ((mavlink.MAV_CMD_REQUEST_MESSAGE, 300),
                            (mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1)):
                assert await gcs.command(cmd, p1, math.nan) == mavlink.MAV_RESULT_ACCEPTED
                pv = await gcs.expect("PROTOCOL_VERSION")
                assert pv.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
                assert (pv.version, pv.min_version, pv.max_version) == (200, 100, 200)
                assert not gcs.texts()
            assert s.service.stats.commands == {"ACCEPTED": 2} and not s.service.stats.unsupported_commands
        s.close()

    run(scenario)


def test_connect_probes_are_refused_at_once_without_text_and_other_ids_with_one() -> None:
    """GIVEN QGroundControl's probes for standard modes (AVAILABLE_MODES, mode index 1) and component metadata
    (COMPONENT_METADATA, then COMPONENT_INFORMATION) WHEN answered THEN each DENIED at once (its clean "no":
    no waiting for a timeout) and without a STATUSTEXT; a request for another message this vehicle never sends
    is DENIED with one."""
    from drivers import mavlink_extra

    async def scenario() -> None:
        s = Stack(CFG)
        gcs = s.gcs[0]
        async with serving(s.service):
            for mid, p2 in ((mavlink_extra.MSG_ID_AVAILABLE_MODES, 1), (mavlink_extra.MSG_ID_COMPONENT_METADATA, 0),
                            (mavlink_extra.MSG_ID_COMPONENT_INFORMATION, 0)):
                assert await gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mid, p2, timeout_s=0.5) == \
                    mavlink.MAV_RESULT_DENIED
            await asyncio.sleep(0.1)
            assert not gcs.texts(start=0)
            assert await gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_BATTERY_STATUS) == \
                mavlink.MAV_RESULT_DENIED
            await gcs.expect_text(lambda t: "BATTERY_STATUS (147) is not a message this vehicle sends" in t)
        s.close()

    run(scenario)


def test_ping_ftp_nak_and_long_statustext() -> None:
    """GIVEN what MAVSDK and MAVProxy send on connect WHEN a PING request and a MAVFTP OpenFileRO arrive THEN
    the PING is answered to its sender, the FTP request gets a NAK FileNotFound echoing its opcode and seq + 1;
    and a notice longer than 50 bytes goes out in STATUSTEXT chunks that join to the text."""
    async def scenario() -> None:
        s = Stack(CFG)
        gcs = s.gcs[0]
        async with serving(s.service):
            gcs.send(mavlink.MAVLink_ping_message(123456789, 42, 0, 0))
            pong = await gcs.expect("PING")
            assert (pong.time_usec, pong.seq, pong.target_system, pong.target_component) == (123456789, 42, 255, 190)
            req = [0] * 251
            req[0], req[1], req[3], req[4] = 7, 1, mavlink.MAV_FTP_OPCODE_OPENFILERO, 18
            req[12:30] = list(b"@PARAM/param.pck\x00\x00")
            gcs.send(mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, req))
            nak = await gcs.expect("FILE_TRANSFER_PROTOCOL")
            p = nak.payload
            assert p[0] | (p[1] << 8) == 0x0107 + 1 and p[3] == mavlink.MAV_FTP_OPCODE_NAK
            assert p[5] == mavlink.MAV_FTP_OPCODE_OPENFILERO and p[4] == 1
            assert p[12] == mavlink.MAV_FTP_ERR_FILENOTFOUND
            assert s.service.stats.ftp_naks == 1 and s.service.stats.pings == 1
            text = "current identified: 0.213 +- 0.012 m/s to 101.4 +- 2.1 deg from 1412 centres, well done"
            mark = len(gcs.received)
            s.bus.publish(Topic.NOTICE, Notice(0.0, Severity.INFO, text))
            await gcs.expect("STATUSTEXT", lambda m: m.id != 0 and len(m.text) < 50, start=mark)
            chunks = gcs.matching("STATUSTEXT", lambda m: m.id != 0, start=mark)
            assert [c.chunk_seq for c in chunks] == [0, 1] and len({c.id for c in chunks}) == 1
            assert "".join(c.text for c in chunks) == text and chunks[0].severity == mavlink.MAV_SEVERITY_INFO
        s.close()

    run(scenario)


def test_a_system_not_allowed_is_ignored_and_counted() -> None:
    """GIVEN a ground station with a sysid not in links.gcs.allowed_sysids WHEN it arms, sets a parameter and
    asks for the parameters THEN nothing answers it, nothing changes, and its messages are counted."""
    async def scenario() -> None:
        s = Stack(CFG, gcs_sysid=77)
        gcs = s.gcs[0]
        async with serving(s.service):
            await gcs.expect("HEARTBEAT")  # the vehicle's heartbeat reaches everyone
            gcs.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"HDG_KP", 0.9, mavlink.MAV_PARAM_TYPE_REAL32))
            gcs.send(mavlink.MAVLink_param_request_list_message(1, 1))
            await asyncio.sleep(0.2)
            assert not gcs.matching("COMMAND_ACK", start=0) and not gcs.matching("PARAM_VALUE", start=0)
            assert not s.vehicle.tick.armed and s.params.value("HDG_KP") == CFG.control.heading.kp
            assert s.service.stats.ignored_sysids[77] >= 3 and s.service.stats.ignored_commands == 3
        s.close()

    run(scenario)


def test_a_tlog_reader_that_never_met_the_ground_station_face_reads_protocol_version() -> None:
    """GIVEN a PROTOCOL_VERSION frame in a tlog record WHEN a fresh process that imports only the tlog reader
    (``drivers.tlogscan``, as read_tlog and replay do) reads it THEN it decodes it (the class pymavlink leaves
    out is registered by the drivers, not by the ground-station face a reader never imports)."""
    import subprocess
    import sys

    from drivers import mavlink_extra

    frame = bytes(mavlink_extra.protocol_version().pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=1)))
    code = ("import sys; from drivers.tlogscan import scan_tlog, mav2; "
            "s = scan_tlog(bytes(8) + bytes.fromhex(sys.argv[1])); "
            "print(mav2.mavlink_map[int(s.msgid[0])].msgname if len(s) else 'bad', "
            "s.table(int(s.msgid[0]))['max_version'][0] if len(s) else '')")
    out = subprocess.run([sys.executable, "-c", code, frame.hex()], capture_output=True, text=True, timeout=60,
                         check=True).stdout.split()
    assert out == ["PROTOCOL_VERSION", "200"], out
