"""The order of the tick's inputs in the app's navigation service, over real pseudo-terminals and UDP (the MTi,
GPS and autopilot emulators).

A depth reading the autopilot link reads in the loop iteration after the one whose MTi read took an AHRS
batch (the SITL sends a step's depth first, but the kernel may deliver the pty's bytes before the loopback
datagram) is stamped and placed on that batch's first sample; one more turn later it lands on the next batch
(the control). The datagram is sent from inside the MTi read callback, so it is seen one iteration later.

GPS: a fix whose epoch the GPS port's read callback took before the bytes of an AHRS sample reached the app is
in the tick's inbox when that sample is stepped, even when the sample's bytes are written from inside that read
callback (the earliest the SITL's lockstep can write them:
``sim/sitl.py`` ``_gps_taken`` waits until the app has read the epoch). The argument, from the event loop's
order, is in ``NavService.run_gps``; it holds with two hops to spare on the GPS side, and the same rig with three
extra hops on that side puts each fix on the sample after, which shows the rig sees a break of the order."""

from __future__ import annotations

import asyncio
import contextlib
import math
import select
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest
import serial.serialposix

import drivers.mti
from app.config import Config, replace
from app.services.bus import Bus, Topic
from app.services.nav import NavService, TickRecord
from app.vehicle import VehicleTick
from drivers.autopilot import Autopilot
from drivers.gps import GpsDevice
from drivers.mti import MtiDevice
from drivers.vocab.messages import GpsFix, ImuSample
from sim.autopilot_emulator import AutopilotEmulator
from sim.gps_emulator import GpsEmulator
from sim.mti_emulator import EmulatorState, MtiEmulator
from tools.harness import free_udp_port

pytestmark = pytest.mark.slow(s=15)  # five short flights of the navigation service over ptys and UDP
RATE_HZ = 100.0
WAIT_S = 10.0  # an upper bound for the app to act on a loaded machine; nothing here is a timing assertion
WARM_EPOCHS = 2  # the NMEA combiner learns an epoch's sentence types from the first (emitted at the second)
MEASURED_EPOCHS = 5
SAMPLES_PER_EPOCH = 10
BATCH = 5  # the AHRS samples of one 20 Hz command period, written together as the lockstep SITL does


def _imu(k: int) -> ImuSample:
    return ImuSample(t_s=k / RATE_HZ, quat_wxyz=(1.0, 0.0, 0.0, 0.0), roll_rad=0.0, pitch_rad=0.0,
                     heading_rad=0.0, gyro_frd_radps=(0.0, 0.0, 0.0), accel_frd_mps2=(0.0, 0.0, -9.81))


def _fix(e: int) -> GpsFix:
    return GpsFix(t_s=math.nan, lat_deg=23.1536 + 1e-5 * e, lon_deg=-82.3589, alt_m=0.0, fix_quality=1,
                  num_sats=9, hdop=0.9, speed_mps=0.0, course_deg=0.0, utc_time_s=36000.0 + e)


class _HoppingGps(GpsDevice):
    """The driver with ``hops`` more loop turns between a decoded fix and its consumer (the control)."""

    hops = 0

    async def fixes(self) -> AsyncIterator[GpsFix]:
        async for fix in super().fixes():
            for _ in range(self.hops):
                await asyncio.sleep(0)
            yield fix


async def _until(cond: Callable[[], bool], what: str) -> None:
    try:
        async with asyncio.timeout(WAIT_S):
            while not cond():
                await asyncio.sleep(0.002)
    except TimeoutError:
        raise AssertionError(f"timed out waiting for {what}") from None


