"""The mission protocol as a vehicle, with real MAVLink bytes: upload and download equal (a NaN yaw kept), a bad
item refused with its MAV_MISSION_RESULT and the mission held kept, lost / duplicated / out-of-order packets,
retries given up, clear, fence and rally, a mission loaded on the command line, and the mission's reports."""

from __future__ import annotations

import asyncio
import math
import struct
from collections.abc import Awaitable, Callable, Sequence
from typing import Any

from mavlink_loopback import Gcs, Stack, is_type, mission_item_int, once, serving
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from app.config import load_config
from app.mission import ItemReport, MissionOutput, MissionState, Transition
from app.mission_files import change_speed, item_to_params, return_to_launch, waypoint
from app.services.bus import Topic
from app.vehicle import TickOutput, UploadMission
from drivers.vocab.messages import ActuatorCommand, GuidanceReference

CFG = load_config(overrides={"links": {"gcs": {"heartbeat_rate_hz": 10.0}}})
ORIGIN = (CFG.sensors.gps.origin_lat_deg, CFG.sensors.gps.origin_lon_deg)
TIMEOUT_S = 0.05  # per item, shortened from the 0.25 s default so a lost packet costs little test time


def run(coro_fn: Callable[[], Awaitable[None]], timeout_s: float = 10.0) -> None:
    asyncio.run(asyncio.wait_for(coro_fn(), timeout_s))


def plan(lat0: float = ORIGIN[0] + 0.003) -> list[Any]:
    """Three waypoints about 330 m apart (NaN yaw, as QGC sends it), a speed change, a return to launch."""
    lon0 = ORIGIN[1]
    return [
        mission_item_int(0, lat0, lon0, 2.0),
        mission_item_int(1, lat0 + 0.003, lon0, 3.0, params=(0.0, 5.0, 0.0, math.nan)),
        mavlink.MAVLink_mission_item_int_message(1, 1, 2, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_CHANGE_SPEED,
                                                 0, 1, 1.0, 1.5, -1.0, 0.0, 0, 0, 0.0, 0),
        mission_item_int(3, lat0 + 0.003, lon0 + 0.003, 2.5),
        mavlink.MAVLink_mission_item_int_message(1, 1, 4, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                                 mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 1, 0.0, 0.0, 0.0, 0.0,
                                                 0, 0, 0.0, 0),
    ]


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def fields(m: Any) -> tuple[Any, ...]:
    """An item's content, NaN compared as equal to NaN."""
    vals = (m.seq, m.frame, m.command, m.autocontinue, m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z)
    return tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in vals)


async def upload(gcs: Gcs, items: Sequence[Any], *, mission_type: int = 0, extra: Callable[[int], None] | None = None,
                 answer: Callable[[int], bool] | None = None, timeout_s: float = 3.0) -> Any:
    """As a ground station: MISSION_COUNT, answer every request with its item, return the MISSION_ACK.
    ``answer(seq)`` False: leave that request unanswered; ``extra(seq)``: called after answering."""
    gcs.send(mavlink.MAVLink_mission_count_message(1, 1, len(items), mission_type))
    cursor = gcs.mark
    while True:
        msg, cursor = await gcs.next_of(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), cursor, timeout_s)
        if msg.get_type() == "MISSION_ACK":
            return msg
        if answer is not None and not answer(msg.seq):
            continue
        gcs.link.send(items[msg.seq])
        if extra is not None:
            extra(msg.seq)


async def download(gcs: Gcs, *, legacy: bool = False, mission_type: int = 0) -> list[Any]:
    gcs.send(mavlink.MAVLink_mission_request_list_message(1, 1, mission_type))
    count = await gcs.expect("MISSION_COUNT")
    assert count.mission_type == mission_type
    out = []
    for seq in range(count.count):
        cls = mavlink.MAVLink_mission_request_message if legacy else mavlink.MAVLink_mission_request_int_message
        gcs.send(cls(1, 1, seq, mission_type))
        out.append(await gcs.expect("MISSION_ITEM_INT", lambda m, seq=seq: m.seq == seq))
    return out


