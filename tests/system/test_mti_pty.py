"""The MTi driver against the MTi emulator over real pseudo-terminals: the configuration handshake on the
wire, 100 Hz samples equal bit for bit to what the emulator was handed (as a float32 ENU wire carries
them), recovery from a cable pull and from a device reboot, each reported; the emulator's raw answers
(acks, Error codes) byte for byte; a refused configuration reported once and retried. The events speak of
samples: an outage (a cable pull, a reboot, a device silent for many stale timeouts) is one "lost" and one
"regained", the return declared at the first sample after it, never at a port reopened or a device
configured again."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import os
import struct
import time
from collections.abc import Callable
from dataclasses import replace as dc_replace
from pathlib import Path

import numpy as np

from drivers.device_events import LATE_BYTES_WAIT_S
from drivers.mti import MtiDevice, MtiEvent, MtiEventKind
from drivers.vocab.link_settings import MtiLinkConfig
from drivers.vocab.messages import ImuSample
from drivers.xbus import (
    IMU_XDIS,
    MID,
    DataId,
    SampleTimeUnwrapper,
    XbusFrame,
    XbusStreamDecoder,
    decode_mtdata2,
    encode_frame,
    encode_imu_sample,
    encode_output_configuration,
    imu_sample_from_mtdata2,
    quat_from_euler_zyx,
    sample_time_fine_of,
    xdi,
)
from sim.mti_emulator import EmulatorState, MtiEmulator

RATE_HZ = 100.0
TIMEOUT_S = 10.0  # generous: the machine is shared; nothing here is a timing assertion


def _samples(seed: int) -> list[ImuSample]:
    """A seeded, tumbling, noisy AHRS output, as a sensor model would hand it to the emulator."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(2000):
        t = k / RATE_HZ
        roll, pitch, yaw = 0.3 * math.sin(0.7 * t), 0.2 * math.cos(0.3 * t), math.remainder(0.5 * t, 2 * math.pi)
        q = quat_from_euler_zyx(roll, pitch, yaw)
        out.append(ImuSample(
            t_s=t, quat_wxyz=q, roll_rad=roll, pitch_rad=pitch, heading_rad=yaw,
            gyro_frd_radps=tuple(rng.normal(0, 0.3, 3).tolist()),
            accel_frd_mps2=tuple((np.array([0.0, 0.0, -9.81]) + rng.normal(0, 0.2, 3)).tolist()),
            free_accel_ned_mps2=tuple(rng.normal(0, 0.1, 3).tolist()),
            mag_frd=tuple(rng.normal(0, 0.4, 3).tolist()), status_word=0x00400003))
    return out


def _on_wire(s: ImuSample) -> ImuSample:
    """What the driver must produce for ``s``: the emulator's own frame decoded in-process."""
    frame = encode_imu_sample(s, packet_counter=0)
    return imu_sample_from_mtdata2(decode_mtdata2(frame[4:-1]), SampleTimeUnwrapper())


def _f32(v: tuple[float, ...]) -> bytes:
    return struct.pack(f"<{len(v)}f", *v)


