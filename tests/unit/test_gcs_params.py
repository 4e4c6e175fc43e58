"""Parameters over MAVLink: the full list, reads by id and by index, PARAM_SET accepted (echo, the vehicle's
config, the parameter file) and refused (the old value echoed, a STATUSTEXT with the range), retries."""

from __future__ import annotations

import asyncio
import math
import struct
from collections.abc import Awaitable, Callable
from pathlib import Path

from mavlink_loopback import Stack, serving
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from app.config import load_config
from app.params import ParamTable, config_with_params, read_param_file
from app.vehicle import EventResult, Outcome, SetParams, VehicleEvent

CFG = load_config(overrides={"links": {"gcs": {"heartbeat_rate_hz": 10.0}}})
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32


def run(coro_fn: Callable[[], Awaitable[None]], timeout_s: float = 10.0) -> None:
    asyncio.run(asyncio.wait_for(coro_fn(), timeout_s))


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def param_set(pid: str, value: float) -> mavlink.MAVLink_param_set_message:
    return mavlink.MAVLink_param_set_message(1, 1, pid.encode(), value, REAL32)


def test_the_full_list_and_reads_by_id_and_by_index() -> None:
    """GIVEN PARAM_REQUEST_LIST WHEN the stream ends THEN every parameter came once as REAL32 with its index and
    the count, with the table's values; PARAM_REQUEST_READ answers by index and by id (index -1), not at all
    for an unknown id."""
    async def scenario() -> None:
        s = Stack(CFG)
        gcs = s.gcs[0]
        table = ParamTable.from_config(CFG)
        n = len(table)
        async with serving(s.service):
            gcs.send(mavlink.MAVLink_param_request_list_message(1, 1))
            await gcs.expect("PARAM_VALUE", lambda m: m.param_index == n - 1)
            got = gcs.matching("PARAM_VALUE")
            assert [m.param_index for m in got] == list(range(n))
            assert {m.param_count for m in got} == {n} and {m.param_type for m in got} == {REAL32}
            for m in got:
                assert m.param_id == table.ids[m.param_index]
                assert m.param_value == _f32(table.value(m.param_id))
            gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", table.index_of("WP_RADIUS_M")))
            m = await gcs.expect("PARAM_VALUE")
            assert m.param_id == "WP_RADIUS_M" and m.param_value == CFG.guidance.acceptance_radius_m
            gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"CID_RUDDER_DEG", -1))
            m = await gcs.expect("PARAM_VALUE")
            assert m.param_index == table.index_of("CID_RUDDER_DEG")
            assert m.param_value == _f32(math.degrees(CFG.mission.current_id_rudder_rad))
            gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"NOT_A_PARAM", -1))
            await asyncio.sleep(0.1)
            assert not gcs.matching("PARAM_VALUE") and s.service.stats.params.reads_unknown == 1
        s.close()

    run(scenario)


def test_param_set_accepted_echoed_applied_and_persisted(tmp_path: Path) -> None:
    """GIVEN PARAM_SET HDG_KP 0.9 (as float32) and CID_RUDDER_DEG 20 WHEN accepted THEN the echo carries the new
    value, the vehicle's config has it (the rudder in radians), and the parameter file holds every value, so a
    restart keeps it; each retry of the same set is answered again."""
    async def scenario() -> None:
        pfile = tmp_path / "params.toml"
        s = Stack(CFG, param_file=pfile)
        gcs = s.gcs[0]
        async with serving(s.service):
            gcs.send(param_set("HDG_KP", 0.9))
            echo = await gcs.expect("PARAM_VALUE", lambda m: m.param_id == "HDG_KP")
            assert echo.param_value == _f32(0.9) and echo.param_type == REAL32
            assert s.vehicle.tick.cfg.control.heading.kp == 0.9  # 0.9, not float32's 0.899999976
            for _ in range(3):  # MAVProxy's retries
                gcs.send(param_set("HDG_KP", 0.9))
                await gcs.expect("PARAM_VALUE", lambda m: m.param_id == "HDG_KP" and m.param_value == _f32(0.9))
            gcs.send(param_set("CID_RUDDER_DEG", 20.0))
            echo = await gcs.expect("PARAM_VALUE", lambda m: m.param_id == "CID_RUDDER_DEG")
            assert echo.param_value == 20.0
            assert math.isclose(s.vehicle.tick.cfg.mission.current_id_rudder_rad, math.radians(20.0))
            saved = read_param_file(pfile)
            assert saved["HDG_KP"] == 0.9 and saved["CID_RUDDER_DEG"] == 20.0 and len(saved) == len(s.params)
            assert s.service.stats.params.set == 5 and s.service.stats.params.refused == 0
        s.close()
        # a restart: the config loaded, the parameter file over it
        again = Stack(config_with_params(CFG, read_param_file(pfile)), param_file=pfile)
        async with serving(again.service):
            again.gcs[0].send(mavlink.MAVLink_param_request_read_message(1, 1, b"HDG_KP", -1))
            assert (await again.gcs[0].expect("PARAM_VALUE")).param_value == _f32(0.9)
            assert again.vehicle.tick.cfg.control.heading.kp == 0.9
        again.close()

    run(scenario)