def test_upload_then_download_gives_the_items_back_unchanged() -> None:
    """GIVEN a five-item mission with NaN yaws WHEN uploaded THEN MISSION_ACK ACCEPTED, the vehicle holds five items
    (depth from -alt), and a download (MISSION_ITEM_INT, or legacy MISSION_REQUEST) gives every field back as
    sent, NaN yaw included, seq 0 the first plan item."""
    async def scenario() -> None:
        s = Stack(CFG, mission_item_timeout_s=TIMEOUT_S)
        gcs = s.gcs[0]
        items = plan()
        async with serving(s.service):
            ack = await upload(gcs, items)
            assert ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.mission_type == 0
            held = s.vehicle.mission_items
            assert len(held) == 5 and held[1].depth_m == 3.0 and held[1].acceptance_radius_m == 5.0
            for legacy in (False, True):
                got = await download(gcs, legacy=legacy)
                assert [fields(m) for m in got] == [fields(m) for m in items]
                assert math.isnan(got[0].param4)
            assert s.service.stats.mission.uploads == 1 and s.service.stats.mission.downloads == 2
            assert s.service.stats.mission.retries == 0
        s.close()

    run(scenario)


def test_a_latitude_of_91_deg_is_refused_and_the_mission_held_kept() -> None:
    async def scenario() -> None:
        s = Stack(CFG, mission_item_timeout_s=TIMEOUT_S)
        gcs = s.gcs[0]
        good = plan()
        async with serving(s.service):
            assert (await upload(gcs, good)).type == mavlink.MAV_MISSION_ACCEPTED
            bad = plan()
            bad[1] = mission_item_int(1, 91.0, ORIGIN[1], 3.0)
            ack = await upload(gcs, bad)
            assert ack.type == mavlink.MAV_MISSION_INVALID_PARAM5_X
            text = await gcs.expect_text(lambda t: "refused" in t, start=0)
            assert "item 1" in text and "latitude" in text and "91" in text
            assert len(s.vehicle.mission_items) == 5
            assert [fields(m) for m in await download(gcs)] == [fields(m) for m in good]
        s.close()

    run(scenario)


def test_the_vehicles_own_refusal_is_the_ack_and_a_text() -> None:
    """GIVEN items each fine alone but a mission the vehicle refuses (a waypoint 50 km away: beyond
    guidance.max_range_m) WHEN uploaded THEN the ACK carries the tick's code, a STATUSTEXT its rule."""
    async def scenario() -> None:
        s = Stack(CFG, mission_item_timeout_s=TIMEOUT_S)
        gcs = s.gcs[0]
        async with serving(s.service):
            far = [mission_item_int(0, ORIGIN[0] + 0.45, ORIGIN[1], 2.0)]
            ack = await upload(gcs, far)
            assert ack.type == mavlink.MAV_MISSION_INVALID_PARAM5_X
            text = await gcs.expect_text(lambda t: "refused" in t, start=0)
            assert "range" in text and "item 0" in text and not s.vehicle.mission_items
        s.close()

    run(scenario)


def test_lost_duplicated_and_out_of_order_packets() -> None:
    """GIVEN a lossy link: the vehicle's request for item 2 lost once, the ground station's item 1 lost once,
    item 0 duplicated, item 3 held back behind the next packet, and an item 4 nobody asked for sent early
    WHEN the mission is uploaded THEN the vehicle asks again after each timeout, ignores the duplicates and
    the seqs not asked for, and ends with the mission intact."""
    async def scenario() -> None:
        s = Stack(CFG, mission_item_timeout_s=TIMEOUT_S)
        gcs = s.gcs[0]
        items = plan()
        s.links[0].drop_if = once(is_type("MISSION_REQUEST_INT", seq=2))
        gcs.link.drop_if = once(is_type("MISSION_ITEM_INT", seq=1))
        gcs.link.duplicate_if = once(is_type("MISSION_ITEM_INT", seq=0))
        gcs.link.hold_if = once(is_type("MISSION_ITEM_INT", seq=3))

        def early(seq: int) -> None:
            if seq == 0:
                gcs.link.send(items[4])  # out of order: item 4 before it was asked for

        async with serving(s.service):
            ack = await upload(gcs, items, extra=early)
            assert ack.type == mavlink.MAV_MISSION_ACCEPTED
            assert [fields(m) for m in await download(gcs)] == [fields(m) for m in items]
        st = s.service.stats.mission
        # every loss was asked again, after the timeout or at once after an unexpected seq
        assert st.retries + st.reasks >= 3
        assert st.items_ignored >= 2  # the duplicate of 0, the early 4 (and the held 3 arriving late)
        s.close()

    run(scenario)