class Rig:
    """Emulator + driver + a 100 Hz feeder; records what was sent, what arrived and the events."""

    def __init__(self, tmp: Path, seed: int = 1) -> None:
        self.emu = MtiEmulator(tmp / "mti", source_rate_hz=RATE_HZ)
        self.events: list[MtiEvent] = []
        self.changed = asyncio.Event()
        cfg = MtiLinkConfig(ack_timeout_s=0.3, retries=3, stale_timeout_s=0.5, reconnect_interval_s=0.1)
        self.dev = MtiDevice(f"serial:{tmp / 'mti'}:115200", cfg, output_rate_hz=RATE_HZ, on_event=self._event)
        self.todo = _samples(seed)
        # by the SampleTimeFine the device stamped: (the sample handed in, as stamped; a reboot restarts its clock)
        # per power-up (its clock restarts): SampleTimeFine -> (sample, as stamped)
        self.sent_by_boot: dict[int, dict[int, tuple[ImuSample, ImuSample]]] = {}
        self.got: list[ImuSample] = []
        self.hold = False  # the feeder hands nothing to the device (its clock runs on): a silent device

    def _event(self, ev: MtiEvent) -> None:
        self.events.append(ev)
        self.changed.set()

    def kinds(self) -> list[MtiEventKind]:
        return [e.kind for e in self.events]

    async def feed(self) -> None:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        for k, s in enumerate(self.todo):
            if not self.hold and self.emu.send_sample(s):
                stamped = dc_replace(s, t_s=s.t_s + self.emu.clock_offset_s)
                boot = self.sent_by_boot.setdefault(self.emu.stats.power_ups, {})
                boot[sample_time_fine_of(stamped.t_s)] = (s, stamped)
            await asyncio.sleep(max(0.0, (k + 1) / RATE_HZ - (loop.time() - t0)))

    async def consume(self) -> None:
        async for s in self.dev:
            self.got.append(s)

    async def until(self, cond: Callable[[], bool]) -> None:
        async with asyncio.timeout(TIMEOUT_S):
            while not cond():
                await asyncio.sleep(0.01)

    def check_samples(self, got: list[ImuSample], t_tol_s: float = 1e-9, boot: int = 1) -> None:
        for s in got:
            sent, stamped = self.sent_by_boot[boot][s.sample_time_fine]
            want = _on_wire(stamped)
            # bit for bit what the wire carries, every field, packet counter and timeline apart
            assert s == ImuSample(**{**{f: getattr(want, f) for f in want.__slots__},
                                     "packet_counter": s.packet_counter, "t_s": s.t_s})
            # and so, against what the emulator was handed: vectors bit-exact in float32, the quaternion
            # within float32 rounding (the ENU map mixes components by 1/sqrt2, see drivers/xbus.py)
            for name in ("gyro_frd_radps", "accel_frd_mps2", "free_accel_ned_mps2", "mag_frd"):
                assert _f32(getattr(s, name)) == _f32(getattr(sent, name)), name
            assert max(abs(a - b) for a, b in zip(s.quat_wxyz, sent.quat_wxyz, strict=True)) < 2.5e-7
            assert abs(s.t_s - sent.t_s) < t_tol_s
            assert s.status_word == sent.status_word


def _commands(frames: list[XbusFrame]) -> list[int]:
    return [f.mid for f in frames]


def test_driver_configures_emulator_and_receives_100hz_bit_exact_samples(tmp_path: Path) -> None:
    async def run() -> Rig:
        rig = Rig(tmp_path)
        await rig.emu.start()
        feeder = asyncio.create_task(rig.feed())
        consumer = asyncio.create_task(rig.consume())
        await rig.until(lambda: len(rig.got) >= 150)
        rig.dev.close()
        await asyncio.wait_for(consumer, TIMEOUT_S)
        feeder.cancel()
        rig.emu.close()
        return rig

    rig = asyncio.run(run())
    # the handshake, on the wire, in order
    wanted = [(x, 100) for x in IMU_XDIS]
    assert _commands(rig.emu.received) == [MID.GO_TO_CONFIG, MID.REQ_DID, MID.REQ_PRODUCT_CODE, MID.REQ_FW_REV,
                                           MID.SET_OUTPUT_CONFIGURATION, MID.GO_TO_MEASUREMENT]
    assert rig.emu.received[0].encode() == bytes.fromhex("FA FF 30 00 D1")
    assert rig.emu.received[4].data == encode_output_configuration(wanted)
    assert rig.emu.received[5].encode() == bytes.fromhex("FA FF 10 00 F1")
    assert rig.emu.output_config == wanted
    assert rig.dev.info is not None and rig.dev.info.product_code == "MTi-300-2A5G4"
    assert rig.dev.info.firmware == "1.8.2"
    assert rig.kinds() == [MtiEventKind.UP]
    # 100 Hz without a gap: SampleTimeFine steps of 100 ticks, consecutive packet counters
    got = rig.got
    assert len(got) >= 150
    assert all(b.sample_time_fine - a.sample_time_fine == 100 for a, b in itertools.pairwise(got))
    assert all(b.packet_counter == (a.packet_counter + 1) & 0xFFFF for a, b in itertools.pairwise(got))
    rig.check_samples(got)
    x = rig.dev.stats.xbus
    assert (x.bad_checksum, x.truncated, rig.dev.stats.bad_payloads) == (0, 0, 0)


