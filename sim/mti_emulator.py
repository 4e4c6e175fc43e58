"""An Xsens MTi on a real pseudo-terminal: answers the Xbus configuration messages as the device does and,
in measurement state, streams MTData2 built from the ``ImuSample``s handed to it.

The app opens a fixed path, ``link_path``: a symlink that the emulator points at the slave side of its current pty.
``unplug()`` closes the pty and removes the symlink (a cable pull: the app's reads fail with EIO and reopening
finds nothing); ``plug()`` makes a new pty and re-points the symlink (atomically, through ``os.replace``), so a
driver retrying the same configured path reconnects. The pty's slave is put in raw mode at once (the cooked line
discipline would alter the bytes) and kept open by the emulator, so the line settings persist.

Behaviour, after the MTi low-level protocol:

- Power-up (``start()``, ``plug(power_cycle=True)``, and after ``Reset``): the device sends WakeUp; a
  WakeUpAck within ``wakeup_timeout_s`` keeps it in Config state, otherwise it enters Measurement with
  its stored output configuration. A cable pull without a power cycle keeps the state it was in.
- GoToConfig, GoToMeasurement, Reset: acknowledged with MID + 1 in any state. ReqDID, ReqProductCode,
  ReqFWRev: answered with DeviceID, ProductCode, FirmwareRev. SetOutputConfiguration: only in Config
  state (Error 0x04 otherwise); empty data asks for the current configuration; each entry must be a type
  an ``ImuSample`` carries (Error 0x21 INVALID_PARAMETER otherwise) at a rate that divides the rate
  samples are handed in, or 0xFFFF for every sample (Error 0x03 INVALID_PERIOD otherwise); the ack
  echoes the configuration set. It is kept across unplug and power cycles, as the device stores it.
  Any other message: Error 0x04 INVALID_MESSAGE.
- ``send_sample(sample)`` (call it at ``source_rate_hz``): in Measurement, writes one MTData2 frame with
  the configured packets (``drivers.xbus.encode_imu_sample``'s bytes, through its compiled form
  ``ImuFrameEncoder``: float32 ENU by default, as shipped),
  each packet at its configured rate. Writes never block: what the pty cannot take is dropped and
  counted, as bytes on a serial line nobody reads are lost. With ``hold`` set the frames are kept and go out
  together at ``flush()`` (or before anything else the device writes), byte for byte the same stream.
- ``tee``: a callable given every byte the pty took, as written (a logger on the line: the SITL's ``--capture``).

Run standalone (``python -m sim.mti_emulator --link /tmp/mti``) it streams a synthetic steady turn, for
trying the driver or measuring it from another process.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import os
import struct
import tempfile
import time
import tty
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from dataclasses import replace as dc_replace
from enum import Enum
from pathlib import Path

import numpy as np

from drivers.vocab.messages import ImuSample
from drivers.xbus import (
    IMU_ENCODABLE,
    IMU_XDIS,
    MID,
    OUTPUT_RATE_MAX,
    XDI_COORD_MASK,
    XDI_TYPE_MASK,
    ErrorCode,
    ImuFrameEncoder,
    XbusError,
    XbusFrame,
    XbusStreamDecoder,
    decode_output_configuration,
    encode_frame,
    encode_output_configuration,
    quat_from_euler_zyx,
)
from sim.faults import corrupt_bytes
from sim.pty_device import pty_unread_bytes

log = logging.getLogger(__name__)

# what a factory-configured MTi-300 reports (the golden captures' device, firmware 1.8.2)
DEFAULT_DEVICE_ID = 0x03700B2C
DEFAULT_PRODUCT_CODE = "MTi-300-2A5G4"
DEFAULT_FIRMWARE = (1, 8, 2)
READ_CHUNK_BYTES = 4096


class EmulatorState(Enum):
    UNPLUGGED = "unplugged"
    BOOTING = "booting"  # WakeUp sent, waiting for WakeUpAck
    CONFIG = "config"
    MEASUREMENT = "measurement"


@dataclass
class EmulatorStats:
    plugs: int = 0
    unplugs: int = 0
    power_ups: int = 0
    commands: int = 0  # good frames received from the app
    errors_sent: int = 0
    frames_sent: int = 0  # MTData2 frames written whole
    dropped_bytes: int = 0  # what the pty would not take
    measurement_requests: int = 0  # GoToMeasurement received: the app configured the device (the SITL starts on it)
    corrupted_frames: int = 0  # frames written with corrupted bytes (``corrupt_rate``, a fault injected)
    corrupted_bytes: int = 0
    samples_unplugged: int = 0  # samples measured while the cable was out (counted by the device, never sent)
    encode_s: float = 0.0  # wall seconds spent encoding MTData2 (for the SITL's profile)
    write_s: float = 0.0  # and writing it to the pty


class MtiEmulator:
    """An MTi behind ``link_path`` (see the module docstring). Use from a running event loop:
    ``await emu.start()``, then ``emu.send_sample(s)`` at ``source_rate_hz``, ``emu.unplug()`` /
    ``emu.plug()`` to pull and restore the cable, ``emu.close()`` at the end."""

    def __init__(self, link_path: str | os.PathLike[str], *, source_rate_hz: float = 100.0,
                 output_xdis: tuple[int, ...] = IMU_XDIS, wakeup_timeout_s: float = 0.5,
                 device_id: int = DEFAULT_DEVICE_ID, product_code: str = DEFAULT_PRODUCT_CODE,
                 firmware: tuple[int, int, int] = DEFAULT_FIRMWARE) -> None:
        if source_rate_hz <= 0:
            raise ValueError(f"source_rate_hz {source_rate_hz}: must be > 0")
        self.link_path = Path(link_path)
        self.source_rate_hz = float(source_rate_hz)
        self.wakeup_timeout_s = wakeup_timeout_s
        self.device_id = device_id
        self.product_code = product_code
        self.firmware = firmware
        self.state = EmulatorState.UNPLUGGED
        self.stats = EmulatorStats()
        # stored output configuration: (xdi, rate) pairs; "every sample" at the source rate by default
        self.output_config: list[tuple[int, int]] = [(x, OUTPUT_RATE_MAX) for x in output_xdis]
        self.received: list[XbusFrame] = []  # every command, for tests
        self._master: int | None = None
        self._slave: int | None = None
        self._decoder = XbusStreamDecoder()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._boot_timer: asyncio.TimerHandle | None = None
        self._sample_index = 0
        self._counter = 0
        # the device's clock against the samples' t_s: SampleTimeFine = t_s + clock_offset_s. A power cycle
        # after the first restarts it at 0 (``_reboot_pending``: taken at the first sample after the boot);
        # the SITL's clock-jump fault moves it.
        self.clock_offset_s = 0.0
        self._reboot_pending = False
        # line noise (a fault injected): each byte written is corrupted with this probability
        self.corrupt_rate = 0.0
        self.last_corrupted = False  # the last frame written had corrupted bytes (the app cannot take it)
        self._rng = np.random.default_rng(0x3713)
        self._encoders: dict[tuple[int, ...], ImuFrameEncoder] = {}
        # hold: samples' frames are kept and written together at ``flush()`` (the SITL's lockstep, once per
        # command period: one write and one wake-up of the reader instead of one per sample); anything else
        # written (a reply, WakeUp, the cable pulled) flushes them first
        self.hold = False
        # a logger on the line (the SITL's --capture): given every byte the pty took, in the order written
        self.tee: Callable[[bytes], None] | None = None
        self._held = bytearray()
        self._held_ends: list[int] = []  # the end offset of each held frame in _held

    # -- the cable ---------------------------------------------------------------------------------

    @property
    def plugged(self) -> bool:
        return self._master is not None

    @property
    def slave_path(self) -> str | None:
        """The current pty's device path (what ``link_path`` points at)."""
        return os.ttyname(self._slave) if self._slave is not None else None

    async def start(self) -> None:
        """Plug in and power up."""
        self._loop = asyncio.get_running_loop()
        self.plug(power_cycle=True)

    def plug(self, *, power_cycle: bool = False) -> None:
        """Connect a new pty at ``link_path``. Without ``power_cycle`` the device keeps its state (a cable
        pulled from a powered MTi); with it (or the first time) the device boots."""
        if self.plugged:
            return
        if self._loop is None:
            self._loop = asyncio.get_running_loop()
        master, slave = os.openpty()
        tty.setraw(slave)  # at once: bytes written before the app opens the port must stay raw
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self._decoder = XbusStreamDecoder()
        tmp = self.link_path.with_name(f".{self.link_path.name}.{os.getpid()}.tmp")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.link_path)
        self._loop.add_reader(master, self._on_readable)
        self.stats.plugs += 1
        if power_cycle or self.state is EmulatorState.UNPLUGGED:
            self._power_up()
        log.info("MTi emulator plugged in at %s -> %s (%s)", self.link_path, self.slave_path, self.state.value)

    def unplug(self) -> None:
        """Pull the cable: close the pty (the app's reads fail) and remove ``link_path``. The device keeps
        its state; ``plug()`` restores the link."""
        if not self.plugged:
            return
        self.flush()  # the held samples were measured with the cable in
        assert self._master is not None and self._slave is not None and self._loop is not None
        self._loop.remove_reader(self._master)
        os.close(self._master)
        os.close(self._slave)
        self._master = self._slave = None
        with contextlib.suppress(FileNotFoundError):
            self.link_path.unlink()
        self.stats.unplugs += 1
        log.info("MTi emulator unplugged from %s", self.link_path)

    def unread_bytes(self) -> int:
        """Bytes the app has not read yet from the pty, exact (``sim.pty_device.pty_unread_bytes``): a run that
        ends waits for this to reach 0, so the app gets the last samples."""
        if self._slave is None:
            return 0
        return pty_unread_bytes(self._slave)

    def power_cycle(self) -> None:
        """Reboot the device with the cable in: it sends WakeUp and, unanswered, starts measuring again."""
        if self.plugged:
            self._power_up()
        else:
            self.state = EmulatorState.UNPLUGGED  # boots when plugged in

    def close(self) -> None:
        if self._boot_timer is not None:
            self._boot_timer.cancel()
            self._boot_timer = None
        self.unplug()
        self.state = EmulatorState.UNPLUGGED

    # -- device behaviour --------------------------------------------------------------------------

    def _power_up(self) -> None:
        self.stats.power_ups += 1
        self.state = EmulatorState.BOOTING
        self._sample_index = 0
        if self.stats.power_ups > 1:  # a reboot: the counter and the clock start again from 0, as on the device
            self._counter = 0
            self._reboot_pending = True
        self._write(encode_frame(MID.WAKE_UP))
        if self._boot_timer is not None:
            self._boot_timer.cancel()
        assert self._loop is not None
        self._boot_timer = self._loop.call_later(self.wakeup_timeout_s, self._boot_timeout)

    def _boot_timeout(self) -> None:
        self._boot_timer = None
        if self.state is EmulatorState.BOOTING:
            self.state = EmulatorState.MEASUREMENT  # nobody answered: start measuring, as the MTi does

    def _corrupt(self, frame: bytes) -> bytes:
        """The frame as line noise (``corrupt_rate``, a fault injected) leaves it."""
        if self.corrupt_rate > 0.0:
            frame, n = corrupt_bytes(frame, self.corrupt_rate, self._rng)
            self.last_corrupted = n > 0
            if n:
                self.stats.corrupted_frames += 1
                self.stats.corrupted_bytes += n
        return frame

    def _put(self, data: bytes | bytearray) -> int:
        """Bytes of ``data`` the pty took (the rest is dropped and counted)."""
        assert self._master is not None
        try:
            n = os.write(self._master, data)
        except BlockingIOError:
            n = 0
        except OSError:  # the pty is going away
            n = 0
        if n < len(data):
            self.stats.dropped_bytes += len(data) - n
        if self.tee is not None and n:
            self.tee(bytes(data[:n]))
        return n

    def _write(self, frame: bytes) -> bool:
        if self._master is None:
            return False
        self.flush()  # held samples first: the line carries everything in the order it was made
        frame = self._corrupt(frame)
        return self._put(frame) == len(frame)

    def flush(self) -> int:
        """Write the held samples' frames (``hold``) in one write; the number of them that did not go out whole
        (0: all did, or none was held)."""
        ends = self._held_ends
        if not ends:
            return 0
        held = self._held
        if self._master is None:
            lost = len(ends)
            self.stats.dropped_bytes += len(held)
        else:
            t0 = time.perf_counter()
            n = self._put(held)
            self.stats.write_s += time.perf_counter() - t0
            whole = sum(1 for e in ends if e <= n)
            self.stats.frames_sent += whole
            lost = len(ends) - whole
        held.clear()
        ends.clear()
        return lost

    def _error(self, code: ErrorCode) -> None:
        self.stats.errors_sent += 1
        self._write(encode_frame(MID.ERROR, bytes((code,))))

    def _on_readable(self) -> None:
        assert self._master is not None
        try:
            data = os.read(self._master, READ_CHUNK_BYTES)
        except BlockingIOError:
            return
        except OSError:  # EIO: no slave side open at the moment
            return
        for frame in self._decoder.feed(data):
            self.stats.commands += 1
            self.received.append(frame)
            self._handle(frame)

    def _handle(self, f: XbusFrame) -> None:
        mid = f.mid
        if mid == MID.WAKE_UP_ACK:
            if self.state is EmulatorState.BOOTING:
                self.state = EmulatorState.CONFIG
                if self._boot_timer is not None:
                    self._boot_timer.cancel()
                    self._boot_timer = None
        elif mid == MID.GO_TO_CONFIG:
            self.state = EmulatorState.CONFIG
            self._write(encode_frame(MID.GO_TO_CONFIG_ACK))
        elif mid == MID.GO_TO_MEASUREMENT:
            self.stats.measurement_requests += 1
            self.state = EmulatorState.MEASUREMENT
            self._sample_index = 0
            self._write(encode_frame(MID.GO_TO_MEASUREMENT_ACK))
        elif mid == MID.REQ_DID:
            self._write(encode_frame(MID.DEVICE_ID, struct.pack(">I", self.device_id)))
        elif mid == MID.REQ_PRODUCT_CODE:
            self._write(encode_frame(MID.PRODUCT_CODE, self.product_code.encode("ascii")))
        elif mid == MID.REQ_FW_REV:
            self._write(encode_frame(MID.FIRMWARE_REV, bytes(self.firmware)))
        elif mid == MID.RESET:
            self._write(encode_frame(MID.RESET_ACK))
            self._power_up()
        elif mid == MID.SET_OUTPUT_CONFIGURATION:
            self._set_output_configuration(f.data)
        else:
            self._error(ErrorCode.INVALID_MESSAGE)

    def _set_output_configuration(self, data: bytes) -> None:
        if not data:
            self._write(encode_frame(MID.SET_OUTPUT_CONFIGURATION_ACK,
                                     encode_output_configuration(self.output_config)))
            return
        if self.state is not EmulatorState.CONFIG:
            self._error(ErrorCode.INVALID_MESSAGE)
            return
        try:
            items = decode_output_configuration(data)
        except XbusError:
            self._error(ErrorCode.INVALID_PARAMETER)
            return
        for x, rate in items:
            if (x & XDI_TYPE_MASK) not in IMU_ENCODABLE or (x & XDI_COORD_MASK) == 0xC:
                self._error(ErrorCode.INVALID_PARAMETER)
                return
            if rate != OUTPUT_RATE_MAX and (rate <= 0 or (self.source_rate_hz / rate) % 1.0 != 0.0):
                self._error(ErrorCode.INVALID_PERIOD)
                return
        self.output_config = [(int(x), int(r)) for x, r in items]
        self._write(encode_frame(MID.SET_OUTPUT_CONFIGURATION_ACK, encode_output_configuration(items)))

    # -- streaming ---------------------------------------------------------------------------------

    def send_sample(self, sample: ImuSample) -> bool:
        """Stream one sample if measuring and plugged in; True when its frame went out whole (False also
        when no configured packet is due at this sample)."""
        if self.state is not EmulatorState.MEASUREMENT:
            return False
        if self._master is None:
            # the cable is out but the device measures on: its counter and clock run, the frame goes nowhere
            self._sample_index += 1
            self._counter = (self._counter + 1) & 0xFFFF
            self.stats.samples_unplugged += 1
            return False
        if self._reboot_pending:
            self._reboot_pending = False
            self.clock_offset_s = -sample.t_s
        if self.clock_offset_s != 0.0:
            sample = dc_replace(sample, t_s=sample.t_s + self.clock_offset_s)
        k = self._sample_index
        self._sample_index = k + 1
        xdis = []
        divisor = 1
        for x, rate in self.output_config:
            d = 1 if rate == OUTPUT_RATE_MAX else round(self.source_rate_hz / rate)
            if k % d == 0:
                xdis.append(x)
                divisor = max(divisor, d)
        if not xdis:
            return False
        t0 = time.perf_counter()
        key = tuple(xdis)
        enc = self._encoders.get(key)
        if enc is None:  # one compiled encoder per packet set (a few, with per-packet rates)
            enc = self._encoders[key] = ImuFrameEncoder(key)
        frame = enc.encode(sample, packet_counter=self._counter, dt_s=divisor / self.source_rate_hz)
        self._counter = (self._counter + 1) & 0xFFFF
        if self.hold:
            self._held += self._corrupt(frame)
            self._held_ends.append(len(self._held))
            self.stats.encode_s += time.perf_counter() - t0
            return True
        t1 = time.perf_counter()
        ok = self._write(frame)
        self.stats.encode_s += t1 - t0
        self.stats.write_s += time.perf_counter() - t1
        if ok:
            self.stats.frames_sent += 1
        return ok


