"""Ground-station link loss: FS_GCS_TIMEOUT_S without a HEARTBEAT from any allowed system applies the
failsafe FS_GCS_ACTION says, once, and says so; the link's return is reported; the vehicle's heartbeats never
stop meanwhile. The silences are skipped on the service's clock, not slept through."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable

from mavlink_loopback import Gcs, SkippingClock, Stack, serving
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from app.config import load_config
from app.mission import MissionState
from app.services.gcs import MAX_SLEEP_S
from app.vehicle import Failsafe, FailsafeAction

CFG = load_config(overrides={"links": {"gcs": {"heartbeat_rate_hz": 10.0}}})
TURN_S = 1.5 * MAX_SLEEP_S  # the service looks at the clock at least every MAX_SLEEP_S


def run(coro_fn: Callable[[], Awaitable[None]], timeout_s: float = 15.0) -> None:
    asyncio.run(asyncio.wait_for(coro_fn(), timeout_s))


def failsafes(s: Stack) -> list[Failsafe]:
    return [ev for ev, _ in s.vehicle.events if isinstance(ev, Failsafe)]


async def set_param(gcs: Gcs, pid: str, value: float) -> None:
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, pid.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32))
    await gcs.expect("PARAM_VALUE", lambda m: m.param_id == pid and m.param_value == value)


def test_link_loss_aborts_as_fs_gcs_action_says_and_the_return_is_reported() -> None:
    """GIVEN FS_GCS_TIMEOUT_S 1 and FS_GCS_ACTION 1 (abort), set over the link, and an armed vehicle
    WHEN the ground station's heartbeats stop for 1.5 s THEN the vehicle aborts, once, a STATUSTEXT says why and
    what it did, and its heartbeats go on; WHEN heartbeats come back THEN "link regained after N s"."""
    async def scenario() -> None:
        clock = SkippingClock()
        s = Stack(CFG, clock=clock)
        gcs = s.gcs[0]
        async with serving(s.service):
            await set_param(gcs, "FS_GCS_TIMEOUT_S", 1.0)
            await set_param(gcs, "FS_GCS_ACTION", 1.0)
            assert await gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
            gcs.heartbeat()
            await asyncio.sleep(TURN_S)
            assert not failsafes(s)
            silent_from = len(gcs.received)
            clock.advance(0.3)
            await asyncio.sleep(TURN_S)
            assert not failsafes(s)  # 0.6 s of silence: not yet
            clock.advance(0.7)
            await asyncio.sleep(TURN_S)
            fs = failsafes(s)
            assert len(fs) == 1 and fs[0].kind == "gcs" and fs[0].action == FailsafeAction.ABORT
            assert s.vehicle.tick.state == MissionState.ABORT
            text = await gcs.expect_text(lambda t: "ground station link lost" in t, start=silent_from)
            assert "FS_GCS_TIMEOUT_S = 1 s" in text and "ABORT" in text
            clock.advance(5.0)
            await asyncio.sleep(TURN_S)
            assert len(failsafes(s)) == 1  # once per loss
            beats = gcs.matching("HEARTBEAT", start=silent_from)
            assert len(beats) >= 3 and beats[-1].custom_mode == MissionState.ABORT  # they never stopped
            back = len(gcs.received)
            gcs.heartbeat()
            text = await gcs.expect_text(lambda t: "regained" in t, start=back)
            gap_s = float(text.split("after ")[1].split(" s")[0])
            assert 6.5 <= gap_s <= 8.0
            assert s.service.stats.gcs_link_losses == 1 and s.service.stats.gcs_link_regains == 1
        s.close()

    run(scenario)


def test_no_failsafe_before_a_ground_station_was_heard_and_carry_on_by_default() -> None:
    """GIVEN a vehicle nobody has talked to WHEN FS_GCS_TIMEOUT_S passes THEN no failsafe; GIVEN the default
    FS_GCS_ACTION 0 WHEN a heard ground station goes silent THEN the failsafe is "carry on": the mission state
    is kept and the STATUSTEXT says the mission goes on."""
    async def scenario() -> None:
        clock = SkippingClock()
        cfg = load_config(overrides={"links": {"gcs": {"heartbeat_rate_hz": 10.0, "failsafe_timeout_s": 1.0}}})
        s = Stack(cfg, clock=clock)
        gcs = s.gcs[0]
        async with serving(s.service):
            clock.advance(3.0)
            await asyncio.sleep(TURN_S)
            assert not failsafes(s)
            assert await gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
            gcs.heartbeat()
            await asyncio.sleep(TURN_S)
            mark = len(gcs.received)
            clock.advance(1.5)
            await asyncio.sleep(TURN_S)
            fs = failsafes(s)
            assert len(fs) == 1 and fs[0].action == FailsafeAction.CONTINUE
            assert s.vehicle.tick.state == MissionState.ARMED
            await gcs.expect_text(lambda t: "link lost" in t and "goes on" in t, start=mark)
        s.close()

    run(scenario)