def test_cable_pull_and_device_reboot_are_survived_and_reported(tmp_path: Path) -> None:
    async def run() -> tuple[Rig, list[int]]:
        rig = Rig(tmp_path, seed=2)
        await rig.emu.start()
        feeder = asyncio.create_task(rig.feed())
        consumer = asyncio.create_task(rig.consume())
        marks = []
        await rig.until(lambda: len(rig.got) >= 50)
        # cable pull: the pty and the symlink go away; they come back 0.3 s later at the same path
        rig.emu.unplug()
        await rig.until(lambda: MtiEventKind.LOST in rig.kinds())
        await asyncio.sleep(0.3)
        assert not (tmp_path / "mti").exists()
        rig.hold = True  # no sample yet when the cable goes back in
        rig.emu.plug()
        assert rig.emu.state is EmulatorState.MEASUREMENT  # a cable pull, not a power cycle
        await rig.until(lambda: rig.dev.measuring)
        await asyncio.sleep(0.2)
        assert rig.kinds() == [MtiEventKind.UP, MtiEventKind.LOST]  # configured again is not samples again
        rig.hold = False
        await rig.until(lambda: MtiEventKind.REGAINED in rig.kinds())
        marks.append(len(rig.got))
        await rig.until(lambda: len(rig.got) >= marks[0] + 50)
        # the device reboots with the cable in: WakeUp while measuring
        rig.emu.power_cycle()
        await rig.until(lambda: rig.kinds().count(MtiEventKind.REGAINED) == 2)
        marks.append(len(rig.got))
        await rig.until(lambda: len(rig.got) >= marks[1] + 50)
        rig.dev.close()
        await asyncio.wait_for(consumer, TIMEOUT_S)
        feeder.cancel()
        rig.emu.close()
        return rig, marks

    rig, marks = asyncio.run(run())
    # the failed opens while the path was gone are part of the outage: counted, not reported
    assert rig.kinds() == [MtiEventKind.UP, MtiEventKind.LOST, MtiEventKind.REGAINED, MtiEventKind.LOST,
                           MtiEventKind.REGAINED]
    ev = rig.events
    assert ev[1].detail.startswith("port failed") and ev[3].detail == "the device rebooted: WakeUp while measuring"
    # the cable was out 0.3 s and more, then the device was configured and held for 0.2 s: the outage is all of that
    assert ev[2].silence_s >= 0.5 and ev[2].detail.startswith(f"samples after {ev[2].silence_s:.1f} s without")
    assert ev[4].silence_s > 0.0 and ev[4].detail.startswith("samples after")
    st = rig.dev.stats
    assert (st.connects, st.reconnects, st.disconnects, st.device_reboots) == (3, 2, 1, 1)
    assert (st.losses, st.regains) == (2, 2)
    assert st.open_failures >= 1  # the path was really gone while unplugged
    # the emulator saw the whole handshake three times, the reboot answered with WakeUpAck
    cmds = _commands(rig.emu.received)
    assert cmds.count(MID.GO_TO_CONFIG) == 3 and cmds.count(MID.GO_TO_MEASUREMENT) == 3
    assert MID.WAKE_UP_ACK in cmds
    # the timeline runs on across both interruptions, and every sample is still exact
    got = rig.got
    assert all(b.t_s > a.t_s for a, b in itertools.pairwise(got))
    assert len(got) >= marks[1] + 50
    # the reboot is where the device's clock went back (the consumer may be a few samples past marks[1])
    reboot = next(i for i in range(1, len(got)) if got[i].sample_time_fine < got[i - 1].sample_time_fine)
    assert reboot <= marks[1]
    # across the cable pull the device's clock and counter ran on: the gap is kept exactly
    rig.check_samples(got[:reboot])
    # the reboot restarted both from 0: the first sample after it goes on the timeline after the outage as the
    # driver's clock measured it (to a few periods), and the timeline then runs on the device's clock again
    rig.check_samples(got[reboot:], t_tol_s=0.1, boot=2)
    offsets = [s.t_s - rig.sent_by_boot[2][s.sample_time_fine][0].t_s for s in got[reboot:]]
    assert max(offsets) - min(offsets) < 1e-9
    u = rig.dev.unwrapper
    assert (u.backward_jumps, u.jumps, u.resyncs) == (0, 0, 1)