async def _fly(tmp: Path, cfg: Config, extra_hops: int, monkeypatch: pytest.MonkeyPatch) -> dict[int, int]:
    """Each measured epoch's index -> the sample whose step took its fix, minus the sample written in the
    GPS port's read callback right after the epoch was read (0: on time)."""
    # the devices' silence timers out of the way: the rig writes when the app has caught up, not at 100 Hz
    cfg = replace(cfg, {"links": {"mti": {"stale_timeout_s": 60.0}, "gps": {"stale_timeout_s": 600.0}}})
    mti_emu = MtiEmulator(tmp / "mti", source_rate_hz=RATE_HZ)
    gps_emu = GpsEmulator(tmp / "gps")
    gps_emu.open()
    await mti_emu.start()
    tick = VehicleTick(cfg, strategies=("mains",))
    tick.warm_up()  # as the app does: the filters' first step is not paid on the loop
    bus = Bus()
    records = bus.subscribe(Topic.RECORD, "test", maxsize=0)
    nav = NavService(cfg, tick, bus)
    mti = MtiDevice(f"serial:{mti_emu.link_path}:115200", cfg.links.mti, output_rate_hz=RATE_HZ)
    gps = _HoppingGps(f"serial:{gps_emu.path}:4800", tick.nav_clock, cfg.links.gps)
    gps.hops = extra_hops

    # the GPS transport's read (serial_asyncio_fast reads through pyserial; the MTi driver reads its fd itself):
    # once the armed epoch's last byte is read, the next AHRS sample goes out from inside that read callback and
    # is delivered to the app's side of the pty at once (a poll of the slave runs the kernel's delivery)
    armed: list[Any] = []  # [bytes of the epoch still to read, the sample to write then]
    fired: list[int] = []  # the app's MTi bytes pending as the read callback returned
    read = serial.serialposix.Serial.read

    def read_then_ahrs(self: serial.serialposix.Serial, size: int = 1) -> bytes:
        data = read(self, size)
        if data and armed and self.port == gps_emu.path:
            armed[0] -= len(data)
            if armed[0] <= 0:
                sample = armed.pop()
                armed.clear()
                assert mti_emu.send_sample(sample)
                fired.append(mti_emu.unread_bytes())
        return data

    monkeypatch.setattr(serial.serialposix.Serial, "read", read_then_ahrs)
    tasks = [asyncio.create_task(c) for c in (nav.run_imu(mti), nav.run_gps(gps), nav.run_tick())]
    try:
        await _until(lambda: mti_emu.state is EmulatorState.MEASUREMENT and gps.connected, "both ports")
        k = 0  # samples written
        while nav.stats.samples == 0:  # the driver may still be finishing its handshake: until one is stepped
            assert mti_emu.send_sample(_imu(k))
            k += 1
            await asyncio.sleep(1.0 / RATE_HZ)

        async def step() -> None:
            assert mti_emu.send_sample(_imu(k))
            await stepped()

        async def stepped() -> None:
            nonlocal k
            k += 1
            await _until(lambda: nav.stats.samples + dropped == k, f"sample {k - 1} stepped")

        await asyncio.sleep(0.1)  # what is on its way is stepped: the rest went in the handshake
        dropped = k - nav.stats.samples
        measured_at: dict[int, int] = {}
        for e in range(WARM_EPOCHS + MEASURED_EPOCHS):
            for _ in range(SAMPLES_PER_EPOCH):
                await step()
            if e < WARM_EPOCHS:
                gps_emu.send(_fix(e))
                await _until(lambda: gps_emu.device.unread_bytes() == 0, f"epoch {e} read")
                await asyncio.sleep(0.05)  # its fix (if the combiner emits it now) in the inbox before the sample
                continue
            data = gps_emu.encode(_fix(e))
            armed[:] = [len(data), _imu(k)]
            measured_at[e] = nav.stats.samples  # the index of the record of the sample written on the read
            gps_emu.device.write(data)
            await stepped()
        for _ in range(3):  # a late fix has samples to land on
            await step()
    finally:
        mti.close()
        gps.close()
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        mti_emu.close()
        gps_emu.close()
    assert len(fired) == MEASURED_EPOCHS and all(n > 0 for n in fired), fired  # the rig did write early
    taken_at: dict[int, int] = {}
    n = 0
    while (rec := records.get_nowait()) is not None:
        assert isinstance(rec, TickRecord)
        for f in rec.gps:
            taken_at[round(f.utc_time_s) - 36000] = n
        n += 1
    assert n == nav.stats.samples  # every sample stepped once, in order
    return {e: taken_at[e] - at for e, at in measured_at.items()}


