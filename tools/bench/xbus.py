"""Xbus decoding throughput (frames/s) against a plain struct.unpack loop, and the MTi driver's CPU use at
100 Hz against the emulator in another process.

Throughput: a buffer of MTData2 frames as the emulator sends them (PacketCounter, SampleTimeFine,
Quaternion, Acceleration, FreeAcceleration, RateOfTurn, MagneticField, StatusWord; float32; 103 bytes
each) is fed to ``XbusStreamDecoder`` in 4 KiB reads (what the driver reads), then decoded further to
packets and to ``ImuSample``. The reference, timed on the same bytes in the same run, is the fastest
thing that could work on a clean stream: one precompiled ``struct.Struct`` unpacking each fixed-layout
frame at a known stride, with no search, no checksum, no validation; a second reference adds the
checksum. The ratios say what resynchronisation, checking and typing cost.

The driver's own path, ``ImuFrameDecoder`` (one struct call per MTData2 of the configured layout), is timed
beside the generic ``decode_mtdata2`` + ``imu_sample_from_mtdata2`` on the same frames.

Transport: a pty, a writer thread writing one frame per write at about 1 kHz (each frame its own wake-up, as a
device at 100 Hz), read by pyserial-asyncio-fast's stream reader (``reader.read``) and by a plain non-blocking
fd under ``loop.add_reader`` (``os.read``, the line set up by pyserial): the reading thread's CPU per frame.

CPU: ``python -m sim.mti_emulator`` streams 100 Hz from its own process; this process runs the driver
(open, configure, decode, convert) for ``--cpu-duration-s`` and reports its CPU time over wall time.
"""

from __future__ import annotations

import asyncio
import math
import os
import struct
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import serial
import serial_asyncio_fast
from tqdm import tqdm

from app.config import MtiLinkConfig
from drivers.mti import MtiDevice
from drivers.vocab.messages import ImuSample
from drivers.xbus import (
    ImuFrameDecoder,
    SampleTimeUnwrapper,
    XbusStreamDecoder,
    decode_mtdata2,
    encode_imu_sample,
    imu_sample_from_mtdata2,
    quat_from_euler_zyx,
)
from tools.bench import Say, option

READ_BYTES = 4096


@dataclass
class Options:
    """The bench's parameters (``hrc-auv bench xbus``'s options, by the same names)."""

    frames: int = option(50_000, 'MTData2 frames in the throughput buffer')
    repeats: int = option(3, 'timing repeats (the best is kept)')
    transport_frames: int = option(2000, 'frames written one by one to a pty per transport (0: skip)')
    cpu_duration_s: float = option(10.0, 'seconds the driver reads the emulator at 100 Hz (0: skip the CPU '
                                         'measurement)')


def _buffer(n: int) -> bytes:
    frames = []
    for k in range(n):
        t = k / 100.0
        roll, pitch, yaw = 0.1 * math.sin(t), 0.05 * math.cos(t), math.remainder(0.2 * t, 2 * math.pi)
        s = ImuSample(t_s=t, quat_wxyz=quat_from_euler_zyx(roll, pitch, yaw), roll_rad=roll, pitch_rad=pitch,
                      heading_rad=yaw, gyro_frd_radps=(0.01 * math.sin(k), 0.02, 0.2),
                      accel_frd_mps2=(0.1, 0.2 * math.cos(k), -9.81), free_accel_ned_mps2=(0.01, 0.02, 0.03),
                      mag_frd=(0.3, -0.1, 0.4), status_word=3, packet_counter=k)
        frames.append(encode_imu_sample(s))
    return b"".join(frames)