def test_a_device_silent_for_many_stale_timeouts_is_one_loss_and_one_return(tmp_path: Path) -> None:
    """GIVEN a measuring device (stale_timeout_s 0.5 s) WHEN it sends nothing for 2 s (its clock runs on) and
    then samples again THEN one "lost" ("no MTData2 for 0.5 s") and one "regained" at the first sample after,
    with the gap (2 s, to a period and the reconfiguration's lost samples), although
    the driver configured the device again (successfully) at every stale timeout on the way."""
    async def run() -> Rig:
        rig = Rig(tmp_path, seed=4)
        await rig.emu.start()
        feeder = asyncio.create_task(rig.feed())
        consumer = asyncio.create_task(rig.consume())
        await rig.until(lambda: len(rig.got) >= 50)
        rig.hold = True
        await asyncio.sleep(2.0)
        assert rig.kinds() == [MtiEventKind.UP, MtiEventKind.LOST]
        rig.hold = False
        n = len(rig.got)
        await rig.until(lambda: len(rig.got) >= n + 50)
        rig.dev.close()
        await asyncio.wait_for(consumer, TIMEOUT_S)
        feeder.cancel()
        rig.emu.close()
        return rig

    rig = asyncio.run(run())
    assert rig.kinds() == [MtiEventKind.UP, MtiEventKind.LOST, MtiEventKind.REGAINED]
    lost, back = rig.events[1], rig.events[2]
    assert lost.detail == "no MTData2 for 0.5 s" and lost.silence_s >= 0.5
    assert 2.0 <= back.silence_s <= 2.6, back
    st = rig.dev.stats
    assert st.stale_timeouts >= 2 and st.connects >= 3  # configured again and again, silently
    assert (st.losses, st.regains, st.disconnects) == (1, 1, 0)
    assert all(b.t_s > a.t_s for a, b in itertools.pairwise(rig.got))


def test_the_apps_own_stall_past_the_stale_timeout_is_not_the_devices_silence(tmp_path: Path) -> None:
    """GIVEN a measuring device (stale_timeout_s 0.5 s) and its feeder in the app's loop WHEN the app blocks its
    loop for 1.5 s (a long step: the feeder is held too, so nothing is sent meanwhile, nor just before and just
    after) THEN the stale timer, firing a second late, restarts the clock instead of declaring the device lost
    (``app_stalls`` 1, no "lost", no reconfiguration), and the samples flow on in order. Without the rule the
    driver declared "no MTData2 for 0.5 s" and configured the device again (a lockstep SITL run then lost samples
    to it)."""
    async def run() -> Rig:
        rig = Rig(tmp_path, seed=5)
        await rig.emu.start()
        feeder = asyncio.create_task(rig.feed())
        consumer = asyncio.create_task(rig.consume())
        await rig.until(lambda: len(rig.got) >= 50)
        # The device silent from before the stall until a while after it: bytes that reach the port within
        # LATE_BYTES_WAIT_S of the late timer (a frame in flight when the loop blocked, or the feeder's first send
        # after it) are taken first and restart the clock (rightly: the device was not silent), and the stall goes
        # unseen (0 app_stalls: CI once, and 1 run in 3 here with the feeder free). So the feeder holds until every
        # frame sent has arrived (the count still over 3 periods), through the stall, and for 0.1 s after it: far
        # past the 10 ms late wait, far inside the 0.5 s stale clock that restarts with the stall
        rig.hold = True
        n = -1
        while n != len(rig.got):
            n = len(rig.got)
            await asyncio.sleep(3.0 / RATE_HZ)
        time.sleep(1.5)  # the app's own stall: the whole loop blocked
        await asyncio.sleep(0.1)
        assert LATE_BYTES_WAIT_S < 0.1 < rig.dev.cfg.stale_timeout_s - 0.1
        rig.hold = False
        n = len(rig.got)
        await rig.until(lambda: len(rig.got) >= n + 50)
        rig.dev.close()
        await asyncio.wait_for(consumer, TIMEOUT_S)
        feeder.cancel()
        rig.emu.close()
        return rig

    rig = asyncio.run(run())
    st = rig.dev.stats
    assert rig.kinds() == [MtiEventKind.UP], rig.events
    assert (st.app_stalls, st.stale_timeouts, st.losses, st.connects) == (1, 0, 0, 1)
    assert all(b.t_s > a.t_s for a, b in itertools.pairwise(rig.got))