def test_an_upload_whose_items_never_come_is_cancelled_and_the_mission_kept() -> None:
    async def scenario() -> None:
        s = Stack(CFG, mission_item_timeout_s=TIMEOUT_S, mission_retries=5)
        gcs = s.gcs[0]
        good = plan()
        async with serving(s.service):
            assert (await upload(gcs, good)).type == mavlink.MAV_MISSION_ACCEPTED
            mark = len(gcs.received)
            ack = await upload(gcs, plan(ORIGIN[0] + 0.01), answer=lambda seq: seq != 2)
            assert ack.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
            asks = [m for m in gcs.received[mark:] if m.get_type() == "MISSION_REQUEST_INT" and m.seq == 2]
            assert len(asks) == 6  # the request and 5 retries
            await gcs.expect_text(lambda t: "cancelled" in t and "item 2" in t, start=mark)
            assert [fields(m) for m in await download(gcs)] == [fields(m) for m in good]
        s.close()

    run(scenario)


def test_count_zero_and_clear_all_clear_fence_and_rally_unsupported() -> None:
    async def scenario() -> None:
        s = Stack(CFG, mission_item_timeout_s=TIMEOUT_S)
        gcs = s.gcs[0]
        async with serving(s.service):
            assert (await upload(gcs, plan())).type == mavlink.MAV_MISSION_ACCEPTED
            for mtype in (mavlink.MAV_MISSION_TYPE_FENCE, mavlink.MAV_MISSION_TYPE_RALLY):
                ack = await upload(gcs, plan(), mission_type=mtype)
                assert ack.type == mavlink.MAV_MISSION_UNSUPPORTED and ack.mission_type == mtype
                assert await download(gcs, mission_type=mtype) == []
            assert len(s.vehicle.mission_items) == 5
            ack = await upload(gcs, [])  # MISSION_COUNT 0
            assert ack.type == mavlink.MAV_MISSION_ACCEPTED and s.vehicle.mission_items == ()
            assert await download(gcs) == []
            assert (await upload(gcs, plan())).type == mavlink.MAV_MISSION_ACCEPTED
            gcs.send(mavlink.MAVLink_mission_clear_all_message(1, 1, 0))
            ack = await gcs.expect("MISSION_ACK")
            assert ack.type == mavlink.MAV_MISSION_ACCEPTED and s.vehicle.mission_items == ()
        s.close()

    run(scenario)


