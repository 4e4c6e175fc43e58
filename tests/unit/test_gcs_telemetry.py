"""Telemetry over MAVLink: what each message carries from the vehicle's status, nothing before the estimate
exists, REQUEST_MESSAGE for any of them, HOME_POSITION both ways, and SET_MESSAGE_INTERVAL changing a stream's
measured rate per link."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable

from mavlink_loopback import Gcs, Stack, serving
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from app.config import load_config
from app.mission import MissionState
from app.services import gcs_telemetry as tm
from app.services.status import DeviceHealth, VehicleStatus
from drivers.vocab.geo import Origin
from drivers.vocab.messages import ActuatorCommand, GpsFix, ImuSample, NavEstimate

CFG = load_config(overrides={"links": {"gcs": {"heartbeat_rate_hz": 10.0}}})
REQUEST = mavlink.MAV_CMD_REQUEST_MESSAGE
INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
NAN = math.nan


def run(coro_fn: Callable[[], Awaitable[None]], timeout_s: float = 10.0) -> None:
    asyncio.run(asyncio.wait_for(coro_fn(), timeout_s))


async def requested(gcs: Gcs, msg_id: int, name: str) -> mavlink.MAVLink_message:
    assert await gcs.command(REQUEST, msg_id, 0, 0, 0, 0, 0, 0) == ACCEPTED, name
    return await gcs.expect(name)


def test_nothing_positional_before_the_estimate() -> None:
    """GIVEN no navigation estimate yet WHEN the streams run THEN no GLOBAL_POSITION_INT (QGC would take 0,0),
    REQUEST_MESSAGE for it is TEMPORARILY_REJECTED, and HEARTBEAT, SYS_STATUS and GPS_RAW_INT (NO_FIX) go."""
    async def scenario() -> None:
        s = Stack(CFG)
        gcs = s.gcs[0]
        async with serving(s.service):
            await gcs.expect("SYS_STATUS", start=0)
            gps = await gcs.expect("GPS_RAW_INT", start=0)
            assert gps.fix_type == mavlink.GPS_FIX_TYPE_NO_FIX
            result = await gcs.command(REQUEST, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
            assert result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            await asyncio.sleep(0.3)
            for name in ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "WIND_COV", "NAMED_VALUE_FLOAT", "ATTITUDE"):
                assert not gcs.matching(name, start=0), name
        s.close()

    run(scenario)


def test_every_message_carries_the_status() -> None:
    """GIVEN an initialised estimate (a fix 100 m north-east of the origin) WHEN each message is requested THEN
    position, depth convention, heading, attitude, the current as WIND_COV and NAMED_VALUE_FLOAT, SYS_STATUS
    bits, the fix, home and origin are the status's; time_boot_ms is the navigation time."""
    async def scenario() -> None:
        s = Stack(CFG)
        gcs = s.gcs[0]
        s.vehicle.step(50, fix=True)
        st = s.vehicle.status()
        est = st.estimate
        assert est is not None
        async with serving(s.service):
            gp = await requested(gcs, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, "GLOBAL_POSITION_INT")
            assert abs(gp.lat / 1e7 - est.lat_deg) < 2e-7 and abs(gp.lon / 1e7 - est.lon_deg) < 2e-7
            assert gp.relative_alt == round(-est.down_m * 1e3) and gp.time_boot_ms == round(st.t_s * 1e3)
            assert gp.hdg == round(math.degrees(est.heading_rad) % 360 * 100)
            vn, ve = tm.ground_velocity_ne(est)
            assert (gp.vx, gp.vy) == (round(vn * 100), round(ve * 100))
            lp = await requested(gcs, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "LOCAL_POSITION_NED")
            assert math.isclose(lp.x, est.north_m, abs_tol=1e-3) and math.isclose(lp.y, est.east_m, abs_tol=1e-3)
            att = await requested(gcs, mavlink.MAVLINK_MSG_ID_ATTITUDE, "ATTITUDE")
            assert math.isclose(att.yaw, 0.3, abs_tol=1e-6) and math.isclose(att.pitch, -0.02, abs_tol=1e-6)
            wind = await requested(gcs, mavlink.MAVLINK_MSG_ID_WIND_COV, "WIND_COV")
            v, beta = est.current_speed_mps, est.current_dir_rad
            assert math.isclose(wind.wind_x, v * math.cos(beta), abs_tol=1e-6)  # north: where the water goes
            assert math.isclose(wind.wind_y, v * math.sin(beta), abs_tol=1e-6)
            assert math.isclose(wind.var_horiz, st.current_speed_var_m2ps2, rel_tol=1e-6)
            assert await gcs.command(REQUEST, mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT) == ACCEPTED
            await gcs.expect("NAMED_VALUE_FLOAT", lambda m: m.name == "pos_std")
            named = {m.name: m.value for m in gcs.matching("NAMED_VALUE_FLOAT")}
            assert math.isclose(named["cur_spd"], v, rel_tol=1e-6)
            assert math.isclose(named["cur_dir"], math.degrees(beta) % 360, rel_tol=1e-6)
            assert math.isclose(named["pos_std"], math.hypot(est.std_north_m, est.std_east_m), rel_tol=1e-6)
            sys = await requested(gcs, mavlink.MAVLINK_MSG_ID_SYS_STATUS, "SYS_STATUS")
            for bits in (tm.AHRS_BITS, tm.GPS_BITS, tm.AUTOPILOT_BITS):
                assert sys.onboard_control_sensors_health & bits == bits
            assert sys.onboard_control_sensors_present & tm.DEPTH_BITS
            assert not sys.onboard_control_sensors_health & tm.DEPTH_BITS  # the test vehicle has no depth reading
            assert sys.voltage_battery == 24500
            gps = await requested(gcs, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, "GPS_RAW_INT")
            assert gps.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX and gps.satellites_visible == 9 and gps.eph == 90
            hud = await requested(gcs, mavlink.MAVLINK_MSG_ID_VFR_HUD, "VFR_HUD")
            assert hud.heading == round(math.degrees(est.heading_rad)) % 360
            origin = await requested(gcs, mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, "GPS_GLOBAL_ORIGIN")
            assert origin.latitude == round(CFG.sensors.gps.origin_lat_deg * 1e7)
            for cmd, p1 in ((REQUEST, mavlink.MAVLINK_MSG_ID_HOME_POSITION), (mavlink.MAV_CMD_GET_HOME_POSITION, NAN)):
                assert await gcs.command(cmd, p1) == ACCEPTED
                home = await gcs.expect("HOME_POSITION")
                assert (home.latitude, home.longitude) == (round(st.home_lat_deg * 1e7), round(st.home_lon_deg * 1e7))
            assert await gcs.command(REQUEST, 395) == mavlink.MAV_RESULT_DENIED  # COMPONENT_INFORMATION: not sent
        s.close()

    run(scenario)