def test_emulator_answers_raw_xbus_like_an_mti(tmp_path: Path) -> None:
    """Bytes on the pty, no driver: boot WakeUp, the acks, and the Error codes for what an MTi refuses."""
    async def run() -> list[XbusFrame]:
        emu = MtiEmulator(tmp_path / "mti", source_rate_hz=RATE_HZ)
        await emu.start()
        fd = os.open(tmp_path / "mti", os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        dec = XbusStreamDecoder()
        got: list[XbusFrame] = []

        async def ask(wire: bytes, n: int = 1) -> None:
            if wire:
                os.write(fd, wire)
            async with asyncio.timeout(TIMEOUT_S):
                while len(got) < n:
                    await asyncio.sleep(0.01)
                    with contextlib.suppress(BlockingIOError):
                        got.extend(dec.feed(os.read(fd, 4096)))

        try:
            await ask(b"")  # the power-up WakeUp
            await ask(encode_frame(MID.WAKE_UP_ACK) + encode_frame(MID.REQ_DID), 2)
            assert emu.state is EmulatorState.CONFIG
            await ask(encode_frame(0x77), 3)  # not a message an MTi knows
            await ask(encode_frame(MID.SET_OUTPUT_CONFIGURATION, encode_output_configuration(
                [(xdi(DataId.TEMPERATURE), 1)])), 4)
            await ask(encode_frame(MID.SET_OUTPUT_CONFIGURATION, encode_output_configuration(
                [(xdi(DataId.QUATERNION), 30)])), 5)  # 30 does not divide 100 Hz
            await ask(encode_frame(MID.GO_TO_MEASUREMENT), 6)
            await ask(encode_frame(MID.SET_OUTPUT_CONFIGURATION, encode_output_configuration(
                [(xdi(DataId.QUATERNION), 100)])), 7)  # only in Config state
        finally:
            os.close(fd)
            emu.close()
        return got

    got = asyncio.run(run())
    assert [f.encode().hex(" ").upper() for f in got] == [
        "FA FF 3E 00 C3",  # WakeUp
        "FA FF 01 04 03 70 0B 2C " + f"{(-(0xFF + 0x01 + 0x04 + 0x03 + 0x70 + 0x0B + 0x2C)) & 0xFF:02X}",
        "FA FF 42 01 04 BA",  # Error INVALID_MESSAGE
        "FA FF 42 01 21 9D",  # Error INVALID_PARAMETER
        "FA FF 42 01 03 BB",  # Error INVALID_PERIOD
        "FA FF 11 00 F0",  # GoToMeasurementAck
        "FA FF 42 01 04 BA",
    ]


def test_refused_configuration_is_reported_once_and_retried(tmp_path: Path) -> None:
    """A driver asking for a packet the device cannot give: CONFIG_FAILED names the device's Error, once,
    and the driver keeps trying (counted) rather than stopping."""
    async def run() -> tuple[MtiDevice, list[MtiEvent]]:
        emu = MtiEmulator(tmp_path / "mti", source_rate_hz=RATE_HZ)
        await emu.start()
        events: list[MtiEvent] = []
        dev = MtiDevice(f"serial:{tmp_path / 'mti'}:115200",
                        MtiLinkConfig(ack_timeout_s=0.2, retries=2, reconnect_interval_s=0.05),
                        xdis=(*IMU_XDIS, xdi(DataId.TEMPERATURE)), on_event=events.append)
        consumer = asyncio.create_task(anext(aiter(dev)))
        async with asyncio.timeout(TIMEOUT_S):
            while dev.stats.config_failures < 3:
                await asyncio.sleep(0.02)
        consumer.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await consumer
        emu.close()
        return dev, events

    dev, events = asyncio.run(run())
    assert [e.kind for e in events] == [MtiEventKind.CONFIG_FAILED]
    assert events[0].detail == "SET_OUTPUT_CONFIGURATION refused: Error 0x21 INVALID_PARAMETER"
    assert dev.stats.config_failures >= 3 and dev.stats.connects == 0


def test_a_corrupted_length_byte_does_not_hold_the_next_sample(tmp_path: Path) -> None:
    """Line noise on the length byte makes a frame claim up to 254 bytes more than it has: the decoder would
    hold the next sample (or, in Config state, an acknowledgement) until that many bytes came, and with the
    device silent after it, the stale timer would fire. The partial frame is judged truncated after
    ``partial_frame_timeout_s`` and the sample hidden in the bytes it claimed is delivered."""
    async def run() -> tuple[Rig, list[float], float]:
        rig = Rig(tmp_path, seed=3)
        await rig.emu.start()
        consumer = asyncio.create_task(rig.consume())
        loop = asyncio.get_running_loop()
        await rig.until(lambda: rig.dev.measuring)
        samples = iter(rig.todo)
        for _ in range(20):
            assert rig.emu.send_sample(next(samples))
            await asyncio.sleep(1 / RATE_HZ)
        await rig.until(lambda: len(rig.got) == 20)
        bad = bytearray(encode_imu_sample(next(samples)))
        bad[3] = 0xFE  # the length byte hit: 0xFE bytes of data claimed
        assert rig.emu._write(bytes(bad))
        last = next(samples)
        assert rig.emu.send_sample(last)
        t_sent = loop.time()
        arrived = []
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(0.4):  # less than the stale timeout (0.5 s): nothing else comes
                while len(rig.got) < 21:
                    await asyncio.sleep(0.002)
                arrived.append(loop.time() - t_sent)
        rig.dev.close()
        await asyncio.wait_for(consumer, TIMEOUT_S)
        rig.emu.close()
        return rig, arrived, last.t_s

    rig, arrived, last_t_s = asyncio.run(run())
    assert arrived, "the sample after the corrupted frame was held back"
    assert arrived[0] < 0.3
    assert rig.got[20].sample_time_fine == sample_time_fine_of(last_t_s)  # that sample, not the bad one
    st = rig.dev.stats
    assert (st.xbus.truncated, st.partial_frames_flushed, st.stale_timeouts) == (1, 1, 0)
    assert rig.kinds() == [MtiEventKind.UP]


def test_run_and_batches_deliver_the_samples_in_order_and_a_consumer_fault_ends_run(tmp_path: Path) -> None:
    """``run(on_batch)`` (the reader callback's delivery) and ``batches()`` give the samples ``samples()`` gives:
    every one, in order, bit for bit; an exception of ``on_batch`` ends ``run()`` with it and closes the port."""
    class ConsumerFaultError(Exception):
        pass

    async def run() -> tuple[Rig, list[list[ImuSample]], list[ImuSample], BaseException | None, MtiDevice]:
        rig = Rig(tmp_path, seed=5)
        await rig.emu.start()
        feeder = asyncio.create_task(rig.feed())
        batches: list[list[ImuSample]] = []
        async for b in rig.dev.batches():
            batches.append(b)
            if sum(map(len, batches)) >= 60:
                break
        # a second device object on the same port, through run(): its consumer fails at its 30th sample
        dev2 = MtiDevice(str(rig.dev.uri), rig.dev.cfg, output_rate_hz=RATE_HZ)
        taken: list[ImuSample] = []

        def on_batch(batch: list[ImuSample]) -> None:
            for s in batch:
                taken.append(s)
                if len(taken) == 30:
                    raise ConsumerFaultError("consumer failed")

        fault: BaseException | None = None
        try:
            await asyncio.wait_for(dev2.run(on_batch), TIMEOUT_S)
        except ConsumerFaultError as e:
            fault = e
        feeder.cancel()
        rig.emu.close()
        return rig, batches, taken, fault, dev2

    rig, batches, taken, fault, dev2 = asyncio.run(run())
    assert all(batches) and sum(map(len, batches)) >= 60
    for got in ([s for b in batches for s in b], taken):
        assert all(b.sample_time_fine - a.sample_time_fine == 100 for a, b in itertools.pairwise(got))
        rig.check_samples(got)
    assert isinstance(fault, Exception) and str(fault) == "consumer failed"
    assert len(taken) == 30
    assert dev2._link is None and not dev2.measuring  # the port closed on the way out