def synthetic_samples(rate_hz: float, *, turn_rate_degps: float = 3.0, t0_s: float = 0.0) -> Iterator[ImuSample]:
    """A steady, slightly rolling turn at 1 g: what the standalone emulator streams."""
    g = 9.80665
    dt = 1.0 / rate_hz
    r = math.radians(turn_rate_degps)
    k = 0
    while True:
        t = t0_s + k * dt
        heading = math.remainder(r * t, 2.0 * math.pi)
        roll = math.radians(2.0) * math.sin(0.5 * t)
        q = quat_from_euler_zyx(roll, 0.0, heading)
        yield ImuSample(t_s=t, quat_wxyz=q, roll_rad=roll, pitch_rad=0.0, heading_rad=heading,
                        gyro_frd_radps=(0.0, 0.0, r), accel_frd_mps2=(0.0, g * math.sin(roll), -g * math.cos(roll)),
                        mag_frd=(0.35 * math.cos(heading), -0.35 * math.sin(heading), 0.42), packet_counter=k)
        k += 1


async def _serve(link: Path, rate_hz: float, duration_s: float) -> EmulatorStats:
    emu = MtiEmulator(link, source_rate_hz=rate_hz)
    await emu.start()
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    try:
        for k, s in enumerate(synthetic_samples(rate_hz)):
            now = loop.time() - t0
            if duration_s > 0 and now >= duration_s:
                break
            emu.send_sample(s)
            # pace on the schedule, not on the previous sleep, so the rate does not drift
            await asyncio.sleep(max(0.0, (k + 1) / rate_hz - (loop.time() - t0)))
    finally:
        emu.close()
    return emu.stats


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.mti_emulator", description=__doc__.splitlines()[0])
    p.add_argument("--link", type=Path, default=Path(tempfile.gettempdir()) / "hrc-auv-mti",
                   help="symlink the app opens (default: %(default)s)")
    p.add_argument("--rate-hz", type=float, default=100.0, help="sample rate (default: %(default)s)")
    p.add_argument("--duration-s", type=float, default=0.0, help="stop after this long; 0: run until killed")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    stats = asyncio.run(_serve(args.link, args.rate_hz, args.duration_s))
    print(f"frames_sent={stats.frames_sent} commands={stats.commands} dropped_bytes={stats.dropped_bytes}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