@pytest.mark.parametrize(("extra_hops", "late_by"), [(0, 0), (2, 0), (3, 1)])
def test_a_fix_read_before_an_ahrs_sample_is_stepped_with_it(tmp_path: Path, cfg: Config, extra_hops: int,
                                                              late_by: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """GIVEN the navigation service on the MTi and GPS emulators' ptys, the tick stepped up to date, WHEN a GPS
    epoch is written and the next AHRS sample is written from inside the read callback that takes the epoch's
    last byte, THEN the app's GPS path as it is (0 extra hops) steps every such sample with the epoch's fix, and
    so would a GPS path two loop turns longer; with three turns more each fix lands on the sample after (the
    control: the rig detects a break of the order)."""
    got = asyncio.run(_fly(tmp_path, cfg, extra_hops, monkeypatch))
    assert got == {e: late_by for e in range(WARM_EPOCHS, WARM_EPOCHS + MEASURED_EPOCHS)}


async def _fly_depth(tmp: Path, cfg: Config, turns: int, monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Each measured depth reading: the sample whose step took it, minus the first sample of the batch whose MTi
    read sent it (0: on time), the datagram going out ``turns`` loop turns after that read."""
    cfg = replace(cfg, {"links": {"mti": {"stale_timeout_s": 60.0}}})
    port = free_udp_port()
    ap_emu = AutopilotEmulator(cfg.links.autopilot, f"udpin:127.0.0.1:{port}", pressure_on_telemetry=False)
    await ap_emu.start()
    mti_emu = MtiEmulator(tmp / "mti", source_rate_hz=RATE_HZ)
    await mti_emu.start()
    tick = VehicleTick(cfg, strategies=("mains",))
    tick.warm_up()
    bus = Bus()
    records = bus.subscribe(Topic.RECORD, "test", maxsize=0)
    ap = Autopilot.from_config(cfg.links.autopilot, uri=f"udpout:127.0.0.1:{port}", nav_clock=tick.nav_clock)
    nav = NavService(cfg, tick, bus, autopilot=ap)
    mti = MtiDevice(f"serial:{mti_emu.link_path}:115200", cfg.links.mti, output_rate_hz=RATE_HZ)
    loop = asyncio.get_running_loop()
    armed: list[float] = []  # the depth to send on the next MTi read that takes samples
    take = drivers.mti._Link._take

    def send(depth_m: float, turns_left: int) -> None:
        if turns_left > 0:
            loop.call_soon(send, depth_m, turns_left - 1)
            return
        assert ap_emu.send_scaled_pressure(depth_m)
        fd = ap.link._fd
        deadline = loop.time() + WAIT_S
        # delivered to the app's socket before this callback returns (loopback is normally synchronous; a
        # deferred delivery would only make the reading later than the rig means it to be)
        while not select.select([fd], [], [], 0)[0]:
            assert loop.time() < deadline, "the datagram never reached the app's socket"

    def take_then_depth(self: Any, readable: bool = False) -> bool:
        n = mti.stats.samples
        took = take(self, readable)
        if took and armed and mti.stats.samples > n:
            send(armed.pop(), turns)
        return took

    monkeypatch.setattr(drivers.mti._Link, "_take", take_then_depth)
    await ap.start()
    tasks = [asyncio.create_task(c) for c in (nav.run_imu(mti), nav.run_tick())]
    try:
        await _until(lambda: mti_emu.state is EmulatorState.MEASUREMENT and ap.link_up, "the MTi and the autopilot")
        k = 0
        while nav.stats.samples == 0:
            assert mti_emu.send_sample(_imu(k))
            k += 1
            await asyncio.sleep(1.0 / RATE_HZ)
        await asyncio.sleep(0.1)
        dropped = k - nav.stats.samples

        async def batch(n: int) -> None:  # n samples in one write, as the lockstep SITL writes a period's
            nonlocal k
            mti_emu.hold = True
            for _ in range(n):
                assert mti_emu.send_sample(_imu(k))
                k += 1
            assert mti_emu.flush() == 0
            mti_emu.hold = False
            await _until(lambda: nav.stats.samples + dropped == k, f"sample {k - 1} stepped")

        measured_at: list[int] = []
        for m in range(MEASURED_EPOCHS):
            await batch(SAMPLES_PER_EPOCH)
            armed[:] = [1.0 + 0.5 * m]
            measured_at.append(nav.stats.samples)
            await batch(BATCH)
        await batch(BATCH)
    finally:
        mti.close()
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        await ap.stop()
        await ap_emu.stop()
        mti_emu.close()
    taken_at: list[int] = []
    n = 0
    while (rec := records.get_nowait()) is not None:
        assert isinstance(rec, TickRecord)
        taken_at += [n] * len(rec.depth)
        n += 1
    assert n == nav.stats.samples and len(taken_at) == MEASURED_EPOCHS, taken_at
    return [t - at for t, at in zip(taken_at, measured_at, strict=True)]


@pytest.mark.parametrize(("turns", "late_by"), [(0, 0), (1, BATCH)])
def test_a_depth_read_the_iteration_after_an_ahrs_batch_is_stepped_with_its_first_sample(
        tmp_path: Path, cfg: Config, turns: int, late_by: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """GIVEN the navigation service on the MTi emulator's pty and the autopilot emulator over UDP, the tick up to
    date, WHEN an AHRS batch of BATCH samples is written and a SCALED_PRESSURE goes out from inside the MTi read
    callback that takes the batch (the app's loop sees it one iteration after the batch), THEN every such
    reading is placed on the batch's first sample; sent one loop turn later (the control) each lands on the
    next batch's first: the rig sees a break of the order."""
    got = asyncio.run(_fly_depth(tmp_path, cfg, turns, monkeypatch))
    assert got == [late_by] * MEASURED_EPOCHS