def count_over(gcs: Gcs, name: str, start: int) -> int:
    return len(gcs.matching(name, start=start))


def test_set_message_interval_changes_the_measured_rate_per_link() -> None:
    """GIVEN ATTITUDE at its default 10 Hz on two links WHEN one link asks 50 Hz, then off, then the default THEN
    that link's measured rate follows and the other link's stays; unknown ids and HEARTBEAT are DENIED;
    GET_MESSAGE_INTERVAL reports the rate."""
    async def scenario() -> None:
        s = Stack(CFG, n_links=2)
        a, b = s.gcs
        s.vehicle.step(1)
        att = mavlink.MAVLINK_MSG_ID_ATTITUDE
        async with serving(s.service):
            await asyncio.sleep(0.05)

            async def rate(g: Gcs, seconds: float = 0.5) -> float:
                mark = len(g.received)
                await asyncio.sleep(seconds)
                return count_over(g, "ATTITUDE", mark) / seconds

            assert 6 <= await rate(a) <= 14
            assert await a.command(INTERVAL, att, 20000) == ACCEPTED
            fast, other = await asyncio.gather(rate(a), rate(b))
            assert 40 <= fast <= 60 and 6 <= other <= 14
            assert await a.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, att) == ACCEPTED
            assert (await a.expect("MESSAGE_INTERVAL")).interval_us == 20000
            assert await a.command(INTERVAL, att, -1) == ACCEPTED
            assert await rate(a, 0.3) == 0
            assert await a.command(INTERVAL, att, 0) == ACCEPTED
            assert 6 <= await rate(a) <= 14
            assert await a.command(INTERVAL, 9999, 100000) == mavlink.MAV_RESULT_DENIED
            assert await a.command(INTERVAL, mavlink.MAVLINK_MSG_ID_HEARTBEAT, 100000) == mavlink.MAV_RESULT_DENIED
            # MAVSDK's first request: EXTENDED_SYS_STATE at 1 Hz
            assert await a.command(INTERVAL, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 1e6) == ACCEPTED
            await a.expect("EXTENDED_SYS_STATE")
        s.close()

    run(scenario)


