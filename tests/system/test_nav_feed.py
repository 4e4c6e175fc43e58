"""The autopilot's EKF fed from the MA-INS (``links.autopilot.nav_feed``), end to end: the SITL process and the
app process on real ptys and UDP, in lockstep.

GIVEN the option on (ODOMETRY at 5 Hz) and a short surface mission flown from the start, WHEN 20 simulated
seconds have been flown, THEN the autopilot emulator got SET_GPS_GLOBAL_ORIGIN with the mission origin before
any ODOMETRY, every ODOMETRY in the frames ArduPilot accepts, with a finite, positive covariance, at the app's
estimate of the same instant (its run.tlog) and where its GLOBAL_POSITION_INT put the vehicle, at 5 Hz within
10 % on the emulator's simulated clock, and the app's summary counts what it sent and skipped.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.config import load_config
from drivers.tlog import read_tlog
from drivers.vocab.geo import Origin
from tests.system.stack import Stack, read_json

PLAN = Path(__file__).resolve().parents[1] / "data" / "short.plan"
CFG = load_config()
ORIGIN = Origin(CFG.sensors.gps.origin_lat_deg, CFG.sensors.gps.origin_lon_deg)
RATE_HZ = 5.0
DURATION_S = 20.0
pytestmark = pytest.mark.slow(s=30)


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], dict[str, Any], Path]:
    tmp = tmp_path_factory.mktemp("nav_feed")
    profile = tmp / "feed.toml"
    profile.write_text(f"[links.autopilot.nav_feed]\nenable = true\nmessage = \"odometry\"\nrate_hz = {RATE_HZ}\n")
    sim_args = ["--scenario", "S2", "--mission", str(PLAN), "--seed", "3", "--speed", "max",
                "--duration-s", str(DURATION_S)]
    app_args = ["--profile", str(profile), "--strategies", "mains,baseline", "--mission", str(PLAN),
                "--arm-and-start", "--param", "CID_ENABLE=0"]
    with Stack(tmp, sim_args=sim_args, app_args=app_args) as s:
        s.start_sitl()
        out = s.start_app()
        end = s.wait_sim_event("end", 150.0)
        code, _ = s.stop_app()
        assert code == 0, s.app_log()[-3000:]
    return end["nav_feed"], read_json(out / "summary.json"), out


def test_the_origin_goes_first_and_every_odometry_is_in_ardupilots_frames(flown: Any) -> None:
    sink, _, _ = flown
    o = sink["origin"]
    assert o is not None and sink["origin_refused"] == 0
    assert (o["lat_deg"], o["lon_deg"]) == pytest.approx((ORIGIN.lat_deg, ORIGIN.lon_deg), abs=1e-7)
    assert sink["counts"]["ODOMETRY"] > 0 and sink["counts"]["GPS_INPUT"] == 0
    assert sink["before_origin"] == 0 and sink["wrong_frame"] == 0 and sink["used"] == sink["counts"]["ODOMETRY"]
    assert o["set_at_s"] <= sink["first_s"]
    last = sink["last"]["ODOMETRY"]
    assert last["estimator_type"] > 0 and 1 <= last["quality"] <= 100
    c = last["pose_covariance"]
    diag = [c[0], c[6], c[11], c[15], c[18], c[20]]  # x, y, z, roll, pitch, yaw
    assert all(math.isfinite(v) and v > 0 for v in diag), c


def test_the_rate_is_the_configured_one_on_the_simulated_clock(flown: Any) -> None:
    sink, app, _ = flown
    arr = np.array(sink["arrivals_s"])
    rate = (arr.size - 1) / (arr[-1] - arr[0])
    assert abs(rate - RATE_HZ) <= 0.1 * RATE_HZ, rate
    assert float(np.max(np.diff(arr))) < 2.0 / RATE_HZ  # none missing along the way
    feed = app["nav_feed"]
    # every period of navigation time accounted for, sent or skipped with its reason
    periods = feed["sent"] + feed["skipped_no_estimate"] + feed["skipped_unhealthy"] + feed["skipped_no_origin"]
    assert periods == pytest.approx(DURATION_S * RATE_HZ, abs=2)
    assert feed["sent"] >= 0.8 * DURATION_S * RATE_HZ and feed["send_failures"] == 0
    assert feed["origin_sent"] >= 1 and feed["origin_confirmed"] >= 1
    assert sink["used"] <= feed["sent"] and sink["used"] >= feed["sent"] - 2  # loopback UDP: the last may be in flight


def test_the_position_fed_is_the_apps_estimate_and_its_global_position_int(flown: Any) -> None:
    sink, _, out = flown
    samples = np.array(sink["samples"])  # arrival s, time_usec, north, east, down
    log = read_tlog(out / "run.tlog", streams=("nav",))
    mains = [e for e in log.nav if e.strategy == "mains"]
    by_t = {round(e.t_s * 1e3): e for e in mains}
    matched = 0
    for _, t_us, n, e, _d in samples:
        est = by_t.get(round(t_us / 1e3))
        if est is None:
            continue
        matched += 1
        assert (n, e) == pytest.approx((est.north_m, est.east_m), abs=0.01)  # float32 on the wire
    assert matched >= 0.9 * len(samples)
    moved = math.hypot(samples[-1, 2] - samples[0, 2], samples[-1, 3] - samples[0, 3])
    assert moved > 10.0  # the vehicle flew: the positions compared are not one point
    # what the app told the ground station (GLOBAL_POSITION_INT, time_boot_ms = navigation time)
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(out / "run.tlog"))
    gpi: list[tuple[float, float, float]] = []
    while (m := mlog.recv_match(type="GLOBAL_POSITION_INT")) is not None:
        gpi.append((m.time_boot_ms / 1e3, *ORIGIN.to_ned(m.lat * 1e-7, m.lon * 1e-7)))
    assert len(gpi) > 10
    g = np.array(gpi)
    close = 0
    for _, t_us, n, e, _d in samples:
        k = int(np.argmin(np.abs(g[:, 0] - t_us / 1e6)))
        dt = abs(g[k, 0] - t_us / 1e6)
        if dt <= 0.05:
            close += 1
            # 2.5 m/s at most over dt, and degE7 rounding
            assert math.hypot(g[k, 1] - n, g[k, 2] - e) <= 2.5 * dt + 0.05
    assert close >= 5


def test_a_rebooted_autopilot_gets_the_origin_again_before_any_more_odometry() -> None:
    """GIVEN the feed's service between the real autopilot driver and the emulator on UDP 127.0.0.1, estimates flowing
    WHEN the emulator takes the origin, then reboots (its origin forgotten, silent past the link timeout)
    THEN the driver's "regained" makes the service send SET_GPS_GLOBAL_ORIGIN again, the emulator takes it and
    echoes it, and no ODOMETRY reaches it without an origin."""
    import asyncio
    import contextlib

    from app.config import replace
    from app.services.bus import Bus, Topic
    from app.services.nav import TickRecord
    from app.services.nav_feed import NavFeedService
    from app.vehicle import TickOutput
    from drivers.autopilot import Autopilot
    from drivers.vocab.messages import ActuatorCommand, ImuSample
    from sim.autopilot_emulator import AutopilotEmulator
    from tests.unit.test_nav_feed_messages import estimate
    from tools.harness import free_udp_port

    cfg = replace(CFG, {"links": {"autopilot": {"link_timeout_s": 0.5, "nav_feed": {"enable": True},
                                                "emulator": {"heartbeat_rate_hz": 5.0}}}})
    port = free_udp_port()

    def record(k: int) -> TickRecord:
        t = k * 0.01
        imu = ImuSample(t_s=t, quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0, heading_rad=1.0,
                        gyro_frd_radps=(0.0, 0.0, 0.0), accel_frd_mps2=(0.0, 0.0, -9.81))
        cmd = ActuatorCommand(t_s=t, thruster_rpm=0.0, rudder_rad=0.0, stern_plane_rad=0.0)
        return TickRecord(imu, (), (), TickOutput(t, cmd, {"mains": estimate(t)}, None, None, 0.5))

    async def until(pred: Any, what: str, timeout_s: float = 10.0) -> None:
        async with asyncio.timeout(timeout_s):
            while not pred():
                await asyncio.sleep(0.02)
        assert pred(), what

    async def scenario() -> None:
        emu = AutopilotEmulator(cfg.links.autopilot, f"udpin:127.0.0.1:{port}")
        await emu.start()
        ap = Autopilot.from_config(cfg.links.autopilot, uri=f"udpout:127.0.0.1:{port}")
        bus = Bus()
        feed = NavFeedService(cfg.links.autopilot.nav_feed, bus, ap, ORIGIN, "mains", target_sysid=1)
        sink = emu.nav_feed
        k = 0

        async def samples(n: int) -> None:
            nonlocal k
            for _ in range(n):
                bus.publish(Topic.RECORD, record(k))
                k += 1
                await asyncio.sleep(0.002)

        try:
            await ap.start()
            task = asyncio.create_task(feed.run())
            flow = asyncio.create_task(samples(10**6))  # 500 samples a wall second, all along
            await until(lambda: feed.stats.origin_confirmed == 1, "the first origin echoed")
            await until(lambda: sink.counts["ODOMETRY"] >= 5, "ODOMETRY received")
            assert sink.origin_messages == 1 and sink.before_origin == 0
            emu.link_down = True  # the autopilot reboots: silent, and its origin gone
            sink.reboot()
            await until(lambda: not ap.link_up, "the link seen lost")
            paused = sink.counts["ODOMETRY"]
            emu.link_down = False
            await until(lambda: feed.stats.origin_confirmed == 2, "the origin sent again and echoed")
            await until(lambda: sink.counts["ODOMETRY"] >= paused + 5, "ODOMETRY after the reboot")
            assert sink.origin is not None and sink.origin_messages == 2 and sink.origin_refused == 0
            # between the loss and the new origin the feed held back: nothing reached an EKF without an origin
            assert sink.before_origin == 0 and sink.wrong_frame == 0
            assert feed.stats.skipped_no_origin > 0
            for t in (task, flow):
                t.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await t
        finally:
            await ap.stop()
            await emu.stop()

    asyncio.run(asyncio.wait_for(scenario(), 60.0))
