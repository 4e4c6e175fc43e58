"""The order of a GPS fix against the AHRS sample after it, in the app's navigation service over real
pseudo-terminals (the MTi and GPS emulators): a fix whose epoch the GPS port's read callback took before the
bytes of an AHRS sample reached the app is in the tick's inbox when that sample is stepped, even when the
sample's bytes are written from inside that read callback (the earliest the SITL's lockstep can write them:
``sim/sitl.py`` ``_gps_taken`` waits until the app has read the epoch). The argument, from the event loop's
order, is in ``NavService.run_gps``; it holds with two hops to spare on the GPS side, and the same rig with three
extra hops on that side puts each fix on the sample after, which shows the rig sees a break of the order."""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest
import serial.serialposix

from app.config import Config, replace
from app.services.bus import Bus, Topic
from app.services.nav import NavService, TickRecord
from app.vehicle import VehicleTick
from drivers.gps import GpsDevice
from drivers.mti import MtiDevice
from drivers.vocab.messages import GpsFix, ImuSample
from sim.gps_emulator import GpsEmulator
from sim.mti_emulator import EmulatorState, MtiEmulator

RATE_HZ = 100.0
WAIT_S = 10.0  # an upper bound for the app to act on a loaded machine; nothing here is a timing assertion
WARM_EPOCHS = 2  # the NMEA combiner learns an epoch's sentence types from the first (emitted at the second)
MEASURED_EPOCHS = 5
SAMPLES_PER_EPOCH = 10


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