def test_legacy_items_and_an_unsupported_frame() -> None:
    """GIVEN a ground station answering with legacy MISSION_ITEM (float degrees) WHEN it uploads THEN the vehicle
    asks with MISSION_REQUEST from then on and takes the mission; a local-frame item is refused
    UNSUPPORTED_FRAME."""
    async def scenario() -> None:
        s = Stack(CFG, mission_item_timeout_s=TIMEOUT_S)
        gcs = s.gcs[0]
        lat0, lon0 = ORIGIN[0] + 0.003, ORIGIN[1]
        legacy = [mavlink.MAVLink_mission_item_message(1, 1, i, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16, 0, 1,
                                                       0.0, 0.0, 0.0, math.nan, lat0 + 0.003 * i, lon0, -2.0, 0)
                  for i in range(3)]
        async with serving(s.service):
            mark = len(gcs.received)
            assert (await upload(gcs, legacy)).type == mavlink.MAV_MISSION_ACCEPTED
            assert [m.get_type() for m in gcs.received[mark:] if m.get_type().startswith("MISSION_REQUEST")] == [
                "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_REQUEST"]
            held = s.vehicle.mission_items
            assert len(held) == 3 and abs(held[2].lat_deg - (lat0 + 0.006)) < 1e-6  # float32 degrees: ~4 cm
            got = await download(gcs)
            assert [m.x for m in got] == [round(f32(lat0 + 0.003 * i) * 1e7) for i in range(3)]
            local = [mission_item_int(0, lat0, lon0, 2.0, frame=mavlink.MAV_FRAME_LOCAL_NED)]
            assert (await upload(gcs, local)).type == mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        s.close()

    run(scenario)


def test_a_mission_loaded_on_the_command_line_downloads() -> None:
    """GIVEN a mission the app loaded from a file (UploadMission, source "cli") WHEN a ground station downloads
    THEN it gets those items as MISSION_ITEM_INT (item_to_params), and MISSION_CURRENT says the new count."""
    async def scenario() -> None:
        s = Stack(CFG, mission_item_timeout_s=TIMEOUT_S)
        gcs = s.gcs[0]
        lat0, lon0 = ORIGIN[0] + 0.003, ORIGIN[1]
        items = (waypoint(0, lat0, lon0, 2.0), change_speed(1, 1.2), waypoint(2, lat0 + 0.004, lon0, 3.0),
                 return_to_launch(3))
        async with serving(s.service):
            await gcs.expect("HEARTBEAT")
            assert s.vehicle.apply(UploadMission(items, source="cli")).accepted
            current = await gcs.expect("MISSION_CURRENT", lambda m: m.total == 4, timeout_s=1.5)
            assert current.mission_state == mavlink.MISSION_STATE_NOT_STARTED
            got = await download(gcs)
            for it, m in zip(items, got, strict=True):
                frame, p = item_to_params(it)
                assert (m.command, m.frame) == (it.command, frame)
                assert [m.param1, m.param2, m.param3, m.param4] == [f32(v) for v in p[:4]] and m.z == f32(p[6])
                if frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT and it.command == 16:
                    assert (m.x, m.y) == (round(p[4] * 1e7), round(p[5] * 1e7))
        s.close()

    run(scenario)


def test_a_second_ground_station_cannot_upload_meanwhile() -> None:
    async def scenario() -> None:
        s = Stack(CFG, n_links=2, mission_item_timeout_s=0.5)
        a, b = s.gcs
        async with serving(s.service):
            a.send(mavlink.MAVLink_mission_count_message(1, 1, 3, 0))
            await a.expect("MISSION_REQUEST_INT")
            b.send(mavlink.MAVLink_mission_count_message(1, 1, 2, 0))
            ack = await b.expect("MISSION_ACK")
            assert ack.type == mavlink.MAV_MISSION_DENIED
        s.close()

    run(scenario)