def test_param_set_refused_keeps_and_echoes_the_old_value(tmp_path: Path) -> None:
    """GIVEN PARAM_SET HDG_RATE_DPS 5 (max 4), FS_GCS_ACTION 1.5 and an unknown id WHEN refused THEN the first two
    echo the old value and a STATUSTEXT names the id, the value and the allowed range; the unknown id gets only
    the STATUSTEXT; nothing changed on the vehicle or in the file."""
    async def scenario() -> None:
        pfile = tmp_path / "params.toml"
        s = Stack(CFG, param_file=pfile)
        gcs = s.gcs[0]
        async with serving(s.service):
            gcs.send(param_set("HDG_RATE_DPS", 5.0))
            echo = await gcs.expect("PARAM_VALUE", lambda m: m.param_id == "HDG_RATE_DPS")
            assert echo.param_value == _f32(0.8)
            text = await gcs.expect_text(lambda t: "HDG_RATE_DPS" in t)
            assert "= 5 refused" in text and "(0, 4] deg/s" in text
            assert gcs.matching("STATUSTEXT")[0].severity == mavlink.MAV_SEVERITY_WARNING
            gcs.send(param_set("FS_GCS_ACTION", 1.5))
            echo = await gcs.expect("PARAM_VALUE", lambda m: m.param_id == "FS_GCS_ACTION")
            assert echo.param_value == 0.0
            text = await gcs.expect_text(lambda t: "FS_GCS_ACTION" in t)
            assert "1.5" in text and "[0, 2]" in text
            gcs.send(param_set("NO_SUCH_PARAM", 1.0))
            await gcs.expect_text(lambda t: "NO_SUCH_PARAM" in t and "unknown" in t)
            await asyncio.sleep(0.05)
            assert not gcs.matching("PARAM_VALUE")
            assert s.vehicle.tick.cfg.guidance.heading_rate_limit_degps == 0.8
            assert s.params.value("FS_GCS_ACTION") == 0.0 and not pfile.exists()
            assert s.service.stats.params.refused == 3
        s.close()

    run(scenario)


def test_the_vehicles_refusal_is_echoed_too() -> None:
    """GIVEN a vehicle that refuses a SetParams whose value is in range (the tick may: a rule across keys, a tick
    without a pilot; a vehicle refusing every SetParams stands in) WHEN set THEN the old value is echoed and a
    STATUSTEXT gives the vehicle's reason and the range."""
    async def scenario() -> None:
        s = Stack(CFG)
        gcs = s.gcs[0]
        real_apply = s.vehicle.apply

        def refusing(ev: VehicleEvent) -> EventResult:
            if isinstance(ev, SetParams):
                return EventResult(Outcome.DENIED, "parameters refused: not now")
            return real_apply(ev)

        s.vehicle.apply = refusing  # type: ignore[method-assign]
        async with serving(s.service):
            gcs.send(param_set("LOS_LOOK_M", 55.0))
            echo = await gcs.expect("PARAM_VALUE", lambda m: m.param_id == "LOS_LOOK_M")
            assert echo.param_value == CFG.guidance.lookahead_m
            text = await gcs.expect_text(lambda t: "LOS_LOOK_M" in t)
            assert "not now" in text and "(0.5, 500] m" in text
        s.close()

    run(scenario)


def test_a_parameter_stream_per_link_and_the_echo_on_every_link() -> None:
    """GIVEN two ground stations on two links WHEN one lists and sets THEN only it gets the list, both get the
    accepted value's echo (each sees the change)."""
    async def scenario() -> None:
        s = Stack(CFG, n_links=2)
        a, b = s.gcs
        n = len(s.params)
        async with serving(s.service):
            a.send(mavlink.MAVLink_param_request_list_message(1, 1))
            await a.expect("PARAM_VALUE", lambda m: m.param_index == n - 1)
            b.mark = len(b.received)
            a.send(param_set("WP_RADIUS_M", 12.5))
            await a.expect("PARAM_VALUE", lambda m: m.param_id == "WP_RADIUS_M" and m.param_value == 12.5)
            await b.expect("PARAM_VALUE", lambda m: m.param_id == "WP_RADIUS_M" and m.param_value == 12.5)
            assert len(b.matching("PARAM_VALUE", start=0)) == 1
        s.close()

    run(scenario)