def test_a_status_full_of_nans_never_breaks_a_builder() -> None:
    """GIVEN a status whose every float is NaN (sensors that never spoke, a diverged filter) WHEN every message is
    built THEN none raises and each either packs into MAVLink bytes or is left out."""
    nan = math.nan
    est = NavEstimate(t_s=nan, strategy="mains", north_m=nan, east_m=nan, heading_rad=nan, u_mps=nan, v_mps=nan,
                      r_radps=nan, current_speed_mps=nan, current_dir_rad=nan, std_north_m=nan, std_east_m=nan,
                      down_m=nan)
    imu = ImuSample(t_s=nan, quat_wxyz=(nan,) * 4, roll_rad=nan, pitch_rad=nan, heading_rad=nan,
                    gyro_frd_radps=(nan,) * 3, accel_frd_mps2=(nan,) * 3)
    fix = GpsFix(t_s=nan, lat_deg=nan, lon_deg=nan, alt_m=nan, fix_quality=0, num_sats=-1)
    cmd = ActuatorCommand(t_s=nan, thruster_rpm=nan, rudder_rad=nan, stern_plane_rad=nan)
    h = DeviceHealth()
    st = VehicleStatus(t_s=nan, state=MissionState.RUNNING, armed=True, current_seq=-1, mission_count=0,
                       estimate=est, imu=imu, gps=fix, depth_m=nan, command=cmd, battery_v=nan, ahrs=h,
                       gps_health=h, depth=h, autopilot=h, origin=Origin(23.15, -82.36), home_lat_deg=nan,
                       home_lon_deg=nan)
    ctx = tm.TelemetryContext(sysid=1, vehicle_name="HRC-AUV", rpm_max=900.0)
    mav = mavlink.MAVLink(None, 1, 1)
    built = [*tm.heartbeat(st, ctx), tm.autopilot_version(ctx)]
    for stream in tm.STREAMS:
        built += stream.build(st, ctx)
    for m in built:
        assert m.pack(mav)
    assert "GLOBAL_POSITION_INT" not in {m.get_type() for m in built}


def test_a_fault_in_handling_a_message_is_counted_and_the_service_goes_on() -> None:
    """GIVEN a vehicle that raises on an event (a bug behind the door) WHEN a ground station arms THEN the fault is
    counted and logged, run() keeps going, and the next request is answered."""
    async def scenario() -> None:
        s = Stack(CFG)
        gcs = s.gcs[0]

        def broken(ev: object) -> None:
            raise RuntimeError("vehicle fault")

        s.vehicle.apply = broken  # type: ignore[assignment,method-assign]
        async with serving(s.service) as task:
            gcs.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            await asyncio.sleep(0.05)
            assert s.service.stats.bad_messages == 1 and not task.done()
            gcs.send(mavlink.MAVLink_ping_message(1, 2, 0, 0))
            await gcs.expect("PING")
        s.close()

    run(scenario)