def test_item_reports_transitions_and_mission_current() -> None:
    """GIVEN a step reporting item 0 reached, item 1 missed, item 2 done and RUNNING -> COMPLETE WHEN it is
    published THEN MISSION_ITEM_REACHED for all three (the missed one too, as ArduPilot sends it), a WARNING
    STATUSTEXT for the miss with its closest approach and miss distance, an INFO one for the reach, the
    transition as "RUNNING -> COMPLETE: ..."; items_reached keeps the reached one; arming sends MISSION_CURRENT
    at once."""
    async def scenario() -> None:
        s = Stack(CFG, mission_item_timeout_s=TIMEOUT_S)
        gcs = s.gcs[0]
        async with serving(s.service):
            assert (await upload(gcs, plan())).type == mavlink.MAV_MISSION_ACCEPTED
            mark = len(gcs.received)
            ref = GuidanceReference(t_s=5.0, heading_ref_rad=0.0, depth_ref_m=0.0, thruster_on=False)
            mo = MissionOutput(t_s=5.0, state=MissionState.COMPLETE, reference=ref, override=None, current_seq=-1,
                               transitions=(Transition(5.0, MissionState.RUNNING, MissionState.COMPLETE,
                                                       "last item 4 done"),),
                               reports=(ItemReport(4.0, 0, 16, "reached", 3.0, 10.0),
                                        ItemReport(4.5, 1, 16, "missed", 14.2, 5.0),
                                        ItemReport(5.0, 2, 178, "done")))
            cmd = ActuatorCommand(t_s=5.0, thruster_rpm=0.0, rudder_rad=0.0, stern_plane_rad=0.0, thruster_on=False)
            s.bus.publish(Topic.MISSION, TickOutput(t_s=5.0, command=cmd, nav={}, mission=mo, gps=None,
                                                    depth_m=math.nan))
            await gcs.expect_text(lambda t: t == "RUNNING -> COMPLETE: last item 4 done", start=mark)
            text = await gcs.expect_text(lambda t: "missed" in t, start=mark)
            assert "#1" in text and "14.2 m" in text and "missed by 9.2 m" in text
            await gcs.expect_text(lambda t: t == "Reached waypoint #0 dist 3.0 m", start=mark)
            warned = [m for m in gcs.matching("STATUSTEXT", start=mark) if m.text.startswith("Passed waypoint #1")]
            assert warned and warned[0].severity == mavlink.MAV_SEVERITY_WARNING
            await gcs.expect("MISSION_ITEM_REACHED", lambda m: m.seq == 2, start=mark)
            assert [m.seq for m in gcs.matching("MISSION_ITEM_REACHED", start=mark)] == [0, 1, 2]
            assert s.service.items_reached == [0]
            mark = len(gcs.received)
            gcs.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            ack = await gcs.expect("COMMAND_ACK")
            i = gcs.received.index(ack)
            current = [m for m in gcs.received[mark:i] if m.get_type() == "MISSION_CURRENT"]
            assert current and current[-1].total == 5  # before the ACK: at once on the change, not at 1 Hz
        s.close()

    run(scenario)


def corners_150m(lat0: float = ORIGIN[0] + 0.003) -> list[Any]:
    """Four waypoints on three legs of 150, 300 and 150 m with 90 deg corners: too short for the fillets."""
    d = 0.00135  # about 150 m of latitude
    lon0 = ORIGIN[1]
    return [mission_item_int(0, lat0, lon0, 2.0), mission_item_int(1, lat0 + d, lon0, 2.0),
            mission_item_int(2, lat0 + d, lon0 + 2 * d, 2.0), mission_item_int(3, lat0, lon0 + 2 * d, 2.0)]


def test_a_plan_too_short_for_its_fillets_is_refused_with_the_leg_that_works() -> None:
    """GIVEN fillet turns on and short_leg_policy "refuse" WHEN a plan whose 150 m legs cannot hold the
    fillets of their 90 deg corners is uploaded (its 300 m crossing not flown as a loop) THEN MISSION_ACK
    MAV_MISSION_INVALID and a STATUSTEXT naming the item and the shortest leg that works; nothing is held."""
    cfg = load_config(overrides={"links": {"gcs": {"heartbeat_rate_hz": 10.0}},
                                 "guidance": {"fillet_turns": True, "loop_turns": False,
                                              "short_leg_policy": "refuse"}})

    async def scenario() -> None:
        s = Stack(cfg, mission_item_timeout_s=TIMEOUT_S)
        gcs = s.gcs[0]
        async with serving(s.service):
            ack = await upload(gcs, corners_150m())
            assert ack.type == mavlink.MAV_MISSION_INVALID
            text = await gcs.expect_text(lambda t: "fillet leg" in t, start=0)
            assert "item 1" in text and "make it at least 183 m" in text
            assert not s.vehicle.mission_items
        s.close()

    run(scenario)