def _best(fn, repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _throughput(n: int, repeats: int, say: Say) -> None:
    buf = _buffer(n)
    frame_len = len(buf) // n
    chunks = [buf[i : i + READ_BYTES] for i in range(0, len(buf), READ_BYTES)]

    def frames_only() -> None:
        dec = XbusStreamDecoder()
        got = 0
        for c in chunks:
            got += len(dec.feed(c))
        assert got == n

    def to_samples() -> None:
        dec = XbusStreamDecoder()
        unwrap = SampleTimeUnwrapper()
        got = 0
        for c in chunks:
            for f in dec.feed(c):
                imu_sample_from_mtdata2(decode_mtdata2(f.data), unwrap)
                got += 1
        assert got == n

    fast = ImuFrameDecoder()

    def to_samples_fast() -> None:
        dec = XbusStreamDecoder()
        unwrap = SampleTimeUnwrapper()
        got = 0
        for c in chunks:
            for f in dec.feed(c):
                fast.sample(f.data, unwrap)
                got += 1
        assert got == n

    # the reference: the frame's fixed layout, header to checksum, in one Struct
    layout = struct.Struct(">BBBB" + "HBH" + "HBI" + "HB4f" + "HB3f" * 4 + "HBI" + "B")
    assert layout.size == frame_len
    unpack = layout.unpack_from

    def reference() -> None:
        for off in range(0, len(buf), frame_len):
            unpack(buf, off)

    def reference_checksum() -> None:
        for off in range(0, len(buf), frame_len):
            unpack(buf, off)
            if sum(buf[off + 1 : off + frame_len]) & 0xFF:
                raise AssertionError("bad checksum in the bench buffer")

    t_frames = _best(frames_only, repeats)
    t_samples = _best(to_samples, repeats)
    t_fast = _best(to_samples_fast, repeats)
    t_ref = _best(reference, repeats)
    t_ref_cs = _best(reference_checksum, repeats)
    fps = n / t_frames
    sps = n / t_samples
    ref = n / t_ref
    ref_cs = n / t_ref_cs
    say(f"buffer: {n} MTData2 frames of {frame_len} bytes ({len(buf) / 1e6:.1f} MB), fed in {READ_BYTES} B reads,"
          f" best of {repeats} runs")
    say(f"decoder_frames_per_s: {fps:,.0f}  (XbusStreamDecoder.feed: sync, checksum, frames)")
    say(f"decoder_samples_per_s: {sps:,.0f}  (+ decode_mtdata2 + imu_sample_from_mtdata2 -> ImuSample NED/FRD)")
    say(f"driver_samples_per_s: {n / t_fast:,.0f}  (+ ImuFrameDecoder.sample -> ImuSample NED/FRD: the driver's)")
    say(f"reference_frames_per_s: {ref:,.0f}  (one struct.Struct.unpack_from per frame at a known stride)")
    say(f"reference_checksum_frames_per_s: {ref_cs:,.0f}  (the same + checksum)")
    say(f"ratio_frames_to_reference: {fps / ref:.2f}")
    say(f"ratio_frames_to_reference_checksum: {fps / ref_cs:.2f}")
    say(f"ratio_samples_to_reference: {sps / ref:.2f}")
    say(f"ratio_driver_samples_to_reference: {n / t_fast / ref:.2f}")
    say(f"us_per_sample_full_decode: {1e6 / sps:.1f}  (at 100 Hz: {100 * 100 / sps:.3f} % of one core)")
    say(f"us_per_sample_driver_decode: {1e6 * t_fast / n:.1f}  (at 100 Hz: "
        f"{100 * 100 * t_fast / n:.3f} % of one core)")


async def _drive(link: Path, duration_s: float) -> tuple[int, float, float, MtiDevice]:
    dev = MtiDevice(f"serial:{link}:115200", MtiLinkConfig(reconnect_interval_s=0.1), output_rate_hz=100)
    n = 0
    bar = tqdm(total=int(duration_s * 100), desc="driver @100 Hz", unit="sample", leave=False)
    t_wall0 = t_cpu0 = None
    async for _ in dev:
        if t_wall0 is None:  # time from the first sample: the handshake is not the steady state
            t_wall0, t_cpu0 = time.perf_counter(), time.process_time()
            continue
        n += 1
        bar.update(1)
        if time.perf_counter() - t_wall0 >= duration_s:
            break
    bar.close()
    assert t_wall0 is not None and t_cpu0 is not None
    return n, time.perf_counter() - t_wall0, time.process_time() - t_cpu0, dev


def _cpu(duration_s: float, say: Say) -> None:
    with tempfile.TemporaryDirectory() as d:
        link = Path(d) / "mti"
        emu = subprocess.Popen([sys.executable, "-m", "sim.mti_emulator", "--link", str(link), "--rate-hz", "100",
                                "--duration-s", str(duration_s + 15.0)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=Path(__file__).parents[2])
        try:
            for _ in range(100):
                if link.exists():
                    break
                time.sleep(0.05)
            n, wall, cpu, dev = asyncio.run(asyncio.wait_for(_drive(link, duration_s), duration_s + 10.0))
        finally:
            emu.terminate()
            emu.wait(5)
    say(f"driver_run: {n} samples in {wall:.2f} s wall ({n / wall:.1f} Hz), emulator in pid {emu.pid}")
    say(f"driver_cpu_percent_at_100hz: {100 * cpu / wall:.2f}  (process CPU time / wall time, one core = 100)")
    say(f"driver_cpu_us_per_sample: {1e6 * cpu / max(n, 1):.0f}  (serial read, asyncio, decode, convert)")
    say(f"driver_stats: samples={dev.stats.samples} bad_checksum={dev.stats.xbus.bad_checksum} "
          f"truncated={dev.stats.xbus.truncated} bytes={dev.stats.bytes_received}")


def _pty_writer(fd: int, frame: bytes, n: int, period_s: float) -> None:
    for _ in range(n):
        os.write(fd, frame)
        time.sleep(period_s)


async def _read_stream(path: str, total: int) -> None:
    reader, writer = await serial_asyncio_fast.open_serial_connection(url=path, baudrate=115200)
    got = 0
    while got < total:
        got += len(await reader.read(4096))
    writer.close()


async def _read_add_reader(path: str, total: int) -> None:
    ser = serial.Serial(path, 115200, timeout=0, write_timeout=0)
    loop = asyncio.get_running_loop()
    done = loop.create_future()
    got = [0]
    fd = ser.fileno()

    def readable() -> None:
        try:
            got[0] += len(os.read(fd, 65536))
        except BlockingIOError:
            return
        if got[0] >= total and not done.done():
            done.set_result(None)

    loop.add_reader(fd, readable)
    try:
        await done
    finally:
        loop.remove_reader(fd)
        ser.close()


def _transport(n: int, say: Say) -> None:
    """CPU per frame of the reading thread, each frame written on its own (module docstring)."""
    frame = _buffer(1)
    results = {}
    for name, reader in (("pyserial-asyncio-fast", _read_stream), ("add_reader + os.read", _read_add_reader)):
        master, slave = os.openpty()
        path = os.ttyname(slave)
        try:
            async def go(reader=reader, master=master, path=path) -> float:
                task = asyncio.ensure_future(reader(path, n * len(frame)))
                await asyncio.sleep(0.2)  # the port open and listening before the first byte
                w = threading.Thread(target=_pty_writer, args=(master, frame, n, 0.001), daemon=True)
                c0 = time.thread_time()
                w.start()
                await task
                c1 = time.thread_time()
                w.join()
                return c1 - c0

            results[name] = asyncio.run(go())
        finally:
            os.close(master)
            os.close(slave)
    a, b = results["pyserial-asyncio-fast"], results["add_reader + os.read"]
    say(f"transport: {n} frames of {len(frame)} bytes, one write each at about 1 kHz on a pty, CPU of the reading "
        f"thread")
    say(f"transport_us_per_frame_pyserial_asyncio_fast: {1e6 * a / n:.1f}")
    say(f"transport_us_per_frame_add_reader: {1e6 * b / n:.1f}")
    say(f"ratio_pyserial_asyncio_fast_to_add_reader: {a / b:.2f}")


def run(opts: Options, say: Say, note: Say) -> int:
    say(f"python {sys.version.split()[0]}, {os.cpu_count()} cores (shared: figures are ratios within one run)")
    _throughput(opts.frames, opts.repeats, say)
    if opts.transport_frames > 0:
        _transport(opts.transport_frames, say)
    if opts.cpu_duration_s > 0:
        _cpu(opts.cpu_duration_s, say)
    return 0
