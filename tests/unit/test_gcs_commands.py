"""Commands over MAVLink: every one answered with the right MAV_RESULT (arm twice, MISSION_START 0 0 and with
NaN, the DO_SET_MODE forms of MAVProxy and MAVSDK, abort, the circle manoeuvre, an unknown command, COMMAND_INT),
refusals said in a STATUSTEXT."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable

from mavlink_loopback import Stack, serving
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from app.config import load_config
from app.mission import MissionState
from app.mission_files import waypoint
from app.vehicle import UploadMission

CFG = load_config(overrides={"links": {"gcs": {"heartbeat_rate_hz": 10.0}}})
ORIGIN = (CFG.sensors.gps.origin_lat_deg, CFG.sensors.gps.origin_lon_deg)
NAN = math.nan
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
START = mavlink.MAV_CMD_MISSION_START
MODE = mavlink.MAV_CMD_DO_SET_MODE
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED


def run(coro_fn: Callable[[], Awaitable[None]], timeout_s: float = 10.0) -> None:
    asyncio.run(asyncio.wait_for(coro_fn(), timeout_s))


def ready(s: Stack) -> None:
    """Navigation initialised (one sample with a fix) and a two-waypoint mission loaded."""
    s.vehicle.step(1, fix=True)
    items = (waypoint(0, ORIGIN[0] + 0.003, ORIGIN[1], 2.0), waypoint(1, ORIGIN[0] + 0.006, ORIGIN[1], 2.0))
    assert s.vehicle.apply(UploadMission(items, source="test")).accepted


def test_arm_and_disarm_are_idempotent_and_nan_is_no_value() -> None:
    """GIVEN MAVSDK's arm (p1 1, the rest NaN) sent twice, as after a lost ACK WHEN answered THEN ACCEPTED both
    times; disarm twice likewise; p1 NaN is DENIED, never read as a value."""
    async def scenario() -> None:
        s = Stack(CFG)
        gcs = s.gcs[0]
        async with serving(s.service):
            assert await gcs.command(ARM, 1, NAN, NAN, NAN, NAN, NAN, NAN) == ACCEPTED
            assert await gcs.command(ARM, 1, NAN, NAN, NAN, NAN, NAN, NAN) == ACCEPTED
            assert s.vehicle.tick.state == MissionState.ARMED
            assert await gcs.command(ARM, 0) == ACCEPTED and await gcs.command(ARM, 0) == ACCEPTED
            assert s.vehicle.tick.state == MissionState.IDLE
            assert await gcs.command(ARM, NAN) == DENIED
            await gcs.expect_text(lambda t: "arm/disarm refused" in t)
            assert s.service.stats.commands["ACCEPTED"] == 4 and s.service.stats.commands["DENIED"] == 1
        s.close()

    run(scenario)


def test_mission_start_whole_mission_forms() -> None:
    """GIVEN MISSION_START 0 0 before navigation is initialised THEN TEMPORARILY_REJECTED with the reason; once
    initialised, armed and with a mission: 0 0 ACCEPTED (the circle manoeuvre first: CID_ENABLE), again
    ACCEPTED; NaN NaN (MAVSDK) too; a partial mission (1, 1) DENIED."""
    async def scenario() -> None:
        s = Stack(CFG)
        gcs = s.gcs[0]
        async with serving(s.service):
            assert await gcs.command(ARM, 1) == ACCEPTED
            assert await gcs.command(START, 0, 0) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            await gcs.expect_text(lambda t: "navigation not initialised" in t)
            ready(s)
            assert await gcs.command(START, 1, 1) == DENIED
            await gcs.expect_text(lambda t: "whole mission" in t)
            assert await gcs.command(START, 0, 0) == ACCEPTED
            assert s.vehicle.tick.state == MissionState.CURRENT_ID
            assert await gcs.command(START, 0, 0) == ACCEPTED  # a resend: already flying
            assert await gcs.command(START, NAN, NAN, NAN, NAN, NAN, NAN, NAN) == ACCEPTED
            assert s.vehicle.tick.state == MissionState.CURRENT_ID
        s.close()

    run(scenario)


def test_set_mode_forms_of_mavproxy_and_mavsdk_start_the_mission() -> None:
    """GIVEN MAVProxy's ``mode AUTO`` (DO_SET_MODE 1, 3) and MAVSDK's start_mission (129, 4, 4) WHEN sent to an
    armed, ready vehicle THEN each starts the mission; another mode (MANUAL) is DENIED with a STATUSTEXT; abort
    is DO_FLIGHTTERMINATION 1."""
    async def scenario() -> None:
        s = Stack(CFG)
        gcs = s.gcs[0]
        ready(s)
        async with serving(s.service):
            assert await gcs.command(ARM, 1) == ACCEPTED
            assert await gcs.command(MODE, 1, mavlink.SUB_MODE_MANUAL, 0) == DENIED
            await gcs.expect_text(lambda t: "mode change refused" in t)
            assert s.vehicle.tick.state == MissionState.ARMED
            assert await gcs.command(MODE, 1, 3, 0) == ACCEPTED  # MAVProxy: mode AUTO
            assert s.vehicle.tick.state == MissionState.CURRENT_ID
            assert await gcs.command(mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 0) == DENIED
            assert await gcs.command(mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 1, NAN) == ACCEPTED
            assert s.vehicle.tick.state == MissionState.ABORT
            assert await gcs.command(ARM, 1) == ACCEPTED
            assert await gcs.command(MODE, 129, 4, 4, NAN, NAN, NAN, NAN) == ACCEPTED  # MAVSDK: start_mission
            assert s.vehicle.tick.state == MissionState.CURRENT_ID
        s.close()

    run(scenario)


def test_circle_manoeuvre_on_demand_unknown_commands_and_command_int() -> None:
    """GIVEN MAV_CMD_USER_1 (the circle manoeuvre) WHEN armed and ready THEN ACCEPTED and CURRENT_ID; p1 2 DENIED;
    an unknown command UNSUPPORTED (never silence); COMMAND_INT answered like COMMAND_LONG."""
    async def scenario() -> None:
        s = Stack(CFG)
        gcs = s.gcs[0]
        ready(s)
        async with serving(s.service):
            assert await gcs.command(mavlink.MAV_CMD_USER_1, 1) == mavlink.MAV_RESULT_DENIED  # not armed
            assert await gcs.command(ARM, 1) == ACCEPTED
            assert await gcs.command(mavlink.MAV_CMD_USER_1, 2) == DENIED
            assert await gcs.command(mavlink.MAV_CMD_USER_1, 0, NAN) == ACCEPTED
            assert s.vehicle.tick.state == MissionState.CURRENT_ID
            takeoff = await gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)
            assert takeoff == mavlink.MAV_RESULT_UNSUPPORTED
            assert s.service.stats.unsupported_commands[mavlink.MAV_CMD_NAV_TAKEOFF] == 1
            gcs.send(mavlink.MAVLink_command_int_message(1, 1, 0, mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 0, 0,
                                                         1.0, 0, 0, 0, 0, 0, 0.0))
            ack = await gcs.expect("COMMAND_ACK")
            assert ack.command == mavlink.MAV_CMD_DO_FLIGHTTERMINATION and ack.result == ACCEPTED
            assert (ack.target_system, ack.target_component) == (255, 190)
            assert s.vehicle.tick.state == MissionState.ABORT
            gcs.command_long(ARM, 1, target=(9, 1))  # for another vehicle: not ours to answer
            await asyncio.sleep(0.05)
            assert not gcs.matching("COMMAND_ACK") and s.service.stats.not_for_us == 1
        s.close()

    run(scenario)