def test_a_plan_too_short_for_its_fillets_is_warned_about_and_taken() -> None:
    """GIVEN fillet turns on and short_leg_policy "warn" WHEN the same plan is uploaded THEN MISSION_ACK
    ACCEPTED and a WARNING STATUSTEXT per short leg with the shortest that works."""
    cfg = load_config(overrides={"links": {"gcs": {"heartbeat_rate_hz": 10.0}},
                                 "guidance": {"fillet_turns": True, "loop_turns": False,
                                              "short_leg_policy": "warn"}})

    async def scenario() -> None:
        s = Stack(cfg, mission_item_timeout_s=TIMEOUT_S)
        gcs = s.gcs[0]
        async with serving(s.service):
            ack = await upload(gcs, corners_150m())
            assert ack.type == mavlink.MAV_MISSION_ACCEPTED and len(s.vehicle.mission_items) == 4
            text = await gcs.expect_text(lambda t: t.startswith("mission: item 2: fillet leg"), start=0)
            assert "make it at least 366 m" in text
            warned = [m for m in gcs.matching("STATUSTEXT", start=0) if m.text.startswith("mission: item")]
            assert warned and all(m.severity == mavlink.MAV_SEVERITY_WARNING for m in warned)
        s.close()

    run(scenario)


def test_a_crossing_flown_as_a_loop_is_taken_and_one_even_the_loop_cannot_fly_refused() -> None:
    """GIVEN fillet turns and loops on and short_leg_policy "refuse" WHEN the same plan is uploaded (its 300 m
    crossing between two right turns flown as one loop, no fillet at its corners) THEN MISSION_ACK ACCEPTED and no
    fillet-leg STATUSTEXT; WHEN its last point is moved so that the second corner turns the other way (an S-bend:
    no loop) THEN MAV_MISSION_INVALID naming the first leg, too short for the first corner's fillet."""
    cfg = load_config(overrides={"links": {"gcs": {"heartbeat_rate_hz": 10.0}},
                                 "guidance": {"fillet_turns": True, "loop_turns": True, "short_leg_policy": "refuse"}})

    async def scenario() -> None:
        s = Stack(cfg, mission_item_timeout_s=TIMEOUT_S)
        gcs = s.gcs[0]
        async with serving(s.service):
            ack = await upload(gcs, corners_150m())
            assert ack.type == mavlink.MAV_MISSION_ACCEPTED and len(s.vehicle.mission_items) == 4
            assert not [t for t in gcs.texts(0) if "fillet leg" in t]
            items = corners_150m()
            d = 0.00135
            items[3] = mission_item_int(3, ORIGIN[0] + 0.003 + 2 * d, ORIGIN[1] + 2 * d, 2.0)  # north again
            start = len(gcs.received)
            ack = await upload(gcs, items)
            assert ack.type == mavlink.MAV_MISSION_INVALID
            text = await gcs.expect_text(lambda t: "fillet leg" in t, start=start)
            assert "item 1" in text
        s.close()

    run(scenario)


def test_once_the_launch_point_is_known_the_leg_from_it_is_checked() -> None:
    """GIVEN a vehicle whose launch point is known (a mission flown before) WHEN a plan whose first waypoint
    is 50 m from it is uploaded THEN the minimum-leg warning names the leg from the launch point."""
    async def scenario() -> None:
        s = Stack(CFG, mission_item_timeout_s=TIMEOUT_S)
        gcs = s.gcs[0]
        first = plan()
        async with serving(s.service):
            n0, e0 = s.vehicle.tick.origin.to_ned(first[0].x * 1e-7, first[0].y * 1e-7)
            s.vehicle.tick.home = (n0 - 50.0, e0)
            assert (await upload(gcs, first)).type == mavlink.MAV_MISSION_ACCEPTED
            text = await gcs.expect_text(lambda t: "minimum leg" in t, start=0)
            assert "from the launch point" in text and "item 0" in text
        s.close()

    run(scenario)
